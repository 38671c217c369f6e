"""What a pump or valve switch does to the pipe model of the patches it concerns.

A pipe-only patch's twin and test need three things from the water's switches:

- just after a switch the pipe's water changes within a tick, faster than a lumped model
  times it: the readings then say little and are ignored for ``settle_s``;
- what the model misses differs between flowing and still water (the water's heat, or the
  pipe's own losses): the twin keeps one baseline for each and takes up the other at a
  switch that starts or stops the water. It keeps them only once its baseline has settled:
  before, it still learns at its first, fast gain, and its q holds the cover errors of the
  start and the first switches, a baseline of neither state (kept, one came back at every
  switch as watts of heat flow at rest, for many minutes);
- while water flows the cover is barely observable and the twin's estimate of it drifts;
  after a switch the pipe shows that error. Its shape in the innovations is known (the
  twin's response to a cover error at the switch), its size is not: the test projects it
  out (:class:`.detector.Nuisance`). Only where the cover is slower than its pipe: where
  the cover follows its pipe (the paper's network) there is no hidden error, and projecting
  the shape out would only take contact heat with it.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from skinframe.arrays import any_set, readonly

from .detector import Nuisance
from .kalman import FROZEN_TICKS, KalmanBank
from .network import PatchNetwork

TABLES_KEPT = 128
"""Nuisance tables kept per observer (each about 0.3 MB): every coupling of a loop of tens of
branches, both modes, a switch's and the warm-up's end's."""


class WaterSwitches:
    """The switches of the water through a set of pipe-only patches (arrays over them)."""

    def __init__(self, net: PatchNetwork, count: int, dt: float, settle_s: float) -> None:
        self.dt, self.settle_s = dt, settle_s
        self.blind = int(round(settle_s / dt))  # ticks whose readings a switch makes ignored
        self.coupling = np.full(count, np.nan)  # each patch's water coupling at the last tick (NaN: none yet)
        self.settle_until = np.zeros(count)
        self.switch_tick = np.full(count, -10 ** 9)  # the tick of each patch's last switch
        self.switch_blind = np.full(count, self.blind)  # the ticks its readings were ignored after it
        self.baselines = np.full((count, 2), np.nan)  # the twin's baseline per patch, water still / flowing
        g_c = net.g_cover[0]
        self.hidden_cover = net.c_cover / (g_c + net.g_cover_amb) > net.c_pipe / (g_c + net.g_pipe_amb)
        self._tables: OrderedDict[tuple[bool, float, int, int], NuisanceTable] = OrderedDict()  # least recent first
        self._plan: _NuisancePlan | None = None  # which rows the last switches reach, until the next switch

    def update(self, k: int, t: float, coupling: np.ndarray, twin: KalmanBank, *, settled: bool) -> np.ndarray:
        """Take this tick's water couplings; swap the twin's baselines where the water
        started or stopped (``settled``: the twin's baseline has settled, so the one it
        leaves is kept for that water; before, it carries its q over). Returns the patches
        whose readings are to be ignored."""
        switched = coupling != self.coupling
        if not any_set(switched):  # most ticks
            return t < self.settle_until
        self._plan = None
        self.settle_until = np.where(switched, t + self.settle_s, self.settle_until)
        self.switch_tick = np.where(switched, k, self.switch_tick)
        self.switch_blind[switched] = self.blind
        was_flowing, flowing = self.coupling > 0, coupling > 0
        change = (was_flowing != flowing) & ~np.isnan(self.coupling)
        if any_set(change):
            rows = np.flatnonzero(change)
            if settled:
                self.baselines[rows, was_flowing[rows].astype(int)] = twin.q[rows]
            stored = self.baselines[rows, flowing[rows].astype(int)]
            twin.x[rows, -1] = np.where(np.isfinite(stored), stored, twin.q[rows])
        self.coupling = np.array(coupling, dtype=float)
        return t < self.settle_until

    def restart(self, rows: np.ndarray, k: int) -> None:
        """The test of ``rows`` starts afresh at tick ``k`` (the warm-up is over): the twin's
        cover error then is of unknown size, as at a switch, and its shape from now on is a
        switch's, without the readings a switch ignores. (Left aligned with the last
        switch, the shape would be fitted to a window cleared of most of it.)"""
        if any_set(rows):
            self.switch_tick[rows] = k
            self.switch_blind[rows] = 0
            self._plan = None

    def nuisance(self, k: int, twin: KalmanBank, heating: bool, filters: np.ndarray) -> Nuisance | None:
        """What the twin's cover error at each patch's last switch leaves in the test's
        window (see :meth:`KalmanBank.cover_error_signature`), for the patches whose window
        it still reaches, with its energy and its outputs through the test's ``filters``
        (window x lags); None where the cover is not hidden by the water, or no switch
        reaches the window."""
        if not self.hidden_cover:
            return None
        plan = self._plan
        if plan is None or k >= plan.expires or plan.heating != heating or plan.window != len(filters):
            plan = self._plan = self._plan_at(k, twin, heating, filters)
        if not len(plan.rows):
            return None
        if len(plan.groups) == 1:  # most ticks: one coupling (every branch open, or one switch)
            table, switched_at = plan.groups[0]
            at = k - switched_at + 1
            return Nuisance(plan.rows, table.windows[at], table.energy[at], table.filtered[at])
        parts = [(table, k - switched_at + 1) for table, switched_at in plan.groups]
        return Nuisance(plan.rows, np.concatenate([t.windows[at] for t, at in parts]),
                        np.concatenate([t.energy[at] for t, at in parts]),
                        np.concatenate([t.filtered[at] for t, at in parts]))

    def _plan_at(self, k: int, twin: KalmanBank, heating: bool, filters: np.ndarray) -> "_NuisancePlan":
        """The rows a switch's signature still reaches at tick ``k``, grouped by coupling and
        ignored readings, and the tick the first of them leaves the window."""
        window = len(filters)
        age = k - self.switch_tick
        reached = np.flatnonzero((age >= 0) & (age - window + 1 < FROZEN_TICKS))
        couplings, blinds = np.round(self.coupling[reached], 6), self.switch_blind[reached]
        groups, rows = [], []
        for coupling, blind in sorted(set(zip(couplings.tolist(), blinds.tolist()))):
            same = reached[(couplings == coupling) & (blinds == blind)]
            groups.append((self.table(twin, heating, float(coupling), filters, int(blind)), self.switch_tick[same]))
            rows.append(same)
        expires = int(self.switch_tick[reached].min()) + FROZEN_TICKS + window - 1 if len(reached) else 2 ** 62
        return _NuisancePlan(np.concatenate(rows) if rows else reached, tuple(groups), expires, heating, window)

    def table(self, twin: KalmanBank, heating: bool, coupling: float, filters: np.ndarray,
              blind: int | None = None) -> "NuisanceTable":
        """Every window of the cover error's signature at ``coupling``, by age, its readings
        ignored for ``blind`` ticks (a switch's by default) (built on first use:
        :meth:`.HeatFlowObserver.prepare` builds the loop's couplings' ahead)."""
        blind = self.blind if blind is None else blind
        key = (heating, coupling, blind, len(filters))
        table = self._tables.get(key)
        if table is None:
            if len(self._tables) >= TABLES_KEPT:  # couplings a pump's duties keep making: the least recent goes
                self._tables.popitem(last=False)
            table = self._tables[key] = NuisanceTable.build(
                twin.cover_error_signature(heating, coupling, blind), filters)
        else:
            self._tables.move_to_end(key)
        return table


@dataclass(frozen=True)
class _NuisancePlan:
    """The rows a switch's signature reaches (grouped by coupling: not sorted), per group
    its table and each row's switch tick; valid until ``expires`` or the next switch."""

    rows: np.ndarray
    groups: tuple[tuple["NuisanceTable", np.ndarray], ...]
    expires: int
    heating: bool
    window: int


@dataclass(frozen=True)
class NuisanceTable:
    """A signature's windows of the test's length by age (row ``a + 1``: ``a`` ticks after
    the switch; zeros before it and after its end), their energies and their outputs
    through the test's filters: what the test would otherwise compute each tick."""

    windows: np.ndarray
    energy: np.ndarray
    filtered: np.ndarray

    @classmethod
    def build(cls, signature: np.ndarray, filters: np.ndarray) -> "NuisanceTable":
        """From the signature and the test's filters (window x lags; each lag's filter is
        nonzero only on its newest ticks, so each column is a short correlation)."""
        window = len(filters)
        padded = np.concatenate([np.zeros(window), signature, np.zeros(window)])
        windows = np.lib.stride_tricks.sliding_window_view(padded, window)
        energy = np.einsum("ij,ij->i", windows, windows)  # summed per window: a running sum's differences lose the tail
        filtered = np.zeros((len(windows), filters.shape[1]), dtype=np.float32)  # the test's own precision
        for c in range(filters.shape[1]):
            column = np.asarray(filters[:, c], dtype=np.float64)
            start = int(np.argmax(column != 0.0)) if any_set(column) else window
            if start < window:  # window i's ticks start..window-1 against the filter's
                filtered[:, c] = np.correlate(padded[start:], column[start:], mode="valid")[: len(windows)]
        return cls(windows, readonly(energy), readonly(filtered))
