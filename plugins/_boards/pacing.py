"""When to send: a command on change and at least every period, a heartbeat every period."""

from __future__ import annotations

import math
from typing import Hashable


class Pacer:
    """Decides whether a message is due at a tick.

    A value is due when it differs from the last one sent, or when ``period_s`` has
    passed since. Ticks do not land exactly on the period, so a message counts as due
    half a tick early: with 100 ms ticks and a 100 ms period it goes out every tick,
    never every other one.
    """

    def __init__(self, period_s: float, tick_s: float) -> None:
        self.period_s = period_s
        self.early_s = 0.5 * min(tick_s, period_s)
        self.last_value: Hashable = None
        self.last_sent = -math.inf

    def due(self, value: Hashable, now: float) -> bool:
        return value != self.last_value or now - self.last_sent >= self.period_s - self.early_s

    def sent(self, value: Hashable, now: float) -> None:
        self.last_value = value
        self.last_sent = now

    def forget(self) -> None:
        """Send the next value whatever it is (after a reconnect)."""
        self.last_value = None
        self.last_sent = -math.inf
