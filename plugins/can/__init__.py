"""The built-in ``can`` device kind: a board on a CAN bus through python-can, its frames
described by a DBC file (cantools) and a mapping of roles to signals. The reference
board of PROTOCOL.md is the default: ``{kind: can, channel: can0, node: 1}``."""

from __future__ import annotations

from skinframe import hookimpl
from skinframe.layout import Layout
from skinframe.registry import KindRegistry
from skinframe.schema import REQUIRED, Field

from skinframe_plugins.board.checks import check_board

from .device import CHANNELS, VALVES, CanDevice, dbc_path
from .mapping import MAPPING_SCHEMA, MappingError, bind, load_dbc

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
    "command_period_s": Field(float, 0.1, min=0.01, max=0.4, doc="resend an unchanged command this often"),
    "heartbeat_period_s": Field(float, 0.1, min=0.01, max=0.4, doc="heartbeat period (the board times out "
                                                                     "after 0.5 s)"),
    "connect_timeout_s": Field(float, 2.0, min=0, max=60, doc="open waits this long for the board's first "
                                                              "status (0: do not wait)"),
}


def check_layout(layout: Layout, name: str) -> list[tuple[str, str]]:
    """The DBC loads, the mapping fits it, and the layout uses channels and valves it carries."""
    options = layout.devices[name].options
    try:
        db = load_dbc(dbc_path(layout, options["dbc"]))
    except ValueError as exc:
        return [(f"devices.{name}.dbc", str(exc))]
    try:
        roles = bind(db, options["mapping"], options["node"])
    except MappingError as exc:
        where = f"devices.{name}.mapping" + (f".{exc.path}" if options["mapping"] is not None else "")
        return [(where, f"{exc} (DBC {dbc_path(layout, options['dbc']).name})")]
    for other, spec in layout.devices.items():
        if other != name and spec.kind == "can" and (spec.options["interface"], spec.options["channel"],
                                                     spec.options["node"]) == (options["interface"],
                                                                               options["channel"], options["node"]):
            if list(layout.devices).index(other) < list(layout.devices).index(name):
                return [(f"devices.{name}.node", f"device '{other}' is node {options['node']} on "
                                                 f"{options['interface']} {options['channel']} already "
                                                 "(two devices cannot drive one board)")]
    thermo = roles["thermo"]
    channel_signal = thermo.message.get_signal_by_name(thermo.parts["channel"])
    channels = min(CHANNELS, int(channel_signal.maximum if channel_signal.maximum is not None
                                 else (1 << channel_signal.length) - 1) + 1)
    valves = min(VALVES, roles["command"].message.get_signal_by_name(roles["command"].parts["valve_mask"]).length)
    return check_board(layout, name, options["heartbeat_period_s"],
                       (channels, valves, f"its DBC ({dbc_path(layout, options['dbc']).name})"))


@hookimpl
def skinframe_register_kinds(registry: KindRegistry) -> None:
    registry.add_device("can", CanDevice, SCHEMA, channels=CHANNELS, valves=VALVES, check=check_layout)
