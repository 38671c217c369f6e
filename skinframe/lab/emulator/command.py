"""``skinframe emulate``: an emulated reference board for a layout's device, until stopped."""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from typing import Any

from skinframe.config.reader import load_layout
from skinframe.errors import ConfigError, ConfigIssue

from . import EMULATED_KINDS, emulate_can, emulate_serial, emulate_slcan
from .link import BoardLink
from .serial_link import SerialBoardLink


def _issue(message: str) -> ConfigError:
    return ConfigError([ConfigIssue("<command line>", 1, 1, "", message)])


def pick_device(layout: Any, name: str | None) -> str:
    """The device to emulate: ``name``, or the layout's only can/serial device that drives a loop."""
    boards = [n for n, d in layout.devices.items() if d.kind in EMULATED_KINDS and layout.loop_of_actuator(n)]
    if name is not None:
        if layout.loop_of_actuator(name) is None:
            raise _issue(f"--device {name}: no loop of {layout.source} is driven by a device of that name "
                         f"(expected one of: {', '.join(boards) or 'none'})")
        return name
    if len(boards) != 1:
        raise _issue(f"{layout.source} has {len(boards)} can/serial boards driving loops"
                     + (f" ({', '.join(boards)}): name one with --device" if boards else ""))
    return boards[0]


def run(args: Any) -> int:
    """Start the board, print where it is, serve until SIGINT/SIGTERM or ``--duration``."""
    layout = load_layout(args.layout)
    device = pick_device(layout, args.device)
    options: dict[str, Any] = {"seed": args.seed}
    if args.preset:
        options["preset"] = args.preset
    link: BoardLink
    if args.can:
        interface, _, channel = args.can.partition(":")
        if not channel:
            raise _issue(f"--can {args.can}: expected INTERFACE:CHANNEL, e.g. socketcan:vcan0")
        if interface == "virtual":
            raise _issue("--can virtual:... reaches only this process; run the skin beside the board in one "
                         "process with `skinframe run LAYOUT --emulate`, or use socketcan:vcan0")
        node = args.node if args.node is not None else layout.devices[device].options.get("node", 1)
        try:
            link = emulate_can(layout, device, interface=interface, channel=channel, node=node, speed=args.speed,
                               options=options)
        except Exception as exc:
            print(f"error: cannot open CAN bus {args.can}: {type(exc).__name__}: {exc}", file=sys.stderr)
            return 1
    elif getattr(args, "slcan", None):
        node = args.node if args.node is not None else layout.devices[device].options.get("node", 1)
        link = emulate_slcan(layout, device, link=args.slcan, node=node, speed=args.speed, options=options)
    else:
        link = emulate_serial(layout, device, link=args.serial, speed=args.speed, options=options)
    loop = layout.loop_of_actuator(device)
    assert loop is not None  # pick_device takes only boards that drive a loop
    print(f"emulating board '{device}' of loop '{loop.name}' ({len(loop.patches)} patches) on {link.description}"
          + (f" (pty {link.port})" if isinstance(link, SerialBoardLink) else "") + f", {args.speed:g}x real time; Ctrl-C stops",
          flush=True)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    deadline = time.monotonic() + (args.duration / args.speed if args.duration else math.inf)
    try:
        while not done.wait(min(0.2, max(0.0, deadline - time.monotonic()))):
            if time.monotonic() >= deadline:
                break
    finally:
        link.stop()
    b = link.board
    print(f"board stopped after {b.now():.1f} s: {b.heartbeats} heartbeats, {b.commands} commands, "
          f"{link.reports} reports; outputs {'safe' if b.in_safe_state else 'ACTIVE'}", flush=True)
    return 0
