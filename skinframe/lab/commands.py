"""The lab as a built-in plugin: the ``bench`` and ``emulate`` commands, and the emulated
boards behind ``skinframe run --emulate``.

Nothing is imported here beyond argparse: each command imports its benchmark or the
emulator when it runs, so every other ``skinframe`` call stays light.
"""

from __future__ import annotations

import argparse
from typing import Any

from skinframe.cli.main import factor, parse_duration
from skinframe.plugin import hookimpl
from skinframe.spec import Layout, Scenario

BENCHMARKS = {
    "sim": "simulator speed and step-test identification",
    "tick": "whole-tick time against patches",
    "mpc": "controller tracking and solve time",
    "detect": "contact detection",
    "events": "delivery to subscriber processes",
    "soak": "24 simulated hours of the forearm",
    "faults": "injected faults, time to safe and worst temperatures",
    "links": "the CPU of a board's receive path and its reconnect time, per transport",
    "load": "the forearm in real time over each link with busy loops beside it: trips",
    "restart": "a daemon killed in a burst and restarted: what a reconnecting follower lost",
    "web": "the dashboard and metrics: tick time with and without, event latency to pages, page memory",
    "zenoh": "the Zenoh transport beside the socket: latency, the tick, telemetry of 500 patches",
    "tune": "skinframe tune: identification against long step tests, time per loop, mpc with tuned models",
    "modelcheck": "the run-time model check: plants it must pass and plants it must warn about",
}


@hookimpl
def skinframe_add_commands(subparsers: Any) -> None:
    emulate = subparsers.add_parser("emulate", help="emulate the reference board of a layout's can or serial device")
    emulate.add_argument("layout")
    emulate.add_argument("--device", help="which board (default: the layout's only can/serial board)")
    where = emulate.add_mutually_exclusive_group(required=True)
    where.add_argument("--can", metavar="INTERFACE:CHANNEL", help="a python-can bus, e.g. socketcan:vcan0")
    where.add_argument("--serial", metavar="LINK", help="a new pseudo-terminal, named by the symbolic link LINK")
    where.add_argument("--slcan", metavar="LINK", help="a CAN board behind an emulated SLCAN adapter: a new "
                                                      "pseudo-terminal named by LINK (open it with interface: slcan)")
    emulate.add_argument("--node", type=int, default=None, help="CAN node id (default: the layout's)")
    emulate.add_argument("--speed", type=factor, default=1.0, help="times real time (default 1)")
    emulate.add_argument("--seed", type=int, default=0, help="seed of the simulated sensors' noise")
    emulate.add_argument("--preset", default=None, help="simulator parameter set (default: default)")
    emulate.add_argument("--duration", type=parse_duration, default=None, help="board time to run (default: "
                                                                               "until stopped)")
    emulate.set_defaults(handler=_emulate)

    bench = subparsers.add_parser("bench", help="benchmarks (figures for notes, not tests)")
    bench.add_argument("what", choices=tuple(BENCHMARKS),
                       help="; ".join(f"{name}: {what}" for name, what in BENCHMARKS.items()))
    bench.add_argument("--quick", action="store_true", help="shorter runs")
    bench.add_argument("--plot", metavar="FILE",
                       help="mpc: also draw Experiment 1; detect: Experiment 2 (PNG or PDF; needs matplotlib)")
    load = bench.add_argument_group("load")
    load.add_argument("--minutes", type=float, default=None, help="load: minutes per transport (default 10; "
                                                                  "--quick 1); web: minutes with the dashboard "
                                                                  "(default 10; --quick 1)")
    load.add_argument("--pages", type=int, default=5, help="web: pages open at once (default 5)")
    load.add_argument("--busy", type=int, default=2, help="load: busy loops beside the host (default 2)")
    load.add_argument("--stall-every", type=float, default=0.0, metavar="S",
                      help="load: stop the host for 0.3 s every S seconds (default: never)")
    load.add_argument("--transport", choices=("serial", "slcan"), action="append",
                      help="load: only this transport (repeatable; default both)")
    load.add_argument("--host-python", metavar="PYTHON",
                      help="load: run the host with this Python (another checkout's environment)")
    bench.set_defaults(handler=_bench)


@hookimpl
def skinframe_emulate(layout: Layout, speed: float, options: dict[str, Any],
                      scenario: Scenario) -> tuple[Layout, dict[str, Any]]:
    from .emulator import emulate_layout
    rewired, links = emulate_layout(layout, speed=speed, options=options, scenario=scenario)
    return rewired, dict(links)


def _emulate(args: argparse.Namespace) -> int:
    from .emulator.command import run
    return run(args)


def _bench(args: argparse.Namespace) -> int:
    if args.what == "tune":
        from .bench.tune import run as run_tune
        return run_tune(quick=args.quick)
    if args.what == "modelcheck":
        from .bench.modelcheck import run as run_modelcheck
        return run_modelcheck(quick=args.quick)
    if args.what == "mpc":
        from .bench.mpc import run as run_mpc
        return run_mpc(quick=args.quick, plot=args.plot)
    if args.what == "soak":
        from .soak import run as run_soak
        return run_soak(quick=args.quick)
    if args.what == "faults":
        from .faults import run as run_faults
        return run_faults()
    if args.what == "events":
        from .bench.events import run as run_events
        return run_events(quick=args.quick)
    if args.what == "load":
        from .bench.load import TRANSPORTS
        from .bench.load import run as run_load
        return run_load(quick=args.quick, minutes=args.minutes, busy=args.busy, stall_every_s=args.stall_every,
                        host_python=args.host_python, transports=tuple(args.transport or TRANSPORTS))
    if args.what == "restart":
        from .bench.restart import run as run_restart
        return run_restart(quick=args.quick)
    if args.what == "web":
        from .bench.web import run as run_web
        return run_web(quick=args.quick, minutes=args.minutes, pages=args.pages)
    if args.what == "links":
        from .bench.links import run as run_links
        return run_links(quick=args.quick)
    if args.what == "zenoh":
        from .bench.zenoh import run as run_zenoh
        return run_zenoh(quick=args.quick)
    if args.what == "detect":
        from .bench.detect import run as run_detect
        return run_detect(quick=args.quick, plot=args.plot)
    from .bench.sim import run_bench
    return run_bench(args.what, quick=args.quick)
