"""``skinframe bench zenoh``: the Zenoh transport beside the Unix socket (needs skinframe[zenoh]).

1. **Latency and the tick.** A daemon in this process publishes 1000 contact events a second
   (the ``event-burst`` observer, bursts of 100 per 0.1 s tick) through its sqlite store.
   Run *socket*: one subscriber process on the Unix socket, no transport. Run *both*: the
   zenoh transport on, and two subscriber processes, one on the socket and one on Zenoh over
   loopback (a peer session, scouting off, tcp/127.0.0.1). Latency is an event's arrival in
   the subscriber minus its leaving the bus; the tick's time and start jitter are the
   daemon's own. Zenoh's p99 should be within 2x of the socket's, and the tick's p99 unmoved.
2. **Telemetry.** A 500-patch loop in real time, its state published at 10 Hz on Zenoh, a
   subscriber process counting the messages; the daemon's CPU share with telemetry at 10 Hz
   and at 0 (off), each over the same time.
3. **Liveliness.** A daemon process killed with SIGKILL, five times: how long after the kill
   its liveliness token is withdrawn, as a subscriber sees it.
"""

from __future__ import annotations

import json
import resource
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from .burst import PUBLISHED
from .events import _figures as figures_of
from .events import subscriber_line
from .layouts import one_patch
from .sim import machine, scaled_layout


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def subscribe(port: int, expect: int, seconds: float) -> dict[str, Any]:
    """A Zenoh subscriber process: contact events until ``expect`` came (arrival times), or
    state messages for ``seconds`` (with ``expect`` 0: their count)."""
    from skinframe.service.zenoh.client import ZenohClient
    body = ZenohClient(connect=[f"tcp/127.0.0.1:{port}"], timeout_s=10.0)
    if expect == 0:
        states: list[float] = []
        subscriber = body.session.declare_subscriber("skin/*/*/state", lambda s: states.append(time.time()))
        time.sleep(seconds)
        subscriber.undeclare()
        body.close()
        return {"states": len(states)}
    arrivals: list[tuple[int, float]] = []
    for item in body.events(None, idle_s=seconds):
        if item.event.kind == "contact":
            arrivals.append((item.event.seq, time.time()))
            if len(arrivals) >= expect:
                break
    body.close()
    return {"arrivals": arrivals}


def _spawn(args: list[str]) -> subprocess.Popen:
    """A subscriber process, at the daemon's priority: on a busy machine (``sh -c 'while :; do
    :; done'`` beside it) one at a lower one starves, and would measure its own start-up."""
    return subprocess.Popen([sys.executable, "-m", *args], stdout=subprocess.PIPE, text=True)


def _latency_run(tmp: Path, name: str, zenoh: bool, rate: int, seconds: float) -> dict[str, Any]:
    from skinframe.config.reader import parse_layout
    from skinframe.engine.clocks import RealTimeClock
    from skinframe.plugin.manager import load_plugins
    from skinframe.service.daemon import Daemon
    # subscribers connect first (started at nice 10, they may take seconds on a busy machine)
    tick_s, start_s = 0.1, 8.0
    per_tick, total = int(rate * tick_s), int(rate * seconds)
    port = free_port()
    text = one_patch(f"bench-{name}", "{kind: sim, seed: 1}", surface=True, plugins="[skinframe.lab.bench.burst]",
                     observer=f"{{kind: event-burst, per_tick: {per_tick}, start_s: {start_s:g}, total: {total}}}",
                     sinks=f"store: {{kind: sqlite, path: {tmp / name}.db, synchronous: normal}}")
    if zenoh:
        text += f"transports:\n  z: {{kind: zenoh, listen: [tcp/127.0.0.1:{port}], telemetry_hz: 1}}\n"
    layout = parse_layout(text, f"<{name}>")
    sock = tmp / f"{name}.sock"
    daemon = Daemon(layout, load_plugins(layout.plugins), RealTimeClock(tick_s), serve=True, socket=sock)
    procs: dict[str, subprocess.Popen] = {}

    def spawn(info: Any) -> None:
        if info.index != 1:
            return
        procs["socket"] = _spawn(["skinframe.lab.bench.events", "subscribe", str(sock), str(total), "0"])
        if zenoh:
            procs["zenoh"] = _spawn(["skinframe.lab.bench.zenoh", "subscribe", str(port), str(total),
                                     str(seconds + start_s + 10)])

    summary = daemon.run(start_s + seconds + 4.0, on_tick=spawn)
    out: dict[str, Any] = {"tick_p50_ms": summary.tick_time.percentile(50) * 1e3,
                           "tick_p99_ms": summary.tick_time.percentile(99) * 1e3,
                           "jitter_p99_ms": summary.jitter.percentile(99) * 1e3, "overruns": summary.overruns,
                           "events": summary.events, "subscribers": {}}
    for what, p in procs.items():
        text_out, _ = p.communicate(timeout=60)
        arrivals = json.loads(text_out)["arrivals"] if p.returncode == 0 and text_out.strip() else []
        out["subscribers"][what] = figures_of(arrivals) if arrivals else {"error": p.returncode}
    PUBLISHED.clear()
    return out


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _telemetry_run(patches: int, hz: float, seconds: float) -> dict[str, Any]:
    from skinframe.config.reader import parse_layout
    from skinframe.engine.clocks import RealTimeClock
    from skinframe.plugin.manager import load_plugins
    from skinframe.service.daemon import Daemon
    port = free_port()
    text = scaled_layout(patches).replace("skin: scale", f"skin: scale-{int(hz)}")
    text += f"transports:\n  z: {{kind: zenoh, listen: [tcp/127.0.0.1:{port}], telemetry_hz: {hz:g}}}\n"
    layout = parse_layout(text, f"<{patches} patches>")
    with tempfile.TemporaryDirectory() as d:
        daemon = Daemon(layout, load_plugins(layout.plugins), RealTimeClock(layout.tick_s), serve=True,
                        socket=Path(d) / "s.sock")
        marks: dict[str, Any] = {}
        warm_s = 3.0

        def watch(info: Any) -> None:
            if "cpu0" not in marks and info.t >= warm_s:
                marks["cpu0"], marks["wall0"] = _cpu_s(), time.monotonic()
                marks["sub"] = _spawn(["skinframe.lab.bench.zenoh", "subscribe", str(port), "0", str(seconds)])
        summary = daemon.run(warm_s + seconds + 1.5, on_tick=watch)
        cpu, wall = _cpu_s() - marks["cpu0"], time.monotonic() - marks["wall0"]
        out, _ = marks["sub"].communicate(timeout=60)
    got = json.loads(out)["states"] if out.strip() else -1
    return {"cpu_share": cpu / wall, "states": got, "expected": int(hz * seconds),
            "tick_p99_ms": summary.tick_time.percentile(99) * 1e3, "overruns": summary.overruns}


def _liveliness_ms(tmp: Path) -> float:
    """Milliseconds from a daemon's SIGKILL to its token's withdrawal (seen by a subscriber)."""
    from skinframe.service.zenoh.client import ZenohClient
    from skinframe.service.zenoh.keys import daemon_key
    port = free_port()
    skin = "bench-liveliness"  # one at a time: each is killed before the next starts
    layout = tmp / f"{skin}.yaml"
    layout.write_text(one_patch(skin, "{kind: sim, seed: 1}") + f"transports:\n  z: {{kind: zenoh, listen: "
                      f"[tcp/127.0.0.1:{port}], telemetry_hz: 0}}\n")
    host = subprocess.Popen([sys.executable, "-m", "skinframe.cli", "run", str(layout), "--quiet",
                             "--socket", str(tmp / f"{skin}.sock")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    seen: list[tuple[str, float]] = []
    with ZenohClient(connect=[f"tcp/127.0.0.1:{port}"]) as body:
        watcher = body.session.liveliness().declare_subscriber(
            daemon_key("skin", skin, "*"), lambda s: seen.append((str(s.kind), time.monotonic())), history=True)
        try:
            deadline = time.monotonic() + 60
            while not seen and time.monotonic() < deadline:
                time.sleep(0.01)
            host.kill()
            killed = time.monotonic()
            while len(seen) < 2 and time.monotonic() < killed + 30:
                time.sleep(0.001)
        finally:
            host.kill()
            host.wait()
            watcher.undeclare()
    return (seen[1][1] - killed) * 1e3 if len(seen) >= 2 else float("nan")


def run(quick: bool = False) -> int:
    try:
        import zenoh  # noqa: F401
    except ImportError:
        print("bench zenoh needs the zenoh extra: pip install 'skinframe[zenoh]'", file=sys.stderr)
        return 1
    rate, seconds = 1000, (8.0 if quick else 30.0)
    print(f"the Zenoh transport beside the Unix socket ({machine()})")
    print(f"\n== {rate} events/s for {seconds:g} s through the sqlite store: latency to a subscriber process ==")
    with tempfile.TemporaryDirectory() as d:
        runs = {name: _latency_run(Path(d), name, zenoh, rate, seconds)
                for name, zenoh in (("socket", False), ("both", True))}
    for name, r in runs.items():
        what = "socket subscriber, no transport" if name == "socket" else \
            "zenoh transport on; a socket and a Zenoh subscriber"
        print(f"{name}: {what}; "
              f"{r['events']} events; tick p50 {r['tick_p50_ms']:.2f} ms, p99 {r['tick_p99_ms']:.2f} ms; start "
              f"jitter p99 {r['jitter_p99_ms']:.2f} ms; overruns {r['overruns']}")
        for what, sub in r["subscribers"].items():
            print(subscriber_line(f"{what:6}", sub))
    both = runs["both"]["subscribers"]
    if "p99_ms" in both.get("zenoh", {}) and "p99_ms" in both.get("socket", {}):
        print(f"zenoh p99 / socket p99 in the same run: {both['zenoh']['p99_ms'] / both['socket']['p99_ms']:.2f}; "
              f"tick p99 with / without the transport: "
              f"{runs['both']['tick_p99_ms'] / runs['socket']['tick_p99_ms']:.2f}")
    patches, tel_s = 500, (10.0 if quick else 30.0)
    print(f"\n== telemetry of {patches} patches on Zenoh, {tel_s:g} s each ==")
    for hz in (10.0, 0.0):
        r = _telemetry_run(patches, hz, tel_s)
        what = f"{hz:g} Hz" if hz else "off"
        print(f"telemetry {what}: daemon CPU {100 * r['cpu_share']:.1f} % of one core; state messages received "
              f"{r['states']} of {r['expected']}; tick p99 {r['tick_p99_ms']:.2f} ms, overruns "
              f"{r['overruns']}")
    print("\n== liveliness: a daemon killed with SIGKILL, 5 times ==")
    with tempfile.TemporaryDirectory() as d:
        gone = [_liveliness_ms(Path(d)) for _ in range(5)]
    print("its token withdrawn after (ms): " + ", ".join(f"{x:.1f}" for x in gone))
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "subscribe":
        print(json.dumps(subscribe(int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]))))
    else:
        sys.exit(run(quick="--quick" in sys.argv))
