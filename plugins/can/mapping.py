"""Roles to DBC signals: which message and signal carries each thing the host and board say.

A mapping names, per role (``heartbeat``, ``command``, ``status``, ``thermo``, ``fault``),
the DBC message and the signal of each of its parts. Messages marked ``per_node`` carry
the board's node id in their identifier: the DBC gives them for node ``node_base`` and a
board with node ``n`` uses the identifier plus ``n - node_base``. The reference board's
mapping is :data:`REFERENCE_MAPPING`, for the shipped ``reference_board.dbc``.
"""

from __future__ import annotations

import difflib
import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import cantools
from cantools.database.can import Database, Message

from skinframe.schema import Field

REFERENCE_DBC = Path(__file__).with_name("reference_board.dbc")

ROLE_PARTS: dict[str, tuple[tuple[str, bool, str], ...]] = {
    "heartbeat": (("counter", True, "heartbeat counter (wraps)"),
                  ("state", True, "host state: 0 idle, 1 running, 2 safe")),
    "command": (("setpoint", True, "Peltier setpoint, degC"), ("enable", True, "Peltier enable"),
                ("pump_duty", True, "pump duty, %"), ("valve_mask", True, "valve bit mask"),
                ("clear_fault", False, "clear latched faults"), ("sequence", False, "command counter (wraps)")),
    "status": (("peltier_temp", True, "Peltier plate temperature, degC"), ("pump_duty", True, "pump duty, %"),
               ("fault_flags", True, "fault flag bits"), ("tank_temp", False, "tank temperature, degC"),
               ("flow", False, "flow, mL/min")),
    "thermo": (("channel", True, "channel index"), ("temperature", True, "temperature, degC"),
               ("status", False, "channel status: 0 ok, 1 open, 2 short, 3 out of range, 4 stale"),
               ("counter", False, "sample counter (wraps)")),
    "fault": (("code", True, "fault code"), ("index", False, "channel or valve index, 0xFF if none")),
}
"""Per role, its parts: (name, required, meaning)."""

REQUIRED_ROLES = ("heartbeat", "command", "status", "thermo")
HOST_SENDS = ("heartbeat", "command")
PER_NODE_DEFAULT = {"heartbeat": False, "command": True, "status": True, "thermo": True, "fault": True}
MAX_NODE = 15

REFERENCE_MAPPING: dict[str, Any] = {
    "node_base": 1,
    "heartbeat": {"message": "HostHeartbeat", "per_node": False, "counter": "counter", "state": "host_state"},
    "command": {"message": "LoopCommand", "per_node": True, "setpoint": "peltier_setpoint",
                "enable": "peltier_enable", "pump_duty": "pump_duty", "valve_mask": "valve_mask",
                "clear_fault": "clear_fault", "sequence": "sequence"},
    "status": {"message": "LoopStatus", "per_node": True, "peltier_temp": "peltier_temp", "pump_duty": "pump_duty",
               "fault_flags": "fault_flags", "tank_temp": "tank_temp", "flow": "flow"},
    "thermo": {"message": "ThermoData", "per_node": True, "channel": "channel", "temperature": "temperature",
               "status": "status", "counter": "sample_counter"},
    "fault": {"message": "BoardFault", "per_node": True, "code": "code", "index": "index"},
}


def _role_schema(role: str) -> dict[str, Field]:
    schema = {"message": Field(str, None, nullable=True, doc="the DBC message of this role"),
              "per_node": Field(bool, PER_NODE_DEFAULT[role], doc="identifier offset by the node id")}
    for part, required, meaning in ROLE_PARTS[role]:
        schema[part] = Field(str, None, nullable=True, doc=f"signal of the {meaning}"
                                                            + ("" if required else " (optional)"))
    return schema


MAPPING_SCHEMA: dict[str, Field] = {
    "node_base": Field(int, 1, min=0, max=MAX_NODE, doc="the node id the DBC's identifiers are written for"),
    **{role: Field("section", None, nullable=True, schema=_role_schema(role),
                   doc=f"the {role} message" + ("" if role in REQUIRED_ROLES else " (optional)"))
       for role in ROLE_PARTS},
}


class MappingError(ValueError):
    """A mapping that does not fit its DBC; ``path`` is where in the mapping (e.g. ``command.pump_duty``)."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(message)
        self.path = path


@functools.lru_cache(maxsize=16)
def _load(path: str, mtime_ns: int) -> Database:
    db = cantools.database.load_file(path, database_format="dbc", strict=True)
    assert isinstance(db, Database)
    return db


def load_dbc(path: str | Path) -> Database:
    """Load a DBC file (cached until the file changes); raises ``ValueError`` naming the file."""
    p = Path(path)
    try:
        return _load(str(p.resolve()), p.stat().st_mtime_ns)
    except FileNotFoundError:
        raise ValueError(f"DBC file {p} does not exist") from None
    except Exception as exc:  # cantools raises its own parse errors and others
        raise ValueError(f"DBC file {p} cannot be read: {type(exc).__name__}: {exc}") from None


def reference_dbc_text(node: int) -> str:
    """The reference board's DBC with the identifiers of board ``node`` (for cantools and
    other tools that decode one board's traffic)."""
    db = cantools.database.load_file(str(REFERENCE_DBC), database_format="dbc")
    assert isinstance(db, Database)
    base = int(REFERENCE_MAPPING["node_base"])
    per_node = {REFERENCE_MAPPING[role]["message"] for role in ROLE_PARTS if REFERENCE_MAPPING[role]["per_node"]}
    for message in db.messages:
        if message.name in per_node:
            message.frame_id = message.frame_id - base + node
    db.version = f"skinframe reference board SKB-1, node {node}"
    return db.as_dbc_string()


def _hint(word: str, names: list[str]) -> str:
    close = difflib.get_close_matches(word, names, n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


@dataclass(frozen=True)
class RoleMessage:
    """One role bound to its DBC message: identifier for this node and part -> signal name."""

    role: str
    message: Message
    frame_id: int
    base_id: int
    per_node: bool
    parts: Mapping[str, str]

    def ids_of_every_node(self) -> range | tuple[int, ...]:
        """The identifiers this message has on any node (traffic of other boards)."""
        return range(self.base_id + 1, self.base_id + MAX_NODE + 1) if self.per_node else (self.frame_id,)


def bind(db: Database, mapping: Mapping[str, Any] | None, node: int) -> dict[str, RoleMessage]:
    """Check ``mapping`` against ``db`` and bind each role for board ``node``.

    ``mapping`` ``None`` is the reference board's. Raises :class:`MappingError` at the
    first problem: a role or a required part left unmapped, a message or signal the DBC
    does not have, an identifier that does not fit 11 bits.
    """
    mapping = REFERENCE_MAPPING if mapping is None else mapping
    base = int(mapping.get("node_base", 1))
    messages = {m.name: m for m in db.messages}
    bound: dict[str, RoleMessage] = {}
    for role, parts in ROLE_PARTS.items():
        section = mapping.get(role)
        if section is None:
            if role in REQUIRED_ROLES:
                raise MappingError(role, f"role '{role}' is not mapped (expected {{message: NAME, "
                                         + ", ".join(f"{p}: SIGNAL" for p, req, _ in parts if req) + "})")
            continue
        name = section.get("message")
        if not name:
            raise MappingError(f"{role}.message", f"role '{role}' names no DBC message (expected one of: "
                                                  f"{', '.join(sorted(messages))})")
        message = messages.get(name)
        if message is None:
            raise MappingError(f"{role}.message", f"DBC has no message '{name}'{_hint(name, list(messages))} "
                                                  f"(expected one of: {', '.join(sorted(messages))})")
        signals = {s.name for s in message.signals}
        bound_parts: dict[str, str] = {}
        for part, required, meaning in parts:
            signal = section.get(part)
            if signal is None:
                if required:
                    raise MappingError(role, f"part '{part}' of role '{role}' ({meaning}) is not mapped "
                                             f"(expected a signal of message '{name}': {', '.join(sorted(signals))})")
                continue
            if signal not in signals:
                raise MappingError(f"{role}.{part}", f"message '{name}' has no signal '{signal}'"
                                                     f"{_hint(signal, sorted(signals))} (expected one of: "
                                                     f"{', '.join(sorted(signals))})")
            bound_parts[part] = signal
        if message.is_extended_frame:
            raise MappingError(f"{role}.message", f"message '{name}' has an extended (29-bit) identifier; "
                                                  "the board speaks CAN 2.0A (11-bit)")
        per_node = bool(section.get("per_node", PER_NODE_DEFAULT[role]))
        base_id = message.frame_id - base if per_node else message.frame_id
        frame_id = base_id + node if per_node else message.frame_id
        if base_id < 0 or base_id + (MAX_NODE if per_node else 0) > 0x7FF:
            raise MappingError(f"{role}.message", f"message '{name}' (0x{message.frame_id:03X}) offset by node "
                                                  f"ids 0..{MAX_NODE} leaves the 11-bit range")
        bound[role] = RoleMessage(role, message, frame_id, base_id, per_node, bound_parts)
    return bound
