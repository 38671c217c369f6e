"""The ``can`` kind's layout check: the DBC loads, the mapping fits it, the layout uses only
what it carries (imports cantools: run only for layouts with a ``can`` device)."""

from __future__ import annotations

from skinframe.errors import MappingError
from skinframe.spec import Layout
from skinframe_plugins._boards.checks import check_board

from .mapping import bind, dbc_path, load_dbc
from .options import CHANNELS, VALVES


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
