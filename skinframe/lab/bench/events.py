"""``skinframe bench events``: event delivery from the daemon to subscribers in other processes.

A skin whose observer is :class:`BurstObserver` publishes ``rate`` contact events per
second, in one burst per tick. The plugin notes the wall clock time at which each event
leaves the bus (its ``skinframe_contact`` hook). The events then go through the durable
store and the endpoint to subscriber processes (``python -m skinframe.lab.bench.events
subscribe``), which note when each one arrives. The latency of an event is its arrival
minus its publication. Four runs, for ticks of 0.1 s (bursts of 100) and 0.01 s (bursts of 10):

1. no subscriber, for the tick's own timing;
2. one subscriber;
3. nine subscribers;
4. the same nine and a tenth that stalls: it sends its request and then reads nothing
   until the run is over. It must end with every event (caught up from the store), and
   the nine must keep the latency they had without it.

The ``event-burst`` observer is the plugin :mod:`skinframe.lab.bench.burst`, which tests
and the benchmark load from a layout (``plugins: [skinframe.lab.bench.burst]``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from .burst import PUBLISHED
from .layouts import one_patch
from .sim import machine


def subscribe(socket_path: str, expect: int, stall_s: float) -> dict[str, Any]:
    """A subscriber: follow new events until ``expect`` arrived, noting when each came.
    With ``stall_s``, read nothing for that long after asking (a stalled client)."""
    from skinframe.service.client import Client
    client = Client(socket_path, timeout_s=30)
    stream = client.events(follow=True)
    first = next(stream)  # the request is out and the first event in; now stall, if asked to
    arrivals: list[tuple[int, float]] = [(getattr(first, "seq", 0), time.time())]
    if stall_s:
        time.sleep(stall_s)
    for event in stream:
        if getattr(event, "kind", "") != "contact":
            continue
        arrivals.append((getattr(event, "seq", 0), time.time()))
        if len(arrivals) >= expect:
            break
    stream.close()
    return {"arrivals": arrivals}


def _figures(arrivals: list[list[float]]) -> dict[str, Any]:
    seqs = [int(a[0]) for a in arrivals]
    lat = np.array([(t - PUBLISHED[int(seq)]) * 1e3 for seq, t in arrivals if int(seq) in PUBLISHED])
    return {"received": len(seqs), "gaps": int(np.sum(np.diff(seqs) != 1)) if len(seqs) > 1 else 0,
            "first_seq": seqs[0], "last_seq": seqs[-1], "p50_ms": float(np.percentile(lat, 50)),
            "p99_ms": float(np.percentile(lat, 99)), "max_ms": float(lat.max())}


def _run(tmp: Path, name: str, subscribers: int, stall_one: bool, rate: int, seconds: float,
         tick_s: float) -> dict[str, Any]:
    from skinframe.config.reader import parse_layout
    from skinframe.engine.clocks import RealTimeClock
    from skinframe.plugin.manager import load_plugins
    from skinframe.service.daemon import Daemon
    per_tick = max(1, int(round(rate * tick_s)))
    start_s = 3.0  # subscribers connect first
    total = int(rate * seconds)
    db = tmp / f"{name}.db"
    layout = parse_layout(one_patch(
        "bench-events", f"{{kind: sim, seed: 1, sample_hz: {max(10.0, 1.0 / tick_s):g}}}", tick_s=tick_s,
        surface=True, plugins="[skinframe.lab.bench.burst]",
        observer=f"{{kind: event-burst, per_tick: {per_tick}, start_s: {start_s:g}, total: {total}}}",
        sinks=f"store: {{kind: sqlite, path: {db}, synchronous: normal}}"), f"<{name}>")
    socket_path = tmp / f"{name}.sock"
    daemon = Daemon(layout, load_plugins(layout.plugins), RealTimeClock(tick_s), serve=True, socket=socket_path)
    procs: list[subprocess.Popen] = []

    def spawn(info: Any) -> None:
        if info.index != 1:
            return
        for i in range(subscribers):
            stall = seconds + 1.0 if stall_one and i == subscribers - 1 else 0.0
            # subscribers are other programs: they run below the daemon's priority, as they
            # would on a robot's computer (the daemon's unit file raises its own)
            procs.append(subprocess.Popen([sys.executable, "-m", "skinframe.lab.bench.events", "subscribe",
                                           str(socket_path), str(total), str(stall)], stdout=subprocess.PIPE,
                                          text=True, preexec_fn=lambda: os.nice(SUBSCRIBER_NICE)))

    summary = daemon.run(start_s + seconds + 4.0, on_tick=spawn)
    results = []
    for p in procs:
        out, _ = p.communicate(timeout=60)
        results.append(_figures(json.loads(out)["arrivals"]) if p.returncode == 0 and out.strip()
                       else {"error": p.returncode})
    PUBLISHED.clear()
    return {"jitter_p50_ms": summary.jitter.percentile(50) * 1e3, "jitter_p99_ms": summary.jitter.percentile(99) * 1e3,
            "overruns": summary.overruns, "publish_mean_us": summary.stage_stats["publish"].mean_s * 1e6,
            "events": summary.events, "subscribers": results}


def subscriber_line(name: str, sub: dict[str, Any]) -> str:
    """A subscriber's figures (from :func:`_figures`, or ``{"error": code}``) as one line."""
    if "error" in sub:
        return f"  {name}: FAILED (exit {sub['error']})"
    return (f"  {name}: {sub['received']} events #{sub['first_seq']}..#{sub['last_seq']}, gaps {sub['gaps']}; "
            f"latency p50 {sub['p50_ms']:.2f} ms, p99 {sub['p99_ms']:.2f} ms, max {sub['max_ms']:.1f} ms")


RUNS = (("alone", 0, False), ("one", 1, False), ("nine", 9, False), ("ten", 10, True))
SUBSCRIBER_NICE = 10


def run(quick: bool = False) -> int:
    """Print the figures of each run, for ticks of 0.1 s (bursts of 100) and 0.01 s (bursts of 10)."""
    rate, seconds = 1000, (5.0 if quick else 20.0)
    print(f"event delivery, {rate} events/s for {seconds:g} s, through the sqlite store (synchronous=normal) "
          f"and the Unix socket to subscriber processes ({machine()})")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for tick_s in (0.1, 0.01):
            print(f"\n== tick {tick_s:g} s: a burst of {int(rate * tick_s)} events per tick ==")
            for name, subs, stall in RUNS:
                r = _run(tmp, f"{name}-{tick_s:g}", subs, stall, rate, seconds, tick_s)
                print(f"{name}: {subs} subscriber(s){' (the last stalled for the whole run)' if stall else ''}: "
                      f"{r['events']} events; tick start jitter p50 {r['jitter_p50_ms']:.2f} ms, p99 "
                      f"{r['jitter_p99_ms']:.2f} ms, overruns {r['overruns']}; publish stage "
                      f"{r['publish_mean_us']:.0f} us")
                for i, sub in enumerate(r["subscribers"]):
                    print(subscriber_line(f"subscriber {i}", sub))
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "subscribe":
        print(json.dumps(subscribe(sys.argv[2], int(sys.argv[3]), float(sys.argv[4]))))
    else:
        sys.exit(run(quick="--quick" in sys.argv))
