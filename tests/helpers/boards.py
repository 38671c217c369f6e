"""Helpers of the board tests: layouts on can and serial boards, emulated boards, buses."""

from __future__ import annotations

import itertools
import time
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import can

from skinframe.config.reader import parse_layout
from skinframe.plugin.interfaces import DeviceContext
from skinframe_plugins.serial.device import SerialDevice
from tests.helpers.common import ONE_PATCH

if TYPE_CHECKING:
    from skinframe.lab.emulator.link import BoardLink
    from skinframe_plugins._boards.device import BoardDevice

_names = itertools.count(1)
SIM_DEVICE = "board1: {kind: sim, seed: 3}"


def bus_name() -> str:
    """A virtual CAN channel no other test uses."""
    return f"test-bus-{next(_names)}"


def can_patch(channel: str, extra: str = "") -> str:
    """ONE_PATCH on a reference board over CAN (virtual bus ``channel``)."""
    return ONE_PATCH.replace(SIM_DEVICE, "board1: {kind: can, interface: virtual, channel: " + channel
                             + ", node: 1" + extra + "}")


def serial_patch(port: str, extra: str = "") -> str:
    """ONE_PATCH on a reference board over a serial port."""
    return ONE_PATCH.replace(SIM_DEVICE, "board1: {kind: serial, port: '" + port + "', exclusive: false" + extra + "}")


def slcan_patch(port: str, extra: str = "") -> str:
    """ONE_PATCH on a reference board behind an SLCAN adapter on ``port`` (reopened quickly)."""
    return ONE_PATCH.replace(SIM_DEVICE, "board1: {kind: can, interface: slcan, channel: '"
                             + port + "', node: 1, reconnect_min_s: 0.05, reconnect_max_s: 0.2" + extra + "}")


def board_on_pty(tmp_path, kind: str = "serial") -> tuple[Path, "BoardLink"]:
    """A layout file whose board is on a pseudo-terminal (``kind``: ``'serial'`` for the line
    protocol, ``'can'`` for an SLCAN adapter), and the emulated board serving it (the pty is
    named by a link in ``tmp_path``), for a host running in another process."""
    from skinframe.config.reader import parse_layout
    from skinframe.lab.emulator import emulate_serial, emulate_slcan
    link = tmp_path / "board"
    layout = tmp_path / "layout.yaml"
    layout.write_text(serial_patch(str(link)) if kind == "serial" else slcan_patch(str(link)))
    emulate = emulate_serial if kind == "serial" else emulate_slcan
    return layout, emulate(parse_layout(layout.read_text()), "board1", link=link, options={"seed": 3})


def board_and_device(kind: str, tmp_path) -> tuple["BoardLink", Callable[[], "BoardDevice"]]:
    """An emulated board on a pty in this process (``kind``: ``'serial'``, or ``'can'``
    through SLCAN), and a function that makes a new device for it (not opened), whose clock
    is ``time.monotonic``."""
    from skinframe.lab.emulator import emulate_serial, emulate_slcan
    from skinframe_plugins.can.device import CanDevice
    link = tmp_path / "port"
    layout = parse_layout(serial_patch(str(link)) if kind == "serial" else slcan_patch(str(link)))
    emulate = emulate_serial if kind == "serial" else emulate_slcan
    board = emulate(layout, "board1", link=link, options={"seed": 3})
    make = SerialDevice if kind == "serial" else CanDevice
    return board, lambda: make(DeviceContext("board1", kind, layout.devices["board1"].options, layout,
                                             now=time.monotonic))


def listener(channel: str) -> can.BusABC:
    """Another node on virtual bus ``channel`` (sees every frame the others send)."""
    return can.Bus(interface="virtual", channel=channel)


def frames(bus: can.BusABC, seconds: float) -> list[can.Message]:
    """Every frame ``bus`` receives for ``seconds``."""
    out = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        msg = bus.recv(timeout=0.01)
        if msg is not None:
            out.append(msg)
    return out


def loop_device(**extra) -> SerialDevice:
    """A serial device on pyserial's loop:// (what it writes comes back, as if from a board)."""
    options = "".join(f", {k}: {v}" for k, v in {"connect_timeout_s": 0, **extra}.items())
    layout = parse_layout(serial_patch("loop://", options))
    clock = {"t": 0.0}
    device = SerialDevice(DeviceContext("board1", "serial", layout.devices["board1"].options, layout,
                                        now=lambda: clock["t"]))
    device.clock = clock  # type: ignore[attr-defined]
    return device
