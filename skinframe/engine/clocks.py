"""The two clocks a skin runs under: simulated (as fast as possible) and real time.

Both hand out tick ``k`` at nominal time ``k * tick_s``; devices see that time, so a
layout gives the same commands under either clock for the same seed. The real-time
clock waits for each deadline on the monotonic clock (optionally ``speed`` times faster
than the wall) and measures how late each tick starts (jitter).
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod


class Clock(ABC):
    """Hands out tick indices and reports the run's time."""

    realtime = False

    def __init__(self, tick_s: float) -> None:
        self.tick_s = tick_s
        self.tick = 0

    def start(self) -> None:
        """Mark time zero."""

    @abstractmethod
    def wait(self, tick: int) -> float:
        """Block until ``tick`` is due; return how late it starts (wall seconds, 0 for simulated)."""

    @abstractmethod
    def now(self) -> float:
        """The current time of the run in seconds (for timestamps)."""

    def next_tick(self, after: int) -> int:
        """The index of the next tick to run after ``after`` (a real-time clock skips missed ones)."""
        return after + 1

    @property
    def budget_s(self) -> float:
        """Wall seconds one tick may take before it overruns its deadline."""
        return self.tick_s


class SimulatedClock(Clock):
    """Ticks back to back; deterministic."""

    def wait(self, tick: int) -> float:
        self.tick = tick
        return 0.0

    def now(self) -> float:
        return self.tick * self.tick_s


class RealTimeClock(Clock):
    """Ticks on the monotonic clock, ``speed`` times faster than the wall (1: real time)."""

    realtime = True

    def __init__(self, tick_s: float, speed: float = 1.0) -> None:
        if speed <= 0 or not math.isfinite(speed):
            raise ValueError(f"speed must be a positive number (got {speed})")
        super().__init__(tick_s)
        self.speed = speed
        self.period_wall_s = tick_s / speed
        self._t0 = time.monotonic()

    def start(self) -> None:
        self._t0 = time.monotonic()

    def wait(self, tick: int) -> float:
        self.tick = tick
        deadline = self._t0 + tick * self.period_wall_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return -remaining
            time.sleep(remaining)

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.speed

    def next_tick(self, after: int) -> int:
        due = int((time.monotonic() - self._t0) / self.period_wall_s)
        return max(after + 1, due)

    @property
    def budget_s(self) -> float:
        return self.period_wall_s
