"""The latest report of a board, written by a receive thread and read by the tick."""

from __future__ import annotations

import math
import threading
import time
from typing import Callable

import numpy as np

from skinframe.records import NO_SAMPLE, ActuatorStatus, ChannelFrame


class BoardMirror:
    """Per channel the latest value, status and time of receipt; the board's latest status.

    Receive threads call :meth:`channel` and :meth:`board_status`; the tick calls
    :meth:`frame` and :meth:`status`, which copy under a lock held only for the copy.
    Times come from ``now`` (the run's clock), taken when a report arrives.
    """

    def __init__(self, channels: int, now: Callable[[], float]) -> None:
        self.now = now
        self._lock = threading.Lock()
        self._frame = ChannelFrame.empty(channels)
        self._status = ActuatorStatus(math.nan, math.nan, math.nan, 0, NO_SAMPLE)
        self._first_status = threading.Event()

    @property
    def channels(self) -> int:
        return self._frame.values.size

    def channel(self, channel: int, status: int, value_c: float) -> None:
        """Record one channel's report (``channel`` already checked to be in range)."""
        t = self.now()
        with self._lock:
            self._frame.values[channel] = value_c
            self._frame.status[channel] = status
            self._frame.stamp[channel] = t

    def board_status(self, peltier_c: float, tank_c: float, pump_duty_pct: float, flow_ml_min: float,
                     fault_flags: int) -> None:
        """Record the board's status report."""
        status = ActuatorStatus(peltier_c, pump_duty_pct, flow_ml_min, fault_flags, self.now(), tank_c)
        with self._lock:
            self._status = status
        self._first_status.set()

    def frame(self) -> ChannelFrame:
        """A copy of every channel's latest report."""
        with self._lock:
            f = self._frame
            return ChannelFrame(f.values.copy(), f.status.copy(), f.stamp.copy())

    def status(self) -> ActuatorStatus:
        """The latest status report (stamp ``NO_SAMPLE`` before the first)."""
        with self._lock:
            return self._status

    def wait_ready(self, channels: list[int], timeout_s: float) -> bool:
        """Block until the board has reported its status and each of ``channels`` once (for
        ``open``: the first tick then has every reading); False on timeout."""
        deadline = time.monotonic() + timeout_s
        if not self._first_status.wait(timeout_s):
            return False
        wanted = np.array(sorted(set(channels)), dtype=int)
        while True:
            with self._lock:
                if not len(wanted) or np.all(np.isfinite(self._frame.stamp[wanted])):
                    return True
            if time.monotonic() > deadline:
                return False
            time.sleep(0.005)

    def missing(self, channels: list[int]) -> list[int]:
        """Which of ``channels`` have never been reported."""
        with self._lock:
            return [c for c in sorted(set(channels)) if not np.isfinite(self._frame.stamp[c])]
