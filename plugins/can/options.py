"""The ``can`` kind's options and the signal-mapping schema (light: imported to validate a
layout, without python-can or cantools)."""

from __future__ import annotations

from typing import Any

from skinframe.plugin.schema import REQUIRED, Field
from skinframe_plugins._boards.options import LINK_OPTIONS

CHANNELS = 256  # the widest channel index a one-byte signal can carry; the DBC narrows it
VALVES = 64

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


SCHEMA = {
    "interface": Field(str, "socketcan", doc="python-can interface: socketcan, pcan, kvaser, slcan, virtual, ..."),
    "channel": Field(str, REQUIRED, doc="python-can channel, e.g. can0, PCAN_USBBUS1"),
    "bitrate": Field(int, 500000, min=10000, max=1000000, doc="bit rate (the reference board: 500000)"),
    "node": Field(int, 1, min=1, max=15, doc="the board's node id"),
    "dbc": Field(str, None, nullable=True, doc="DBC file of the board, relative to the layout "
                                               "(default: the reference board's)"),
    "mapping": Field("section", None, nullable=True, schema=MAPPING_SCHEMA,
                     doc="roles to DBC messages and signals (default: the reference board's)"),
    "bus_options": Field("map", {}, item=Field("any"), doc="any other python-can Bus option, e.g. fd, "
                                                           "receive_own_messages"),
    **LINK_OPTIONS,
}
