"""The emulated reference board: docs/protocol.md's board side over python-can (any interface,
the virtual bus included) or a pseudo-terminal, its loop's physics simulated.

It is not a device kind: it is the other end of a ``can`` or ``serial`` device, for tests
and for trying a layout without hardware (``skinframe emulate``, ``skinframe run --emulate``).
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path
from typing import Any, Mapping

import can

from skinframe.spec import Layout, Scenario

from .board import EmulatedBoard
from .can_link import CanBoardLink
from .link import BoardLink
from .serial_link import SerialBoardLink
from .slcan_link import PtySlcanBus

EMULATED_KINDS = ("can", "serial")
_names = itertools.count(1)


def emulate_can(layout: Layout, device: str, *, interface: str = "virtual", channel: str, node: int = 1,
                speed: float = 1.0, options: Mapping[str, Any] | None = None,
                bus_options: Mapping[str, Any] | None = None, scenario: Scenario | None = None) -> CanBoardLink:
    """A started emulated board for ``device`` of ``layout`` on a python-can bus."""
    board = EmulatedBoard(layout, device, options, speed, scenario)
    bus = can.Bus(interface=interface, channel=channel, **dict(bus_options or {}))
    link = CanBoardLink(board, bus, node)
    link.start()
    return link


def emulate_slcan(layout: Layout, device: str, *, link: str | Path | None = None, node: int = 1,
                  speed: float = 1.0, options: Mapping[str, Any] | None = None,
                  scenario: Scenario | None = None) -> CanBoardLink:
    """A started emulated board for ``device`` of ``layout`` behind an SLCAN adapter: a new
    pseudo-terminal (``link``: a symbolic link to name it by) that a host opens with
    ``interface: slcan``. Its bus (:attr:`CanBoardLink.bus`, a :class:`PtySlcanBus`) can be
    unplugged and replugged, and can inject line noise."""
    board = EmulatedBoard(layout, device, options, speed, scenario)
    can_link = CanBoardLink(board, PtySlcanBus(link), node)
    can_link.start()
    return can_link


def emulate_serial(layout: Layout, device: str, *, link: str | Path | None = None, speed: float = 1.0,
                   options: Mapping[str, Any] | None = None, scenario: Scenario | None = None) -> SerialBoardLink:
    """A started emulated board for ``device`` of ``layout`` on a new pseudo-terminal
    (``link``: a symbolic link to name it by)."""
    board = EmulatedBoard(layout, device, options, speed, scenario)
    serial_link = SerialBoardLink(board, link)
    serial_link.start()
    return serial_link


def emulate_layout(layout: Layout, *, speed: float = 1.0, options: Mapping[str, Any] | None = None,
                   scenario: Scenario | None = None) -> tuple[Layout, dict[str, BoardLink]]:
    """Start an emulated board for every ``can`` and ``serial`` device that drives a loop,
    in this process, and return the layout rewired to reach them (CAN devices onto the
    virtual bus, serial devices onto the boards' pseudo-terminals) with the started links.
    The boards play ``scenario``'s touches and faults (default: the layout's), in board time."""
    scenario = layout.scenario if scenario is None else scenario
    devices = dict(layout.devices)
    links: dict[str, BoardLink] = {}
    try:
        for name, spec in layout.devices.items():
            if spec.kind not in EMULATED_KINDS or layout.loop_of_actuator(name) is None:
                continue
            if spec.kind == "can":
                channel = f"skinframe-emulated-{name}-{next(_names)}"
                links[name] = emulate_can(layout, name, channel=channel, node=spec.options["node"], speed=speed,
                                          options=options, scenario=scenario)
                new = {**spec.options, "interface": "virtual", "channel": channel, "bus_options": {}}
            else:
                serial_link = emulate_serial(layout, name, speed=speed, options=options, scenario=scenario)
                links[name] = serial_link
                new = {**spec.options, "port": serial_link.port, "exclusive": False}
            devices[name] = dataclasses.replace(spec, options=new)
    except Exception:
        for started in links.values():
            started.stop()
        raise
    return dataclasses.replace(layout, devices=devices), links
