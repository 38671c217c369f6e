"""The latest report of a board, written by a receive thread and read by the tick."""

from __future__ import annotations

import math
import threading
from typing import Callable

import numpy as np

from skinframe.types import NO_SAMPLE, ActuatorStatus, ChannelFrame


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

    def wait_first_status(self, timeout_s: float) -> bool:
        """Block until the board has reported its status once (for ``open``); False on timeout."""
        return self._first_status.wait(timeout_s)

    def reset(self) -> None:
        """Forget everything (a reconnect: nothing older than the new link may count as fresh)."""
        with self._lock:
            self._frame.stamp[:] = NO_SAMPLE
            self._frame.status[:] = np.int8(4)
        self._first_status.clear()
