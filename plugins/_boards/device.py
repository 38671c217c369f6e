"""The part of a board device that does not depend on the wire: the latest reports, the
pacing of what it sends, link problems, the wait for the first complete report."""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from typing import Callable, TypeVar

from skinframe.errors import BoardTimeout
from skinframe.plugin.interfaces import Device, DeviceContext, LoopActuator, SensorSource
from skinframe.records import ActuatorStatus, ChannelFrame

from .backlog import ReceiveBacklog
from .checks import channel_uses
from .mirror import BoardMirror
from .pacing import Pacer
from .problems import LinkProblems

Link = TypeVar("Link")
HEARTBEAT_LOST = 0x0001
PATH_POLL_S = 0.05  # how often a lost link's device path is looked for while waiting to reopen it
STARTUP_CLEAR_S = 1.0  # how long open() keeps asking a board to clear a heartbeat loss it found latched

FAULT_CODES = {0x0001: "heartbeat lost", 0x0002: "Peltier over-temperature", 0x0004: "pump stalled or flow too low",
               0x0008: "temperature channel fault", 0x0010: "command out of range"}


def describe_fault(code: int, index: int | None) -> str:
    """Words for a board fault code, e.g. ``'temperature channel fault (0x0008) at channel 12'``."""
    words = FAULT_CODES.get(code, "unknown fault")
    where = ""
    if index is not None and index != 0xFF:
        where = f" at {'channel' if code == 0x0008 else 'index'} {index}"
    return f"{words} (0x{code:04X}){where}"


class BoardDevice(Device, SensorSource, LoopActuator):
    """A loop's board reached over a link; subclasses receive in ``_reader`` and send.

    The tick's ``read`` and ``status`` return copies of the latest reports; ``read`` waits
    only for a receive thread that fell behind (after a host stall, see
    :mod:`.backlog`), at most :data:`~.backlog.CATCH_UP_S`. :meth:`upkeep` is the per-tick
    work of a link (watching its thread, expiring requests). ``poll_s`` is the longest the
    receive thread blocks in one read; it calls ``self.backlog.drained()`` whenever it has
    taken everything queued.
    """

    def __init__(self, context: DeviceContext, channels: int, log: logging.Logger, poll_s: float) -> None:
        super().__init__(context)
        o = context.options
        tick_s = context.layout.tick_s
        self.log = log
        self.command_pacer = Pacer(o["command_period_s"], tick_s)
        self.heartbeat_pacer = Pacer(o["heartbeat_period_s"], tick_s)
        self.mirror = BoardMirror(channels, lambda: self.context.now())
        self.problems = LinkProblems(self.report_fault, lambda: self.context.now(), log)
        self.heartbeat_counter = 0
        self.late_writes = 0
        self.reconnects = 0
        self.backlog = ReceiveBacklog(poll_s)
        self._connected = threading.Event()
        self._stop = threading.Event()
        self._reader: threading.Thread | None = None
        self._closed = False

    def wait_first_report(self, where: str, no_status: str, hint: str) -> None:
        """Wait up to ``connect_timeout_s`` for the status and every channel the layout reads
        from this board; on timeout close and raise :class:`BoardTimeout` (``no_status``
        names what did not come, ``hint`` what to check)."""
        wait_s = self.context.options["connect_timeout_s"]
        used = [c for _, c in channel_uses(self.context.layout, self.name)]
        if wait_s <= 0 or self.mirror.wait_ready(used, wait_s):
            return
        self.close()
        if self.mirror.status().stamp == -math.inf:
            raise BoardTimeout(f"{no_status} within {wait_s:g} s: {hint}")
        raise BoardTimeout(f"the board on {where} reported no reading of channel(s) "
                           f"{', '.join(map(str, self.mirror.missing(used)))} within {wait_s:g} s (the layout "
                           "reads them)")

    def clear_stale_heartbeat_loss(self, where: str) -> None:
        """At open: a board whose only latched fault is *heartbeat lost* latched it before this
        host ran (the previous host stopped, cleanly or not). Heartbeats now arrive, so ask it
        to clear (:meth:`send_startup_clear`) until it reports no fault, for up to
        :data:`STARTUP_CLEAR_S`; a fault event says it was done. Any other latched fault is left
        as it is: the guard trips the loop on it, and a person clears it."""
        flags = self.mirror.status().fault_flags
        if flags != HEARTBEAT_LOST:
            return
        deadline = time.monotonic() + STARTUP_CLEAR_S
        while time.monotonic() < deadline and not self._closed:
            self.send_startup_clear()
            if self._stop.wait(0.1):
                return
            if self.mirror.status().fault_flags == 0:
                self.log.warning("%s: the board had latched 'heartbeat lost' before this host started; cleared",
                                 where)
                self.report_fault(f"board on {where} had latched heartbeat lost (0x0001) before this host "
                                  "started; cleared at start-up")
                return
        self.report_fault(f"board on {where} had latched heartbeat lost (0x0001) before this host started, and "
                          f"did not clear it within {STARTUP_CLEAR_S:g} s")

    def reopen(self, open_link: Callable[[], Link], path: str | None, what: str) -> Link | None:
        """Reopen a lost link with exponential backoff (``reconnect_min_s`` doubling up to
        ``reconnect_max_s``) until it opens or the device closes (then ``None``). When the
        link is a device file (``path``: a serial port, an SLCAN adapter) that has gone, the
        wait ends as soon as the file is back (an adapter plugged in again), so the reopen
        does not wait out the backoff. On success the pacing restarts (the board hears a
        command and a heartbeat at once), ``reconnects`` counts it, and a fault event says so."""
        o = self.context.options
        delay = o["reconnect_min_s"]
        while not self._wait_to_reopen(delay, path):
            try:
                link = open_link()
            except Exception as exc:
                self.log.debug("%s: reopen failed: %s: %s", what, type(exc).__name__, exc)
                delay = min(2 * delay, o["reconnect_max_s"])
                continue
            self.reconnects += 1
            self.command_pacer.forget()
            self.heartbeat_pacer.forget()
            self.report_fault(f"{what} reopened (reconnect {self.reconnects})")
            self.log.warning("%s reopened", what)
            return link
        return None

    def _wait_to_reopen(self, delay_s: float, path: str | None) -> bool:
        """Wait ``delay_s``, less if ``path`` was missing and appears; True if the device closed."""
        if path is None or os.path.exists(path):
            return self._stop.wait(delay_s)
        deadline = time.monotonic() + delay_s
        while (left := deadline - time.monotonic()) > 0:
            if self._stop.wait(min(PATH_POLL_S, left)):
                return True
            if os.path.exists(path):
                return self._stop.wait(PATH_POLL_S)  # a device file is not always ready the moment it appears
        return self._stop.is_set()

    def send_startup_clear(self) -> None:
        """A heartbeat and a request to clear latched faults, with the safe command (the board
        clears only while heartbeats arrive)."""
        raise NotImplementedError

    def note_late_write(self, took_s: float, what: str) -> None:
        """A write that completed, late: counted (``late_writes``) and reported at the
        throttled rate; not a link failure."""
        self.late_writes += 1
        self.problems.add("late writes", f"a write to the board ({what}) took {took_s * 1e3:.0f} ms; it completed, "
                                         "so the link is fine")

    def upkeep(self) -> None:
        """Per-tick work of the link, before the readings are copied (none by default)."""

    def read(self, now: float) -> ChannelFrame:
        self.upkeep()
        self.problems.flush()
        if self._connected.is_set():
            self.backlog.catch_up()
        return self.mirror.frame()

    def link_counts(self) -> dict[str, int]:
        counts = {"late writes": self.late_writes, "reconnects": self.reconnects,
                  "host stalls caught up": self.backlog.catch_ups}
        counts.update(self.problems.totals())
        return counts

    def status(self) -> ActuatorStatus:
        return self.mirror.status()
