"""The ``skinframe`` command line: its parser, the table of commands, and ``main``.

Exit codes: 0 success, 1 a run-time failure (a plugin or device that failed to start),
2 a wrong layout, scenario or command line.
"""

from __future__ import annotations

import argparse
import logging
import math
import re
import sys
import time
from typing import Sequence

import skinframe
from skinframe import __version__
from skinframe.errors import ConfigError, PluginError, SkinframeError
from skinframe.plugin.manager import Plugins, load_plugins

EXIT_OK, EXIT_FAILURE, EXIT_CONFIG = 0, 1, 2
_DURATION = re.compile(r"^\s*(\d+(?:\.\d*)?)\s*(ms|s|m|min|h)?\s*$")
_UNIT_S = {None: 1.0, "s": 1.0, "ms": 1e-3, "m": 60.0, "min": 60.0, "h": 3600.0}


def parse_duration(text: str) -> float:
    """``'30m'``, ``'90s'``, ``'1.5h'``, ``'120'`` (seconds) -> seconds."""
    m = _DURATION.match(text)
    if not m:
        raise argparse.ArgumentTypeError(f"invalid duration {text!r} (expected e.g. 90s, 30m, 1.5h)")
    seconds = float(m.group(1)) * _UNIT_S[m.group(2)]
    if not 0 < seconds < math.inf:
        raise argparse.ArgumentTypeError(f"invalid duration {text!r} (expected more than 0, e.g. 90s)")
    return seconds


def positive(text: str) -> float:
    """A number above 0 (``--record-max-mb``)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid number {text!r}") from None
    if not 0 < value < math.inf:
        raise argparse.ArgumentTypeError(f"expected a number above 0 (got {text})")
    return value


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


def factor(text: str) -> float:
    """A speed factor for something that runs against the wall clock (``max`` refused)."""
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


def _zenoh_options(parser: argparse.ArgumentParser, daemon: bool) -> None:
    what = "publish events, telemetry, history and control on Zenoh (needs skinframe[zenoh])" if daemon else \
        "every daemon on a Zenoh network instead of one on this machine (--skin: a glob; needs skinframe[zenoh])"
    parser.add_argument("--zenoh", action="store_true", help=what)
    parser.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                        help="a Zenoh endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable)")
    parser.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                        help="a Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)")
    parser.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config file (the options above "
                                                               "override it)")


def build_parser(plugins: Plugins | None = None) -> argparse.ArgumentParser:
    """The ``skinframe`` command line: the core's commands, then those plugins add
    (``skinframe_add_commands``). Every command's parser sets ``handler(args) -> int``."""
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
    run.add_argument("--record", metavar="FILE", help="write telemetry (CSV, one row per tick; an existing FILE "
                                                      "is rotated to FILE.1, not overwritten)")
    run.add_argument("--force", action="store_true", help="with --record: overwrite an existing FILE")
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
    run.add_argument("--token-file", metavar="FILE", help="a file holding the token of TCP clients and of the "
                                                          "dashboard's controls")
    run.add_argument("--web", metavar="[HOST:]PORT", type=_host_port,
                     help="serve the live dashboard (host default 127.0.0.1; needs skinframe[web]); its "
                          "controls need the token of --token-file")
    run.add_argument("--web-rate", type=positive, default=4.0, metavar="HZ",
                     help="how often open pages get new data (default 4 per second)")
    run.add_argument("--metrics", metavar="[HOST:]PORT", type=_host_port,
                     help="serve Prometheus metrics on /metrics (host default 127.0.0.1; needs skinframe[web])")
    run.add_argument("--record-max-mb", type=positive, default=None, metavar="MB",
                     help="rotate the telemetry file at this size (FILE -> FILE.1 -> ...)")
    run.add_argument("--record-keep", type=int, default=5, metavar="N", help="rotated telemetry files kept (5)")
    _zenoh_options(run, daemon=True)

    events = sub.add_parser("events", help="print a daemon's events (JSON lines), or a stored database's")
    _client_options(events)
    events.add_argument("--db", metavar="FILE", help="read an event store (a sqlite sink's file) instead")
    events.add_argument("--since", type=int, default=None, metavar="SEQ",
                        help="events after SEQ (default: every stored one; with --follow, only new ones)")
    events.add_argument("--patch", default="*", metavar="GLOB", help="only these patches (e.g. 'arm.*')")
    events.add_argument("--phase", choices=("start", "end"), action="append", help="only these contact phases")
    events.add_argument("--label", action="append", help="only these contact labels")
    events.add_argument("--kind", choices=("contact", "fault"), action="append", help="only these kinds")
    events.add_argument("--follow", action="store_true",
                        help="then wait for new events (until Ctrl-C); exit 1 if the daemon goes away")
    events.add_argument("--reconnect", action="store_true",
                        help="with --follow: when the daemon goes away, wait for it and go on after the last "
                             "event shown (nothing stored is lost or shown twice)")
    events.add_argument("--text", action="store_true", help="one readable line per event instead of JSON")

    _zenoh_options(events, daemon=False)
    status = sub.add_parser("status", help="a running daemon's loops and patches")
    _client_options(status)
    _zenoh_options(status, daemon=False)
    status.add_argument("--json", action="store_true", help="the status as JSON")
    setter = sub.add_parser("set", help="set a patch's target on a running daemon")
    _client_options(setter)
    setter.add_argument("patch", help="a patch name or glob")
    setter.add_argument("target_c", type=float, help="degC")
    control = []
    for op, text in (("pause", "hold a loop in its safe state"), ("resume", "let a paused loop run again"),
                     ("clear", "clear a loop's latched trip")):
        p = sub.add_parser(op, help=text + " on a running daemon")
        _client_options(p)
        p.add_argument("loop")
        control.append(p)

    plot = sub.add_parser("plot", help="draw a telemetry file (needs matplotlib: pip install 'skinframe[plot]')")
    plot.add_argument("telemetry", metavar="FILE")
    plot.add_argument("--patch", default="*", metavar="GLOB", help="only these patches")
    plot.add_argument("-o", "--output", metavar="OUT", help="PNG or PDF (default: FILE with .png)")

    check = sub.add_parser("check", help="validate a layout (and a scenario for it) and print its summary, "
                                         "with the patches its observers will see poorly")
    check.add_argument("layout")
    check.add_argument("--scenario", metavar="FILE", help="also validate this scenario file against the layout")

    from .tune_args import add_parser as add_tune
    add_tune(sub, parse_speed, positive)

    plugins_cmd = sub.add_parser("plugins", help="list every kind with its plugin and version")
    plugins_cmd.add_argument("--options", action="store_true", help="also list each kind's options")

    run.set_defaults(handler=_run)
    for client in (events, status, setter, *control):
        client.set_defaults(handler=_client_command)
    plot.set_defaults(handler=_plot)
    check.set_defaults(handler=_check)
    plugins_cmd.set_defaults(handler=_plugins)
    sub.choices["tune"].set_defaults(handler=_tune)
    (plugins or load_plugins()).pm.hook.skinframe_add_commands(subparsers=sub)
    return parser


#: A call of :func:`main` this long after skinframe's first import is a program's that imported
#: it before, not a command's start: its start-up is then counted from the call
IMPORT_TO_MAIN_S = 1.0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``skinframe`` command; returns the exit code."""
    called = time.monotonic()
    args = build_parser().parse_args(argv)
    imported = skinframe.IMPORTED_MONOTONIC_S
    args.started_monotonic_s = imported if called - imported < IMPORT_TO_MAIN_S else called
    from skinframe.service import logs
    logs.configure([logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)], args.log_format)
    try:
        return int(args.handler(args))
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


def _run(args: argparse.Namespace) -> int:
    from .run import run
    return run(args)


def _check(args: argparse.Namespace) -> int:
    from .check import check
    return check(args)


def _plugins(args: argparse.Namespace) -> int:
    from .check import plugins
    return plugins(args)


def _client_command(args: argparse.Namespace) -> int:
    from .control import run_client_command
    return run_client_command(args)


def _tune(args: argparse.Namespace) -> int:
    from .tune import run_tune
    return run_tune(args)


def _plot(args: argparse.Namespace) -> int:
    from .plot import run_plot
    return run_plot(args)


if __name__ == "__main__":
    sys.exit(main())
