"""The recent past of a running skin, sampled on the tick thread: what the dashboard charts
and the metrics report.

Every ``step_s`` of run time (1 s by default) the tick thread copies each loop's state into
a ring of ``window_s`` (20 minutes by default; 1200 rows of a few numbers per patch, about
30 kB per patch). Other threads read it under a lock: :meth:`SkinHistory.rows_since` for
the rows a page has not seen yet, :meth:`SkinHistory.latest` for the last sample.

A row of a loop is, in this order (``columns`` of :class:`LoopHistory` names them):
``t_s``, ``wall_t``, ``peltier_c``, ``tank_c``, ``peltier_setpoint_c`` (NaN while the
Peltier is off), ``pump_duty_pct``; per branch ``valve_duty``; per patch
``controlled_c``, ``target_c``, ``heat_flow_w``, ``contact`` (0 or 1).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

HISTORY_WINDOW_S = 1200.0
HISTORY_STEP_S = 1.0
LOOP_FIELDS = ("t_s", "wall_t", "peltier_c", "tank_c", "peltier_setpoint_c", "pump_duty_pct")
PATCH_FIELDS = ("controlled_c", "target_c", "heat_flow_w", "contact")


@dataclass(frozen=True)
class LoopFlags:
    """What of a loop is not a number: whether it is tripped (and why), paused."""

    tripped: str | None
    paused: bool
    trips: int


class LoopHistory:
    """One loop's ring of rows (see the module for the columns)."""

    def __init__(self, name: str, branches: Sequence[str], patches: Sequence[str], capacity: int) -> None:
        self.name = name
        self.branches = tuple(branches)
        self.patches = tuple(patches)
        self.columns = (*LOOP_FIELDS, *(f"{b}.valve_duty" for b in self.branches),
                        *(f"{p}.{f}" for f in PATCH_FIELDS for p in self.patches))
        self.rows = np.full((capacity, len(self.columns)), np.nan)
        self._patch0 = len(LOOP_FIELDS) + len(self.branches)

    def column(self, patch_field: str) -> slice:
        """The columns of ``patch_field`` (one per patch, in the loop's order)."""
        k = PATCH_FIELDS.index(patch_field)
        first = self._patch0 + k * len(self.patches)
        return slice(first, first + len(self.patches))

    def write(self, row: int, lr: Any, t: float, wall_t: float) -> None:
        """Copy the loop runtime ``lr``'s state at ``t`` into ``row``."""
        out = self.rows[row]
        s = lr.state
        nb, n = len(self.branches), len(self.patches)
        out[0], out[1] = t, wall_t
        if s is None:
            out[2:] = np.nan
            out[self.column("target_c")] = lr.target
            return
        bc = lr.board_command
        out[2], out[3] = s.peltier_c, s.tank_c
        out[4] = bc.peltier_setpoint_c if bc.peltier_enable else math.nan
        out[5] = s.pump_duty_pct
        out[6:6 + nb] = lr.command.valve_duty
        p0 = self._patch0
        out[p0:p0 + n] = s.controlled_c
        out[p0 + n:p0 + 2 * n] = lr.target
        out[p0 + 2 * n:p0 + 3 * n] = s.heat_flow_w
        out[p0 + 3 * n:p0 + 4 * n] = s.contact


class SkinHistory:
    """The rings of every loop of ``skin``, and the last flags of each loop.

    :meth:`sample` runs on the tick thread (the daemon calls it after every tick); it
    copies at most once per ``step_s`` of run time, which costs a few microseconds per loop.
    """

    def __init__(self, skin: Any, window_s: float = HISTORY_WINDOW_S, step_s: float = HISTORY_STEP_S) -> None:
        if not step_s > 0 or not window_s >= step_s:
            raise ValueError(f"history: step_s must be > 0 and window_s >= step_s (got {step_s}, {window_s})")
        self.skin = skin
        self.step_s = step_s
        self.window_s = window_s
        self.capacity = int(round(window_s / step_s))
        self.loops = [LoopHistory(lr.spec.name, [b.name for b in lr.spec.branches],
                                  [p.name for p in lr.spec.patches], self.capacity) for lr in skin.loops]
        self.flags: dict[str, LoopFlags] = {}
        self.count = 0
        """Rows sampled so far (the last is number ``count - 1``)."""
        self._next_t = -math.inf
        self._lock = threading.Lock()

    def sample(self, t: float) -> bool:
        """Take a row of every loop if ``step_s`` has passed since the last; True if it did."""
        if t + 1e-9 < self._next_t:
            return False
        self._next_t = t + self.step_s
        skin = self.skin
        guard = skin.guard
        trips: dict[str, int] = {}
        for trip in guard.history:
            trips[trip.loop] = trips.get(trip.loop, 0) + 1
        wall_t = time.time()
        with self._lock:
            row = self.count % self.capacity
            for hist, lr in zip(self.loops, skin.loops):
                hist.write(row, lr, t, wall_t)
                name = lr.spec.name
                trip = guard.trips.get(name)
                self.flags[name] = LoopFlags(trip.reason if trip else None, name in guard.paused, trips.get(name, 0))
            self.count += 1
        return True

    def rows_since(self, after: int) -> tuple[int, dict[str, np.ndarray]]:
        """The rows numbered after ``after`` still in the ring (``-1`` for all of them), per
        loop, and the number of the last."""
        with self._lock:
            last = self.count - 1
            first = max(after + 1, self.count - self.capacity, 0)
            idx = np.arange(first, last + 1) % self.capacity
            return last, {h.name: h.rows[idx].copy() for h in self.loops}

    def latest(self) -> tuple[dict[str, np.ndarray], dict[str, LoopFlags]]:
        """The last row of each loop (empty before the first sample) and the loops' flags."""
        with self._lock:
            if not self.count:
                return {}, {}
            row = (self.count - 1) % self.capacity
            return {h.name: h.rows[row].copy() for h in self.loops}, dict(self.flags)
