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

from skinframe.errors import MappingError
from skinframe.spec import Layout

from .options import (
    MAX_NODE,
    PER_NODE_DEFAULT,
    REFERENCE_MAPPING,
    REQUIRED_ROLES,
    ROLE_PARTS,
)

REFERENCE_DBC = Path(__file__).with_name("reference_board.dbc")


def dbc_path(layout: Layout, option: str | None) -> Path:
    """The DBC file a device option names (relative to the layout's folder), or the reference board's."""
    if option is None:
        return REFERENCE_DBC
    path = Path(option).expanduser()
    if not path.is_absolute() and layout.source and Path(layout.source).is_file():
        path = Path(layout.source).resolve().parent / path
    return path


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
