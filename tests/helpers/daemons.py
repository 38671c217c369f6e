"""Helpers of the daemon tests: layouts with an event source and a store, daemons in a thread."""

from __future__ import annotations

import math
import subprocess
import sys
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import pytest

from skinframe.config.reader import parse_layout
from skinframe.engine.clocks import RealTimeClock
from skinframe.plugin.manager import load_plugins
from skinframe.service.client import answers as serves  # noqa: F401  (the tests call it serves)
from skinframe.service.daemon import Daemon
from tests.helpers.boards import board_on_pty
from tests.helpers.common import ONE_PATCH, REPO, wait_until


def burst_layout(db: Path | None, per_tick: int = 5, total: int = 0, start_s: float = 0.0, skin: str = "test") -> str:
    """ONE_PATCH whose observer publishes ``per_tick`` events a tick, with a sqlite store at ``db``."""
    text = ONE_PATCH.replace("skin: test", f"skin: {skin}").replace(
        "tick_s: 0.1\n", "tick_s: 0.1\nplugins: [skinframe.lab.bench.burst]\n").replace(
        "controller: {kind: bangbang, period_s: 1.0}",
        "controller: {kind: bangbang, period_s: 1.0}\n"
        f"    observer: {{kind: event-burst, per_tick: {per_tick}, total: {total}, start_s: {start_s}}}")
    if db is not None:
        text += f"sinks:\n  store: {{kind: sqlite, path: '{db}'}}\n"
    return text


@contextmanager
def daemon_thread(text: str, socket: Path, speed: float = 1.0, **options) -> Iterator[Daemon]:
    """A daemon ticking in real time (``speed`` times faster) in a thread, serving on ``socket``;
    stopped on exit."""
    layout = parse_layout(text)
    daemon = Daemon(layout, load_plugins(layout.plugins), RealTimeClock(layout.tick_s, speed), serve=True,
                    socket=socket, **options)
    errors: list[BaseException] = []

    def run() -> None:
        try:
            daemon.run(math.inf)
        except BaseException as exc:  # surfaced in the test
            errors.append(exc)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    # ready: the socket file, and TCP too, listen (the TCP port is known only from then on)
    assert wait_until(lambda: daemon.ready.is_set() or bool(errors), 10), "the daemon never listened"
    if errors:
        raise errors[0]
    try:
        yield daemon
    finally:
        if daemon.scheduler is not None:
            daemon.scheduler.stop()
        thread.join(10)
    if errors:
        raise errors[0]


def fail_with_stderr(host: subprocess.Popen, what: str) -> None:
    """Fail the test saying ``what``, with the end of the host's stderr (the host is killed first,
    so that reading its stderr cannot block)."""
    if host.poll() is None:
        host.kill()
    _, err = host.communicate(timeout=10)
    pytest.fail(f"{what}; its stderr ends: {err[-4000:]}")


def start_daemon(layout: Path, *extra: str, env: dict | None = None) -> subprocess.Popen:
    """``skinframe run LAYOUT`` as a process of its own (its stderr piped)."""
    return subprocess.Popen([sys.executable, "-m", "skinframe.cli", "run", str(layout), "--quiet", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=env)


@contextmanager
def host_on_board(tmp_path: Path, kind: str = "serial") -> Iterator[tuple[subprocess.Popen, Any, Path]]:
    """``skinframe run`` as a process of its own, driving an emulated board served from this
    process over a pty (``kind``: ``'serial'``, or ``'can'`` through SLCAN): (host, board,
    socket), once the board runs on the host's commands. The host is killed (if still
    running) and the board stopped afterwards."""
    layout, link = board_on_pty(tmp_path, kind)
    socket = tmp_path / "skin.sock"
    host = start_daemon(layout, "--socket", str(socket))
    try:
        if not wait_until(lambda: link.board.commands > 20 and not link.board.in_safe_state, 60.0):
            fail_with_stderr(host, "the host did not drive the board within 60 s")
        yield host, link.board, socket
    finally:
        if host.poll() is None:
            host.kill()  # SIGKILL ends a stopped process too
            host.wait(10)
        link.stop()
