"""``skinframe run``: a layout run by the daemon, with its status line and end summary."""

from __future__ import annotations

import argparse
import dataclasses
import math
import shutil
import sys
import time
from typing import Any

from skinframe.config.reader import load_layout
from skinframe.config.scenario import load_scenario
from skinframe.engine.clocks import Clock, RealTimeClock, SimulatedClock
from skinframe.errors import ConfigError, ConfigIssue
from skinframe.events.bus import ContactEvent, ControlEvent, EventsLost, FaultEvent
from skinframe.plugin.manager import Plugins, load_plugins
from skinframe.spec import Layout

from .control import link_line
from .main import EXIT_FAILURE, EXIT_OK


def with_seed(layout: Layout, seed: int, plugins: Plugins) -> Layout:
    """The layout with ``seed`` given to every device kind that has a ``seed`` option."""
    devices = {}
    for name, spec in layout.devices.items():
        if "seed" in plugins.registry.get("device", spec.kind).schema:
            spec = dataclasses.replace(spec, options={**spec.options, "seed": seed})
        devices[name] = spec
    return dataclasses.replace(layout, devices=devices)


def _clock_for(layout: Layout, speed: float, plugins: Plugins, emulated: frozenset[str] = frozenset()) -> Clock:
    """The run's clock; hardware runs in real time only (an emulated board follows any factor)."""
    if speed != 1.0:
        hardware = [n for n, d in layout.devices.items()
                    if not plugins.registry.get("device", d.kind).simulated and n not in emulated]
        if hardware:
            raise ConfigError([_cli_issue(f"--speed {speed:g}: device '{hardware[0]}' is hardware and runs in real "
                                          "time only (use --speed 1)")])
    return SimulatedClock(layout.tick_s) if math.isinf(speed) else RealTimeClock(layout.tick_s, speed)


def _cli_issue(message: str) -> Any:
    return ConfigIssue("<command line>", 1, 1, "", message)


def run(args: argparse.Namespace) -> int:
    layout = load_layout(args.layout)
    plugins = load_plugins(layout.plugins)
    if args.seed is not None:
        layout = with_seed(layout, args.seed, plugins)
    scenario = load_scenario(args.scenario, layout) if args.scenario else None
    if args.duration is None and math.isinf(args.speed):
        raise ConfigError([_cli_issue("--speed max needs --duration (a simulated run would never end)")])
    emulated: dict[str, Any] = {}
    if args.emulate:
        layout, emulated = _emulated(layout, plugins, args, scenario)
    try:
        clock = _clock_for(layout, args.speed, plugins, emulated=frozenset(emulated))
        return _run_daemon(layout, plugins, scenario, clock, args)
    finally:
        for link in emulated.values():
            link.stop()


def _run_daemon(layout: Layout, plugins: Plugins, scenario: Any, clock: Clock, args: argparse.Namespace) -> int:
    from skinframe.engine.telemetry import TelemetryRecorder
    from skinframe.service.daemon import Daemon
    layout = _with_zenoh(layout, plugins, args)
    serve = args.serve if args.serve is not None else clock.realtime or bool(args.web) or bool(layout.transports)
    if args.web and not serve:
        raise ConfigError([_cli_issue("--web serves the dashboard beside the daemon's socket: drop --no-serve")])
    token = None
    if args.tcp and not args.token_file:
        raise ConfigError([_cli_issue("--tcp needs --token-file (TCP clients authenticate with its token)")])
    if args.token_file:
        token = _read_token(args.token_file)
    if args.web or args.metrics:
        _require_web_extra(args)
    daemon = Daemon(layout, plugins, clock, scenario=scenario, serve=serve, socket=args.socket,
                    socket_mode=args.socket_mode,
                    socket_group=args.socket_group, tcp=args.tcp if serve else None, token=token,
                    web=args.web, web_rate_hz=args.web_rate, metrics=args.metrics)
    skin = daemon.skin
    if args.record:
        daemon.recorder = TelemetryRecorder(args.record, skin.loops, max_bytes=int(args.record_max_mb * 1e6)
                                            if args.record_max_mb else None, keep=args.record_keep,
                                            overwrite=args.force)
    status = StatusLine(skin, enabled=not args.quiet and sys.stderr.isatty())
    if not args.quiet:
        skin.subscribe(status.event, name="cli")
    duration = args.duration if args.duration is not None else math.inf
    first_tick: dict[str, float | None] = {}

    def on_tick(info: Any) -> None:
        if not first_tick:
            first_tick["after_s"] = time.monotonic() - args.started_monotonic_s
        status.tick(info)
    summary = daemon.run(duration, on_tick=on_tick)
    status.clear()
    print(format_summary(skin, summary, args.record, first_tick.get("after_s")))
    return EXIT_FAILURE if summary.failed else EXIT_OK


def wants_zenoh(args: argparse.Namespace) -> bool:
    """Whether the command line asks for Zenoh (``--zenoh`` or any ``--zenoh-*`` option)."""
    return bool(args.zenoh or args.zenoh_connect or args.zenoh_listen or args.zenoh_config)


def _with_zenoh(layout: Layout, plugins: Plugins, args: argparse.Namespace) -> Layout:
    """The layout with the command line's Zenoh options: over its own ``zenoh`` transport's, or
    as a new transport ``zenoh``."""
    if not wants_zenoh(args):
        return layout
    from skinframe.plugin.schema import defaults
    from skinframe.service.zenoh.session import check_endpoint, require_zenoh
    from skinframe.spec import TransportSpec, frozen_map
    require_zenoh()
    schema = plugins.registry.get("transport", "zenoh").schema
    name = next((n for n, t in layout.transports.items() if t.kind == "zenoh"), "zenoh")
    options = {**defaults(schema), **(layout.transports[name].options if name in layout.transports else {})}
    for endpoint in (*args.zenoh_listen, *args.zenoh_connect):
        try:
            check_endpoint(endpoint)
        except ValueError as exc:
            raise ConfigError([_cli_issue(f"Zenoh endpoint {endpoint!r}: expected {exc}")]) from None
    if args.zenoh_listen:
        options["listen"] = tuple(args.zenoh_listen)
    if args.zenoh_connect:
        options["connect"] = tuple(args.zenoh_connect)
    if args.zenoh_config:
        options["config_file"] = args.zenoh_config
    transports = {**layout.transports, name: TransportSpec(name, "zenoh", frozen_map(options))}
    return dataclasses.replace(layout, transports=frozen_map(transports))


def _require_web_extra(args: argparse.Namespace) -> None:
    """--web needs aiohttp, --metrics prometheus-client: say so before anything opens."""
    from importlib.util import find_spec
    missing = [f"{flag} needs {package}" for flag, package, asked in (("--web", "aiohttp", args.web),
                                                                       ("--metrics", "prometheus_client",
                                                                        args.metrics))
               if asked and find_spec(package) is None]
    if missing:
        raise ConfigError([_cli_issue(f"{'; '.join(missing)}: pip install 'skinframe[web]'")])


def _read_token(path: str) -> str:
    try:
        token = open(path, encoding="utf-8").read().strip()
    except OSError as exc:
        raise ConfigError([_cli_issue(f"--token-file {path}: {exc.strerror or exc}")]) from None
    if len(token) < 16:
        raise ConfigError([_cli_issue(f"--token-file {path}: the token must be at least 16 characters")])
    return token


def _emulated(layout: Layout, plugins: Plugins, args: argparse.Namespace,
              scenario: Any) -> tuple[Layout, dict[str, Any]]:
    """Emulated boards for the layout's can and serial boards, playing its scenario."""
    from skinframe.config.scenario import merge
    if math.isinf(args.speed):
        raise ConfigError([_cli_issue("--emulate: emulated boards run against the wall clock (use --speed 1 or a "
                                      "factor like 10, not max)")])
    played = merge(layout.scenario, scenario) if scenario else layout.scenario
    emulated = plugins.pm.hook.skinframe_emulate(layout=layout, speed=args.speed, options={"seed": args.seed or 0},
                                                 scenario=played)
    if emulated is None:
        raise ConfigError([_cli_issue("--emulate: no plugin provides emulated boards (the lab's, "
                                      "skinframe.lab.commands, is a built-in: is it disabled?)")])
    layout, links = emulated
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
        elif isinstance(event, ControlEvent):
            where = f" loop {event.loop}" if event.loop else ""
            line = f"[{event.t:9.1f} s] #{event.seq} {event.action}{where}: {event.detail} ({event.source})"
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


def format_summary(skin: Any, summary: Any, record: str | None, first_tick_after_s: float | None = None) -> str:
    """The end-of-run summary printed by ``skinframe run`` (``first_tick_after_s``: when the
    first tick came, counted from the command's start: skinframe's first import, or the call of
    :func:`~skinframe.cli.main.main` by a program that imported it long before)."""
    numbered = f" (#{summary.last_seq - summary.events + 1} to #{summary.last_seq})" if summary.events else ""
    lines = [f"run ended ({summary.reason}): {summary.sim_s:.1f} s simulated in {summary.wall_s:.2f} s wall "
             f"({summary.speed:.0f}x), {summary.ticks} ticks, {summary.events} events{numbered}"]
    if summary.overruns or summary.missed_ticks:
        lines.append(f"  deadline overruns {summary.overruns} (by stage: "
                     + ", ".join(f"{k} {v}" for k, v in summary.overruns_by_stage.items() if v)
                     + f"), missed ticks {summary.missed_ticks}")
    if summary.jitter.count:
        lines.append(f"  tick start jitter: p50 {summary.jitter.percentile(50) * 1e3:.2f} ms, "
                     f"p99 {summary.jitter.percentile(99) * 1e3:.2f} ms, max {summary.jitter.max_s * 1e3:.2f} ms")
    if first_tick_after_s is not None:
        lines.append(f"  start-up: first tick {first_tick_after_s:.2f} s after the command started, taking "
                     f"{summary.first_tick_s * 1e3:.1f} ms (controllers and observers prepared in {skin.prepare_s:.2f} s)")
    tick = summary.tick_time
    if tick.count:
        lines.append(f"  tick time: p50 {tick.percentile(50) * 1e3:.2f} ms, p99 {tick.percentile(99) * 1e3:.2f} ms, "
                     f"max {tick.max_s * 1e3:.2f} ms")
    stage = ", ".join(f"{k} {v.mean_s * 1e6:.0f}" for k, v in summary.stage_stats.items())
    lines.append(f"  mean stage time (us): {stage}")
    for lr in skin.loops:
        trip = summary.trips.get(lr.spec.name)
        past = [h for h in summary.trip_history if h["loop"] == lr.spec.name]
        state = f"TRIPPED: {trip}" if trip else f"tripped {len(past)} time(s), cleared" if past else "ran without trips"
        lines.append(f"  loop {lr.spec.name}: {state}; left in its safe state (Peltier off, pump off, valves closed)")
        for h in past:
            cleared = f"; cleared at {h['cleared_t']:.1f} s" if h["cleared_t"] is not None else "; still latched"
            lines.append(f"    trip at {h['t']:.1f} s ({h['source']}): {h['reason']}{cleared}")
        for p in lr.spec.patches:
            f = summary.final.get(p.name)
            if f:
                lines.append(f"    {p.name}: {f['controlled_c']:.2f} degC (target {f['target_c']:g})")
    lines.extend(f"  {link_line(device, counts)}" for device, counts in summary.links.items())
    lines.extend(f"  FAILED: {failure}" for failure in summary.failures)
    if record:
        lines.append(f"  telemetry: {record}")
    return "\n".join(lines)

