"""The ``skinframe`` command: run, check, plugins, bench.

Exit codes: 0 success, 1 a run-time failure (a plugin or device that failed to start),
2 a wrong layout, scenario or command line.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import re
import shutil
import sys
import time
from typing import Any, Sequence

from skinframe import __version__
from skinframe.config.reader import load_layout, summarize
from skinframe.config.scenario import load_scenario
from skinframe.engine.clocks import Clock, RealTimeClock, SimulatedClock
from skinframe.errors import ConfigError, PluginError, SkinframeError
from skinframe.events.bus import ContactEvent, EventsLost, FaultEvent
from skinframe.plugin.manager import Plugins, load_plugins
from skinframe.plugin.schema import describe
from skinframe.spec import Layout

EXIT_OK, EXIT_FAILURE, EXIT_CONFIG = 0, 1, 2
_DURATION = re.compile(r"^\s*(\d+(?:\.\d*)?)\s*(ms|s|m|min|h)?\s*$")
_UNIT_S = {None: 1.0, "s": 1.0, "ms": 1e-3, "m": 60.0, "min": 60.0, "h": 3600.0}


def parse_duration(text: str) -> float:
    """``'30m'``, ``'90s'``, ``'1.5h'``, ``'120'`` (seconds) -> seconds."""
    m = _DURATION.match(text)
    if not m:
        raise argparse.ArgumentTypeError(f"invalid duration {text!r} (expected e.g. 90s, 30m, 1.5h)")
    return float(m.group(1)) * _UNIT_S[m.group(2)]


def parse_speed(text: str) -> float:
    """``'max'`` -> inf (simulated clock), else a positive factor of real time."""
    if text == "max":
        return math.inf
    try:
        speed = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid speed {text!r} (expected max, 1 or a factor like 10)") from None
    if not speed > 0 or not math.isfinite(speed):
        raise argparse.ArgumentTypeError(f"invalid speed {text!r} (expected a positive factor)")
    return speed


def _factor(text: str) -> float:
    speed = parse_speed(text)
    if math.isinf(speed):
        raise argparse.ArgumentTypeError("an emulated board runs against the wall clock (expected a factor like 1 "
                                         "or 10, not max)")
    return speed


def _host_port(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        number = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid address {text!r} (expected [HOST:]PORT)") from None
    if not 0 <= number <= 65535:
        raise argparse.ArgumentTypeError(f"invalid port {number}")
    return host or "127.0.0.1", number


def _client_options(parser: argparse.ArgumentParser) -> None:
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--socket", metavar="PATH", help="the daemon's socket (default: the only one running)")
    where.add_argument("--skin", metavar="NAME", help="the daemon of this skin")
    where.add_argument("--tcp", metavar="[HOST:]PORT", type=_host_port, help="a daemon serving TCP")
    parser.add_argument("--token-file", metavar="FILE", help="the token for --tcp")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="skinframe", description="Run and check soft thermal robot skins.")
    parser.add_argument("--version", action="version", version=f"skinframe {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    parser.add_argument("--log-format", choices=("text", "json"), default="text",
                        help="log lines as text or as JSON objects (for journald or a log shipper)")
    # -v and --log-format work before or after the command (`skinframe run L -v`)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                        help="more log output (-vv for debug)")
    common.add_argument("--log-format", choices=("text", "json"), default=argparse.SUPPRESS,
                        help="log lines as text or as JSON objects")
    sub = parser.add_subparsers(dest="command", required=True)
    original = sub.add_parser
    sub.add_parser = lambda *a, **k: original(*a, parents=[common], **k)  # type: ignore[method-assign]

    run = sub.add_parser("run", help="run a skin layout (simulated or real boards)")
    run.add_argument("layout")
    run.add_argument("--duration", type=parse_duration, default=None,
                     help="run time, e.g. 90s, 30m, 2h (default: until interrupted)")
    run.add_argument("--speed", type=parse_speed, default=1.0,
                     help="max (simulated clock, as fast as possible), 1 (real time, default) or a factor")
    run.add_argument("--record", metavar="FILE", help="write telemetry (CSV, one row per tick)")
    run.add_argument("--scenario", metavar="FILE", help="touches, faults and target changes to play")
    run.add_argument("--seed", type=int, default=None, help="seed of every simulated device")
    run.add_argument("--quiet", action="store_true", help="no status line and no event lines")
    run.add_argument("--emulate", action="store_true",
                     help="drive emulated reference boards (in this process) instead of the layout's can and "
                          "serial boards")
    serve = run.add_mutually_exclusive_group()
    serve.add_argument("--serve", dest="serve", action="store_true", default=None,
                       help="serve events and control on a socket (default: in real time, not with --speed max)")
    serve.add_argument("--no-serve", dest="serve", action="store_false", help="serve nothing")
    run.add_argument("--socket", metavar="PATH", help="the Unix socket (default: <runtime dir>/<skin>.sock)")
    run.add_argument("--socket-mode", type=lambda x: int(x, 8), default=None, metavar="MODE",
                     help="its permissions, octal (default 600; 660 with --socket-group)")
    run.add_argument("--socket-group", metavar="GROUP", help="the group that may use the socket")
    run.add_argument("--tcp", metavar="[HOST:]PORT", type=_host_port,
                     help="also serve on TCP (host default 127.0.0.1), with the token of --token-file")
    run.add_argument("--token-file", metavar="FILE", help="a file holding the TCP clients' token")
    run.add_argument("--record-max-mb", type=float, default=None, metavar="MB",
                     help="rotate the telemetry file at this size (FILE -> FILE.1 -> ...)")
    run.add_argument("--record-keep", type=int, default=5, metavar="N", help="rotated telemetry files kept (5)")

    events = sub.add_parser("events", help="print a daemon's events (JSON lines), or a stored database's")
    _client_options(events)
    events.add_argument("--db", metavar="FILE", help="read an event store (a sqlite sink's file) instead")
    events.add_argument("--since", type=int, default=None, metavar="SEQ",
                        help="events after SEQ (default: every stored one; with --follow, only new ones)")
    events.add_argument("--patch", default="*", metavar="GLOB", help="only these patches (e.g. 'arm.*')")
    events.add_argument("--phase", choices=("start", "end"), action="append", help="only these contact phases")
    events.add_argument("--label", action="append", help="only these contact labels")
    events.add_argument("--kind", choices=("contact", "fault"), action="append", help="only these kinds")
    events.add_argument("--follow", action="store_true", help="then wait for new events (until Ctrl-C)")
    events.add_argument("--text", action="store_true", help="one readable line per event instead of JSON")

    status = sub.add_parser("status", help="a running daemon's loops and patches")
    _client_options(status)
    status.add_argument("--json", action="store_true", help="the status as JSON")
    setter = sub.add_parser("set", help="set a patch's target on a running daemon")
    _client_options(setter)
    setter.add_argument("patch", help="a patch name or glob")
    setter.add_argument("target_c", type=float, help="degC")
    for op, text in (("pause", "hold a loop in its safe state"), ("resume", "let a paused loop run again"),
                     ("clear", "clear a loop's latched trip")):
        p = sub.add_parser(op, help=text + " on a running daemon")
        _client_options(p)
        p.add_argument("loop")

    plot = sub.add_parser("plot", help="draw a telemetry file (needs matplotlib: pip install 'skinframe[plot]')")
    plot.add_argument("telemetry", metavar="FILE")
    plot.add_argument("--patch", default="*", metavar="GLOB", help="only these patches")
    plot.add_argument("-o", "--output", metavar="OUT", help="PNG or PDF (default: FILE with .png)")

    emulate = sub.add_parser("emulate", help="emulate the reference board of a layout's can or serial device")
    emulate.add_argument("layout")
    emulate.add_argument("--device", help="which board (default: the layout's only can/serial board)")
    where = emulate.add_mutually_exclusive_group(required=True)
    where.add_argument("--can", metavar="INTERFACE:CHANNEL", help="a python-can bus, e.g. socketcan:vcan0")
    where.add_argument("--serial", metavar="LINK", help="a new pseudo-terminal, named by the symbolic link LINK")
    emulate.add_argument("--node", type=int, default=None, help="CAN node id (default: the layout's)")
    emulate.add_argument("--speed", type=_factor, default=1.0, help="times real time (default 1)")
    emulate.add_argument("--seed", type=int, default=0, help="seed of the simulated sensors' noise")
    emulate.add_argument("--preset", default=None, help="simulator parameter set (default: default)")
    emulate.add_argument("--duration", type=parse_duration, default=None, help="board time to run (default: "
                                                                               "until stopped)")

    dbc = sub.add_parser("dbc", help="print the reference board's DBC for a node id")
    dbc.add_argument("--node", type=int, default=1, choices=range(1, 16), metavar="N", help="node id 1..15")

    check = sub.add_parser("check", help="validate a layout and print its summary")
    check.add_argument("layout")

    plugins = sub.add_parser("plugins", help="list every kind with its plugin and version")
    plugins.add_argument("--options", action="store_true", help="also list each kind's options")

    bench = sub.add_parser("bench", help="benchmarks (figures for notes, not tests)")
    bench.add_argument("what", choices=("sim", "tick", "mpc", "detect", "events", "soak", "faults"),
                       help="sim: simulator speed and step-test identification; tick: whole-tick time against "
                            "patches; mpc: controller tracking and solve time; detect: contact detection; events: "
                            "delivery to subscriber processes; soak: 24 simulated hours of the forearm; "
                            "faults: injected faults, time to safe and worst temperatures")
    bench.add_argument("--quick", action="store_true", help="shorter runs")
    bench.add_argument("--plot", metavar="FILE",
                       help="mpc: also draw Experiment 1; detect: Experiment 2 (PNG or PDF; needs matplotlib)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``skinframe`` command; returns the exit code."""
    args = build_parser().parse_args(argv)
    from skinframe.service import logs
    logs.configure([logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)], args.log_format)
    try:
        if args.command == "check":
            return _check(args)
        if args.command == "plugins":
            return _plugins(args)
        if args.command == "emulate":
            from skinframe.lab.emulator.command import run as run_emulator
            return run_emulator(args)
        if args.command == "dbc":
            from skinframe_plugins.can.mapping import reference_dbc_text
            sys.stdout.write(reference_dbc_text(args.node))
            return EXIT_OK
        if args.command in ("events", "status", "set", "pause", "resume", "clear"):
            from .control import run_client_command
            return run_client_command(args)
        if args.command == "plot":
            from .plot import run_plot
            return run_plot(args)
        if args.command == "bench":
            if args.what == "mpc":
                from skinframe.lab.bench.mpc import run as run_mpc_bench
                return run_mpc_bench(quick=args.quick, plot=args.plot)
            if args.what == "soak":
                from skinframe.lab.soak import run as run_soak
                return run_soak(quick=args.quick)
            if args.what == "faults":
                from skinframe.lab.faults import run as run_faults
                return run_faults()
            if args.what == "events":
                from skinframe.lab.bench.events import run as run_events_bench
                return run_events_bench(quick=args.quick)
            if args.what == "detect":
                from skinframe.lab.bench.detect import run as run_detect_bench
                return run_detect_bench(quick=args.quick, plot=args.plot)
            from skinframe.lab.bench.sim import run_bench
            return run_bench(args.what, quick=args.quick)
        return _run(args)
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        n = len(exc.issues)
        print(f"{n} problem{'s' if n != 1 else ''} found", file=sys.stderr)
        return EXIT_CONFIG
    except PluginError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except SkinframeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except OSError as exc:  # e.g. a telemetry file that cannot be written
        print(f"error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_FAILURE


def _check(args: argparse.Namespace) -> int:
    layout = load_layout(args.layout)
    print(summarize(layout))
    print("layout OK")
    return EXIT_OK


def _plugins(args: argparse.Namespace) -> int:
    plugins = load_plugins()
    rows = [(k.name, k.label, k.plugin, k.version or "-", k.doc) for k in plugins.registry]
    widths = [max(len(r[i]) for r in rows + [("kind", "category", "plugin", "version", "")]) for i in range(4)]
    head = ("kind", "category", "plugin", "version")
    print("  ".join(h.ljust(w) for h, w in zip(head, widths)) + "  description")
    for r, kind in zip(rows, plugins.registry):
        print("  ".join(c.ljust(w) for c, w in zip(r[:4], widths)) + "  " + r[4])
        if args.options:
            for name, field in kind.schema.items():
                default = "required" if field.required else f"default {field.default!r}"
                print(f"      {name}: {describe(field)}, {default}" + (f" -- {field.doc}" if field.doc else ""))
    return EXIT_OK


def with_seed(layout: Layout, seed: int, plugins: Plugins) -> Layout:
    """The layout with ``seed`` given to every device kind that has a ``seed`` option."""
    devices = {}
    for name, spec in layout.devices.items():
        if "seed" in plugins.registry.get("device", spec.kind).schema:
            spec = dataclasses.replace(spec, options={**spec.options, "seed": seed})
        devices[name] = spec
    return dataclasses.replace(layout, devices=devices)


def _clock_for(layout: Layout, speed: float, plugins: Plugins, emulated: set[str] = frozenset()) -> Clock:
    """The run's clock; hardware runs in real time only (an emulated board follows any factor)."""
    if speed != 1.0:
        hardware = [n for n, d in layout.devices.items()
                    if not plugins.registry.get("device", d.kind).simulated and n not in emulated]
        if hardware:
            raise ConfigError([_cli_issue(f"--speed {speed:g}: device '{hardware[0]}' is hardware and runs in real "
                                          "time only (use --speed 1)")])
    return SimulatedClock(layout.tick_s) if math.isinf(speed) else RealTimeClock(layout.tick_s, speed)


def _cli_issue(message: str) -> Any:
    from skinframe.errors import ConfigIssue
    return ConfigIssue("<command line>", 1, 1, "", message)


def _run(args: argparse.Namespace) -> int:
    layout = load_layout(args.layout)
    plugins = load_plugins(layout.plugins)
    if args.seed is not None:
        layout = with_seed(layout, args.seed, plugins)
    scenario = load_scenario(args.scenario, layout) if args.scenario else None
    if args.duration is None and math.isinf(args.speed):
        raise ConfigError([_cli_issue("--speed max needs --duration (a simulated run would never end)")])
    emulated: dict[str, Any] = {}
    if args.emulate:
        layout, emulated = _emulated(layout, args, scenario)
    try:
        clock = _clock_for(layout, args.speed, plugins, emulated=set(emulated))
        return _run_daemon(layout, plugins, scenario, clock, args)
    finally:
        for link in emulated.values():
            link.stop()


def _run_daemon(layout: Layout, plugins: Plugins, scenario: Any, clock: Clock, args: argparse.Namespace) -> int:
    from skinframe.engine.telemetry import TelemetryRecorder
    from skinframe.service.daemon import Daemon
    serve = args.serve if args.serve is not None else clock.realtime
    token = None
    if args.tcp:
        if not args.token_file:
            raise ConfigError([_cli_issue("--tcp needs --token-file (TCP clients authenticate with its token)")])
        token = _read_token(args.token_file)
    daemon = Daemon(layout, plugins, clock, scenario=scenario, serve=serve, socket=args.socket,
                    socket_mode=args.socket_mode,
                    socket_group=args.socket_group, tcp=args.tcp if serve else None, token=token)
    skin = daemon.skin
    if args.record:
        daemon.recorder = TelemetryRecorder(args.record, skin.loops, max_bytes=int(args.record_max_mb * 1e6)
                                            if args.record_max_mb else None, keep=args.record_keep)
    status = StatusLine(skin, enabled=not args.quiet and sys.stderr.isatty())
    if not args.quiet:
        skin.subscribe(status.event, name="cli")
    duration = args.duration if args.duration is not None else math.inf
    summary = daemon.run(duration, on_tick=status.tick)
    status.clear()
    print(format_summary(skin, summary, args.record))
    return EXIT_OK


def _read_token(path: str) -> str:
    try:
        token = open(path, encoding="utf-8").read().strip()
    except OSError as exc:
        raise ConfigError([_cli_issue(f"--token-file {path}: {exc.strerror or exc}")]) from None
    if len(token) < 16:
        raise ConfigError([_cli_issue(f"--token-file {path}: the token must be at least 16 characters")])
    return token


def _emulated(layout: Layout, args: argparse.Namespace, scenario: Any) -> tuple[Layout, dict[str, Any]]:
    """Emulated boards for the layout's can and serial boards, playing its scenario."""
    from skinframe.config.scenario import merge
    from skinframe.lab.emulator import emulate_layout
    if math.isinf(args.speed):
        raise ConfigError([_cli_issue("--emulate: emulated boards run against the wall clock (use --speed 1 or a "
                                      "factor like 10, not max)")])
    played = merge(layout.scenario, scenario) if scenario else layout.scenario
    layout, links = emulate_layout(layout, speed=args.speed, options={"seed": args.seed or 0}, scenario=played)
    if not links:
        raise ConfigError([_cli_issue(f"--emulate: {layout.source} has no can or serial board driving a loop")])
    for name, link in links.items():
        print(f"emulated board '{name}' on {link.description}", file=sys.stderr)
    return layout, links


class StatusLine:
    """A live one-line status on a terminal: run time, temperatures vs targets, events."""

    def __init__(self, skin: Any, enabled: bool) -> None:
        self.skin = skin
        self.enabled = enabled
        self.events = 0
        self._last = 0.0

    def event(self, event: Any) -> None:
        self.events += 1
        if isinstance(event, ContactEvent):
            line = (f"[{event.t:9.1f} s] #{event.seq} contact {event.phase} {event.patch} ({event.label} "
                    f"{event.confidence:.0%}, peak {event.peak_w:.2f} W, {event.energy_j:.1f} J)")
        elif isinstance(event, FaultEvent):
            where = f" loop {event.loop}" if event.loop else ""
            line = f"[{event.t:9.1f} s] #{event.seq} fault{where}: {event.reason} ({event.source})"
        elif isinstance(event, EventsLost):
            line = f"{event.count} events lost (#{event.first_seq}..#{event.last_seq})"
        else:
            return
        self.clear()
        print(line, file=sys.stderr, flush=True)

    def tick(self, info: Any) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < 0.25:
            return
        self._last = now
        parts = [f"t {info.t:8.1f} s"]
        for lr in self.skin.loops:
            s = lr.state
            if s is None:
                continue
            parts.append(f"{lr.spec.name}: {'SAFE' if lr.tripped else 'ok'} P {s.peltier_c:5.1f}")
            for p in lr.spec.patches:
                parts.append(f"{p.name} {s.controlled_c[p.index]:5.2f}/{lr.target[p.index]:g}")
        parts.append(f"events {self.events}")
        width = shutil.get_terminal_size((120, 20)).columns - 1
        text = "  ".join(parts)
        sys.stderr.write("\r" + (text[: width - 3] + "..." if len(text) > width else text.ljust(width)))
        sys.stderr.flush()

    def clear(self) -> None:
        if self.enabled:
            width = shutil.get_terminal_size((120, 20)).columns - 1
            sys.stderr.write("\r" + " " * width + "\r")
            sys.stderr.flush()


def format_summary(skin: Any, summary: Any, record: str | None) -> str:
    """The end-of-run summary printed by ``skinframe run``."""
    lines = [f"run ended ({summary.reason}): {summary.sim_s:.1f} s simulated in {summary.wall_s:.2f} s wall "
             f"({summary.speed:.0f}x), {summary.ticks} ticks, {summary.events} events"]
    if summary.overruns or summary.missed_ticks:
        lines.append(f"  deadline overruns {summary.overruns} (by stage: "
                     + ", ".join(f"{k} {v}" for k, v in summary.overruns_by_stage.items() if v)
                     + f"), missed ticks {summary.missed_ticks}")
    if summary.jitter.count:
        lines.append(f"  tick start jitter: p50 {summary.jitter.percentile(50) * 1e3:.2f} ms, "
                     f"p99 {summary.jitter.percentile(99) * 1e3:.2f} ms, max {summary.jitter.max_s * 1e3:.2f} ms")
    stage = ", ".join(f"{k} {v.mean_s * 1e6:.0f}" for k, v in summary.stage_stats.items())
    lines.append(f"  mean stage time (us): {stage}")
    for lr in skin.loops:
        trip = summary.trips.get(lr.spec.name)
        lines.append(f"  loop {lr.spec.name}: " + (f"TRIPPED: {trip}" if trip else "ran without trips")
                     + "; left in its safe state (Peltier off, pump off, valves closed)")
        for p in lr.spec.patches:
            f = summary.final.get(p.name)
            if f:
                lines.append(f"    {p.name}: {f['controlled_c']:.2f} degC (target {f['target_c']:g})")
    if record:
        lines.append(f"  telemetry: {record}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
