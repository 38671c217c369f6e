"""The client commands: ``skinframe events``, ``status``, ``set``, ``pause``, ``resume``, ``clear``."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from skinframe.errors import DaemonLost
from skinframe.events.bus import ContactEvent, ControlEvent, EventFilter, EventsLost, FaultEvent
from skinframe.events.wire import event_to_dict
from skinframe.service.client import Client, ClientError

EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2


def _client(args: argparse.Namespace) -> Client:
    token = None
    if getattr(args, "token_file", None):
        token = open(args.token_file, encoding="utf-8").read().strip()
    return Client(args.socket, skin=args.skin, tcp=args.tcp, token=token)


def describe_event(event: Any) -> str:
    """One readable line for an event."""
    if isinstance(event, ContactEvent):
        end = f"..{event.end_s:.1f}" if event.end_s is not None else ""
        where = ""
        if event.link is not None or event.position_m is not None:
            at = "(" + ", ".join(f"{x:g}" for x in event.position_m) + ") m" if event.position_m else ""
            where = " at " + " ".join(x for x in (event.link, at) if x)
        return (f"#{event.seq} [{event.t:.1f} s] contact {event.phase} {event.patch} {event.label}{where} "
                f"(onset {event.onset_s:.1f}{end} s, peak {event.peak_w:.2f} W, {event.energy_j:.1f} J)")
    if isinstance(event, FaultEvent):
        where = f" loop {event.loop}" if event.loop else ""
        return f"#{event.seq} [{event.t:.1f} s] fault{where}: {event.reason} ({event.source})" \
               + (" LATCHED" if event.latched else "")
    if isinstance(event, ControlEvent):
        where = f" loop {event.loop}" if event.loop else ""
        return f"#{event.seq} [{event.t:.1f} s] {event.action}{where}: {event.detail} ({event.source})"
    if isinstance(event, EventsLost):
        return f"{event.count} events lost (#{event.first_seq}..#{event.last_seq})"
    return str(event)


def _print_event(event: Any, text: bool) -> None:
    print(describe_event(event) if text else json.dumps(event_to_dict(event), separators=(",", ":")), flush=True)


def _events(args: argparse.Namespace) -> int:
    phases = frozenset(args.phase) if args.phase else None
    labels = frozenset(args.label) if args.label else None
    kinds = frozenset(args.kind) if args.kind else None
    if args.db:
        from skinframe.events.store import EventStore
        store = EventStore(args.db, readonly=True)
        after = args.since or 0
        flt = EventFilter(args.patch, phases, labels, kinds)
        while True:
            batch = store.query(after, flt, 5000)
            for event in batch:
                _print_event(event, args.text)
            if len(batch) < 5000:
                break
            last_event = batch[-1]
            after = last_event.last_seq if isinstance(last_event, EventsLost) else last_event.seq
        store.close()
        return EXIT_OK
    client = _client(args)
    since = args.since if args.since is not None else (None if args.follow else 0)  # no --follow: all there is
    if args.reconnect and not args.follow:
        print("error: --reconnect needs --follow", file=sys.stderr)
        return EXIT_USAGE
    try:
        for event in client.events(since, args.patch, sorted(phases) if phases else None,
                                   sorted(labels) if labels else None, sorted(kinds) if kinds else None,
                                   follow=args.follow, reconnect=args.reconnect, notify=_say):
            _print_event(event, args.text)
    except KeyboardInterrupt:
        pass
    except DaemonLost as exc:
        print(f"error: {exc}" + (f" (go on with --since {exc.last_seq})" if exc.last_seq is not None else ""),
              file=sys.stderr)
        return EXIT_FAILURE
    return EXIT_OK


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def link_line(device: str, counts: dict[str, int]) -> str:
    """What a device's link counted, as one line: ``link of board1: late writes 2, reconnects 0``."""
    return f"link of {device}: " + (", ".join(f"{kind} {n}" for kind, n in counts.items()) or "nothing counted")


def format_status(status: dict[str, Any]) -> str:
    """``skinframe status`` as a table: per loop a line, per patch a row."""
    lines = [f"skin '{status['skin']}' at {status['t']:.1f} s, last event #{status['last_seq']}"]
    for name, loop in status["loops"].items():
        state = "TRIPPED: " + loop["tripped"] if loop["tripped"] else "PAUSED" if loop["paused"] else "running"
        lines.append(f"loop {name}: {state}; Peltier {_fmt(loop['peltier_c'])} degC (setpoint "
                     f"{_fmt(loop['peltier_setpoint_c'])}), tank {_fmt(loop['tank_c'])} degC, pump "
                     f"{_fmt(loop['pump_duty_pct'], 0)} %, fault flags 0x{loop['fault_flags']:02X}")
        lines.append(f"  {'patch':24} {'cover':>7} {'pipe':>7} {'target':>7} {'heat W':>7}  contact")
        for pname, p in loop["patches"].items():
            lines.append(f"  {pname:24} {_fmt(p.get('surface_c')):>7} {_fmt(p.get('pipe_c')):>7} "
                         f"{_fmt(p['target_c'], 1):>7} {_fmt(p.get('heat_flow_w')):>7}  "
                         f"{'yes' if p['contact'] else 'no'}{'' if p['valid'] else ' (no valid reading)'}")
    lines.extend(link_line(device, counts) for device, counts in status.get("links", {}).items())
    return "\n".join(lines)


def _zenoh_client(args: argparse.Namespace) -> Any:
    from skinframe.service.zenoh.client import ZenohClient
    token = open(args.token_file, encoding="utf-8").read().strip() if getattr(args, "token_file", None) else None
    return ZenohClient(connect=args.zenoh_connect, listen=args.zenoh_listen, config_file=args.zenoh_config,
                       skin=args.skin or "*", token=token)


def _zenoh_events(args: argparse.Namespace) -> int:
    kinds = tuple(args.kind) if args.kind else None
    with _zenoh_client(args) as body:
        since = args.since if args.since is not None else (None if args.follow else 0)
        try:
            for item in body.events(since, follow=args.follow, patch=args.patch, kinds=kinds):
                e = item.event
                if args.phase and getattr(e, "phase", None) not in args.phase:
                    continue
                if args.label and getattr(e, "label", None) not in args.label:
                    continue
                if args.text:
                    print(f"{item.skin}@{item.host} {describe_event(e)}", flush=True)
                else:
                    print(json.dumps({"skin": item.skin, "host": item.host, **event_to_dict(e)},
                                     separators=(",", ":")), flush=True)
        except KeyboardInterrupt:
            pass
    return EXIT_OK


def _zenoh_status(args: argparse.Namespace) -> int:
    with _zenoh_client(args) as body:
        daemons = body.daemons()
        statuses = {skin: body.request(skin, "status")["status"] for skin in daemons}
    if args.json:
        print(json.dumps({skin: {"hosts": daemons[skin], "status": s} for skin, s in statuses.items()}, indent=2))
    elif not statuses:
        matching = f" with a skin matching '{args.skin}'" if args.skin else ""
        print(f"no skinframe daemon on the Zenoh network{matching}")
    else:
        print("\n\n".join(f"[{', '.join(daemons[skin])}] {format_status(s)}" for skin, s in statuses.items()))
    return EXIT_OK


def run_client_command(args: argparse.Namespace) -> int:
    """Run one client command; a refusal or an unreachable daemon is one line on stderr, exit 1."""
    try:
        if getattr(args, "zenoh", False) or getattr(args, "zenoh_connect", None) or getattr(args, "zenoh_config", None):
            if args.command == "events":
                return _zenoh_events(args)
            return _zenoh_status(args)
        if args.command == "events":
            return _events(args)
        client = _client(args)
        if args.command == "status":
            status = client.status()
            print(json.dumps(status, indent=2) if args.json else format_status(status))
        elif args.command == "set":
            client.set_target(args.patch, args.target_c)
            print(f"target of {args.patch} set to {args.target_c:g} degC")
        else:
            getattr(client, args.command)(args.loop)
            print(f"loop {args.loop}: {args.command} done")
        return EXIT_OK
    except (ClientError, FileNotFoundError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAILURE
