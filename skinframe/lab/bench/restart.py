"""``skinframe bench restart``: a daemon killed mid-burst and started again, with a follower
that reconnects by itself; what the follower lost or got twice.

The daemon (a process of its own) publishes 1000 events a second. A follower in this
process reads them with ``Client.events(since=0, follow=True, reconnect=True)``. A few
seconds after the follower's first event the daemon is killed with SIGKILL, started again on
the same layout, and stopped with SIGTERM a few seconds after the new run's first event
reached the follower. With an event store, every stored event must have
reached the follower once, in order (nothing a store holds is lost); without one, nothing may
come twice, numbers must only grow, and the numbers the follower cannot have (what the killed
daemon had not sent, and the rest of the block of numbers it had reserved) are reported to it in
a ``lost`` notice, never silently skipped.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from skinframe.events.store import EventStore
from skinframe.records import EventsLost
from skinframe.service.client import Client, answers

from .layouts import one_patch
from .sim import machine


def _start(layout: Path, sock: Path) -> subprocess.Popen:
    # its event numbers are kept beside the layout, not in the user's state folder
    env = {**os.environ, "XDG_STATE_HOME": str(layout.parent / "state")}
    env.pop("STATE_DIRECTORY", None)
    host = subprocess.Popen([sys.executable, "-m", "skinframe.cli", "run", str(layout), "--quiet", "--socket",
                             str(sock)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 60
    while not answers(sock):
        if host.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"the daemon did not serve: {host.stderr.read() if host.stderr else ''}")
        time.sleep(0.05)
    return host


def run_once(with_store: bool, seconds: float) -> dict[str, Any]:
    """Kill and restart a daemon under a reconnecting follower; what it received."""
    with tempfile.TemporaryDirectory(prefix="skinframe-restart-") as folder:
        db = Path(folder) / "events.db"
        layout = Path(folder) / "layout.yaml"
        text = one_patch(f"bench-restart-{os.getpid()}", "{kind: sim, seed: 3}",
                         plugins="[skinframe.lab.bench.burst]", observer="{kind: event-burst, per_tick: 100}",
                         sinks=f"store: {{kind: sqlite, path: '{db}'}}" if with_store else None)
        layout.write_text(text)
        sock = Path(folder) / "host.sock"
        received: list[tuple[str, int, str]] = []  # (kind, seq or last_seq, run)
        stop = threading.Event()

        def follow() -> None:
            events = Client(sock).events(since=0, follow=True, reconnect=True)
            for event in events:
                if event.kind == "lost":
                    received.append(("lost", event.last_seq, str(event.count)))  # type: ignore[union-attr]
                else:
                    received.append((event.kind, event.seq, event.run))  # type: ignore[union-attr]
                if stop.is_set():
                    break
            events.close()

        def burst_reached(runs: int) -> None:
            """Wait until the follower has events of ``runs`` runs (a slow machine takes
            seconds to start a daemon's first tick: killing it before would test nothing)."""
            deadline = time.monotonic() + 60
            while len({r for kind, _, r in list(received) if kind != "lost"}) < runs:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"the follower got no event of run {runs} within 60 s")
                time.sleep(0.05)

        host = _start(layout, sock)
        follower = threading.Thread(target=follow, daemon=True)
        follower.start()
        burst_reached(1)
        time.sleep(seconds)
        os.kill(host.pid, signal.SIGKILL)
        host.wait(10)
        host = _start(layout, sock)
        burst_reached(2)
        time.sleep(seconds)
        host.send_signal(signal.SIGTERM)
        host.wait(30)
        time.sleep(1.0)  # the follower takes the last events, then waits for a daemon that does not come
        stop.set()
        seqs = [seq for kind, seq, _ in received if kind != "lost"]
        result: dict[str, Any] = {
            "store": with_store, "received": len(seqs), "duplicates": len(seqs) - len(set(seqs)),
            "in_order": all(a < b for a, b in zip(seqs, seqs[1:])),
            "runs": len({r for kind, _, r in received if kind != "lost"}),
            "lost_notices": sum(int(c) for kind, _, c in received if kind == "lost")}
        if with_store:
            store = EventStore(db, readonly=True)
            stored = [e.seq for e in store.query(limit=10**7) if not isinstance(e, EventsLost)]
            store.close()
            result["stored"] = len(stored)
            result["stored_not_received"] = len(set(stored) - set(seqs))
        return result


def run(quick: bool = False) -> int:
    """Print what a reconnecting follower lost or got twice, with and without a store."""
    seconds = 2.0 if quick else 5.0
    print(f"SIGKILL during a 1000 events/s burst, restart, a reconnecting follower ({machine()}):")
    failed = False
    for with_store in (True, False):
        r = run_once(with_store, seconds)
        if with_store:
            print(f"  with a store: {r['received']} received over {r['runs']} runs, {r['stored']} stored, "
                  f"{r['stored_not_received']} stored but not received, {r['duplicates']} duplicates, "
                  f"in order: {r['in_order']}")
            failed |= bool(r["stored_not_received"] or r["duplicates"] or not r["in_order"])
        else:
            print(f"  without a store: {r['received']} received over {r['runs']} runs, {r['duplicates']} "
                  f"duplicates, in order: {r['in_order']}, {r['lost_notices']} numbers reported missing (the "
                  "killed daemon's unsent events and the rest of its reserved block)")
            failed |= bool(r["duplicates"] or not r["in_order"])
    return 1 if failed else 0
