"""Helpers of the board tests: layouts on can and serial boards, emulated boards, buses."""

from __future__ import annotations

import itertools
import time

import can

from conftest import ONE_PATCH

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
