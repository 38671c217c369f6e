"""``skinframe bench load``: the forearm in real time on an emulated board over a real link,
with other programs busy beside it; what tripped.

Per transport (``serial``: the line protocol on a pseudo-terminal; ``slcan``: CAN through
an emulated SLCAN adapter on one), the emulated reference board runs in this process and
the host (``skinframe run`` on the forearm layout) in a process of its own, next to
``busy`` shell loops that each keep a core busy. Every half second the bench asks the
host's socket for its status; a tripped loop is counted, with its reason, and cleared as
an operator would (once its readings are healthy), so that one run counts every trip.
It also counts the board's watchdog firing (heartbeats that stopped for 500 ms) and, from
the host's status, what its link counted (late writes, reconnects, host stalls caught up).

``--stall-every S`` also stops the host (SIGSTOP) for 0.3 s every S seconds: a stall the
board survives (its watchdog waits 500 ms) must not trip. ``--host-python`` runs the host
with another Python (another checkout's environment), to compare with it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from skinframe.config.reader import parse_layout
from skinframe.lab.examples import CONFIGS
from skinframe.service.client import Client, ClientError

from .sim import machine

TRANSPORTS = ("serial", "slcan")
STALL_S = 0.3
POLL_S = 0.5
DEVICES = {
    "serial": "board1: {{kind: serial, port: '{link}'}}",
    # python-can's own slcan (an older host) waits 2 s on open unless told not to
    "slcan": "board1: {{kind: can, interface: slcan, channel: '{link}', node: 1, "
             "bus_options: {{sleep_after_open: 0}}}}",
}


@dataclass
class LoadResult:
    """What one transport's run counted."""

    transport: str
    seconds: float
    busy: int
    stalls: int = 0
    trips: list[str] = field(default_factory=list)
    watchdog_fired: int = 0
    links: dict[str, int] = field(default_factory=dict)
    host_summary: list[str] = field(default_factory=list)
    host_exit: int | None = None

    def line(self) -> str:
        counted = ", ".join(f"{k} {v}" for k, v in self.links.items() if k in (
            "late writes", "reconnects", "host stalls caught up")) or "link counts not reported by this host"
        return (f"{self.transport}: {self.seconds:g} s, {self.busy} busy loop(s), {self.stalls} stall(s) of "
                f"{STALL_S:g} s: {len(self.trips)} trip(s), board watchdog fired {self.watchdog_fired} time(s); "
                f"{counted}")


def forearm_on(transport: str, link: Path, skin: str) -> str:
    """The forearm layout with its board on ``link`` over ``transport``."""
    text = (CONFIGS / "forearm-serial.yaml").read_text()
    lines = [line[:line.index("board1:")] + DEVICES[transport].format(link=link)
             if line.strip().startswith("board1:") else line for line in text.splitlines()]
    return "\n".join(lines).replace("skin: forearm", f"skin: {skin}") + "\n"


def run_transport(transport: str, seconds: float, *, busy: int = 2, stall_every_s: float = 0.0,
                  host_python: str = sys.executable, progress: bool = False) -> LoadResult:
    """Run the forearm over ``transport`` for ``seconds`` with ``busy`` busy loops beside it."""
    from skinframe.lab.emulator import emulate_serial, emulate_slcan
    result = LoadResult(transport, seconds, busy)
    with tempfile.TemporaryDirectory(prefix="skinframe-load-") as folder, ExitStack() as stack:
        link, socket = Path(folder) / "board", Path(folder) / "host.sock"
        layout_file = Path(folder) / "forearm.yaml"
        layout_file.write_text(forearm_on(transport, link, f"bench-load-{os.getpid()}-{transport}"))
        emulate = emulate_serial if transport == "serial" else emulate_slcan
        board_link = emulate(parse_layout(layout_file.read_text()), "board1", link=link, options={"seed": 5})
        stack.callback(board_link.stop)
        for _ in range(busy):
            loop = subprocess.Popen(["sh", "-c", "while :; do :; done"])
            stack.callback(loop.wait)
            stack.callback(loop.kill)
        host = subprocess.Popen([host_python, "-m", "skinframe.cli", "run", str(layout_file), "--quiet",
                                 "--duration", f"{seconds:g}s", "--socket", str(socket)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                cwd=folder)  # not the caller's folder: it may hold another skinframe
        stack.callback(_kill, host)
        _watch(host, board_link.board, Client(socket, timeout_s=5.0), result, stall_every_s, progress)
        out, err = host.communicate(timeout=60)
        result.host_exit = host.returncode
        result.host_summary = [line.strip() for line in out.splitlines()
                               if any(word in line for word in ("overruns", "TRIPPED", "link of", "run ended", "tick time",
                                                                 "start-up"))]
        if host.returncode != 0:
            result.host_summary.append(f"host exited {host.returncode}: {err.strip()[-500:]}")
    return result


def _kill(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.kill()


def _watch(host: subprocess.Popen, board: Any, client: Client, result: LoadResult, stall_every_s: float,
           progress: bool) -> None:
    """Poll the host until it ends: count and clear trips, count watchdog firings, stall it."""
    last_fired: Any = "before the host served"
    started = time.monotonic()
    next_stall = started + stall_every_s if stall_every_s > 0 else float("inf")
    next_progress = started + 60
    tripped: set[str] = set()
    while host.poll() is None:
        time.sleep(POLL_S)
        fired = board.sim.watchdog_fired_s
        try:
            status = client.status()
        except (ClientError, OSError):
            continue  # not up yet, or ending (its heartbeats stop then, and the watchdog fires: not counted)
        if last_fired == "before the host served":
            last_fired = fired  # a board left alone before the host came up fires too: not the host's doing
        elif fired != last_fired:  # it fired while the host was still running
            result.watchdog_fired += 1
            last_fired = fired
        result.links = status.get("links", {}).get("board1", result.links)
        for name, loop in status["loops"].items():
            if loop["tripped"] is None:
                tripped.discard(name)
                continue
            if name not in tripped:
                tripped.add(name)
                result.trips.append(f"{time.monotonic() - started:.1f} s: {name}: {loop['tripped']}")
            try:
                client.clear(name)
            except (ClientError, OSError):
                pass  # refused while its readings are unhealthy: asked again at the next poll
        now = time.monotonic()
        if now >= next_stall and host.poll() is None:
            os.kill(host.pid, signal.SIGSTOP)
            time.sleep(STALL_S)
            os.kill(host.pid, signal.SIGCONT)
            result.stalls += 1
            next_stall = now + stall_every_s
        if progress and now >= next_progress:
            print(f"  ... {result.transport}: {now - started:.0f} s, {len(result.trips)} trip(s) so far",
                  flush=True)
            next_progress += 60


def run(quick: bool = False, minutes: float | None = None, busy: int = 2, stall_every_s: float = 0.0,
        host_python: str | None = None, transports: tuple[str, ...] = TRANSPORTS) -> int:
    """Print, per transport, what a run under load counted; exit 1 if anything tripped."""
    seconds = 60 * minutes if minutes is not None else (60.0 if quick else 600.0)
    python = host_python or sys.executable
    print(f"the forearm in real time over each link for {seconds:g} s, {busy} busy loop(s) beside it "
          f"({machine()}; host: {python}):", flush=True)
    tripped = False
    for transport in transports:
        r = run_transport(transport, seconds, busy=busy, stall_every_s=stall_every_s, host_python=python,
                          progress=True)
        print("  " + r.line(), flush=True)
        for trip in r.trips[:20]:
            print(f"    trip at {trip}")
        if len(r.trips) > 20:
            print(f"    ... and {len(r.trips) - 20} more")
        for line in r.host_summary:
            print(f"    host: {line}")
        tripped |= bool(r.trips) or r.watchdog_fired > 0
    return 1 if tripped else 0
