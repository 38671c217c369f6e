"""What a receive thread has taken, so that the tick judges readings on it, not on a stall.

A host that stalls (the process stopped, the machine swapping, a long garbage collection)
comes back with reports queued in the OS that its receive thread has not taken yet. If
the tick ran first it would see the reports from before the stall and call them stale,
although the board went on sending and never went safe. So each receive thread says
when it last had nothing left to take (:meth:`ReceiveBacklog.drained`), and the tick,
before it copies the readings, waits briefly for a thread that has not said so for longer
than it should (:meth:`ReceiveBacklog.catch_up`). A thread that does not catch up within
the wait is given up on until it does: the readings then go stale and the guard trips
the loop, as it should for a receive path that stopped.
"""

from __future__ import annotations

import math
import threading
import time

CATCH_UP_S = 0.05
"""How long the tick waits for a receive thread that fell behind."""


class ReceiveBacklog:
    """When a receive thread last had nothing queued; the tick's wait for it to catch up.

    :param poll_s: the longest the thread blocks in one read when nothing arrives (so a
        healthy thread says :meth:`drained` at least this often).
    """

    def __init__(self, poll_s: float) -> None:
        self.lag_allowed_s = 2 * poll_s + 0.01
        self.catch_ups = 0
        """Ticks that waited for the thread and saw it catch up (each one a host stall survived)."""
        self.gave_up = 0
        """Waits in which the thread did not catch up."""
        self._drained_at = -math.inf
        self._given_up = False
        self._waiting = False
        self._cond = threading.Condition()

    def drained(self) -> None:
        """The receive thread has taken everything queued up to now (called by that thread)."""
        self._drained_at = time.monotonic()
        self._given_up = False
        if self._waiting:
            with self._cond:
                self._cond.notify_all()

    def catch_up(self, timeout_s: float = CATCH_UP_S) -> bool:
        """Before the tick copies the readings: if the thread has not drained for longer than a
        healthy one would, wait up to ``timeout_s`` for it to take what is queued. Returns
        whether the readings are as fresh as the link is."""
        now = time.monotonic()
        if now - self._drained_at <= self.lag_allowed_s or self._given_up:
            return not self._given_up
        with self._cond:
            self._waiting = True
            try:
                caught_up = self._cond.wait_for(lambda: self._drained_at >= now, timeout_s)
            finally:
                self._waiting = False
        if caught_up:
            self.catch_ups += 1
        else:
            self.gave_up += 1
            self._given_up = True
        return caught_up
