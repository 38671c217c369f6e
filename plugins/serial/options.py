"""The ``serial`` kind's options and layout check (light: imported to validate a layout,
without pyserial)."""

from __future__ import annotations

from skinframe.plugin.schema import REQUIRED, Field
from skinframe.spec import Layout
from skinframe_plugins._boards.checks import check_board
from skinframe_plugins._boards.options import LINK_OPTIONS

CHANNELS = 64
VALVES = 16

SCHEMA = {
    "port": Field(str, REQUIRED, doc="serial port (e.g. /dev/ttyACM0) or pyserial URL"),
    "baudrate": Field(int, 115200, min=300, max=4000000, doc="baud rate (the reference board: 115200, 8N1)"),
    "exclusive": Field(bool, True, doc="lock the port so no other program can open it"),
    "reply_timeout_s": Field(float, 0.5, min=0.01, max=10, doc="a request without a reply this long is reported"),
    **LINK_OPTIONS,
}


def check_layout(layout: Layout, name: str) -> list[tuple[str, str]]:
    """A tick as fast as the heartbeat (channels 0..63 and valves 0..15 are the kind's bounds)."""
    return check_board(layout, name, layout.devices[name].options["heartbeat_period_s"])
