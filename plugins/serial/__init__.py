"""The built-in ``serial`` device kind: the reference board's line protocol (PROTOCOL.md)
over a serial port or any pyserial URL: ``{kind: serial, port: /dev/ttyACM0}``."""

from __future__ import annotations

from skinframe import hookimpl
from skinframe.layout import Layout
from skinframe.registry import KindRegistry
from skinframe.schema import REQUIRED, Field

from skinframe_plugins.board.checks import check_board

from .device import CHANNELS, VALVES, SerialDevice

SCHEMA = {
    "port": Field(str, REQUIRED, doc="serial port (e.g. /dev/ttyACM0) or pyserial URL"),
    "baudrate": Field(int, 115200, min=300, max=4000000, doc="baud rate (the reference board: 115200, 8N1)"),
    "exclusive": Field(bool, True, doc="lock the port so no other program can open it"),
    "command_period_s": Field(float, 0.1, min=0.01, max=0.4, doc="resend an unchanged SET this often"),
    "heartbeat_period_s": Field(float, 0.1, min=0.01, max=0.4, doc="heartbeat period (the board times out "
                                                                     "after 0.5 s)"),
    "reply_timeout_s": Field(float, 0.5, min=0.01, max=10, doc="a request without a reply this long is reported"),
    "reconnect_min_s": Field(float, 0.1, min=0.01, max=10, doc="first wait before reopening a lost port"),
    "reconnect_max_s": Field(float, 2.0, min=0.01, max=60, doc="longest wait between reopen attempts"),
    "connect_timeout_s": Field(float, 2.0, min=0, max=60, doc="open waits this long for the board's first "
                                                              "status (0: do not wait)"),
}


def check_layout(layout: Layout, name: str) -> list[tuple[str, str]]:
    """A tick as fast as the heartbeat (channels 0..63 and valves 0..15 are the kind's bounds)."""
    return check_board(layout, name, layout.devices[name].options["heartbeat_period_s"])


@hookimpl
def skinframe_register_kinds(registry: KindRegistry) -> None:
    registry.add_device("serial", SerialDevice, SCHEMA, channels=CHANNELS, valves=VALVES, check=check_layout)
