"""What a pump or valve switch does to the pipe model of the patches it concerns.

A pipe-only patch's twin and test need three things from the water's switches:

- just after a switch the pipe's water changes within a tick, faster than a lumped model
  times it: the readings then say little and are ignored for ``settle_s``;
- what the model misses differs between flowing and still water (the water's heat, or the
  pipe's own losses): the twin keeps one baseline for each and takes up the other at a
  switch that starts or stops the water;
- while water flows the cover is barely observable and the twin's estimate of it drifts;
  after a switch the pipe shows that error. Its shape in the innovations is known (the
  twin's response to a cover error at the switch), its size is not: the test projects it
  out (:class:`.detector.Nuisance`). Only where the cover is slower than its pipe: where
  the cover follows its pipe (the paper's network) there is no hidden error, and projecting
  the shape out would only take contact heat with it.
"""

from __future__ import annotations

import numpy as np

from skinframe.arrays import any_set

from .detector import Nuisance
from .kalman import FROZEN_TICKS, KalmanBank
from .network import PatchNetwork


class WaterSwitches:
    """The switches of the water through a set of pipe-only patches (arrays over them)."""

    def __init__(self, net: PatchNetwork, count: int, dt: float, settle_s: float) -> None:
        self.dt, self.settle_s = dt, settle_s
        self.blind = int(round(settle_s / dt))  # ticks whose readings a switch makes ignored
        self.coupling = np.full(count, np.nan)  # each patch's water coupling at the last tick (NaN: none yet)
        self.settle_until = np.zeros(count)
        self.switch_tick = np.full(count, -10 ** 9)  # the tick of each patch's last switch
        self.baselines = np.full((count, 2), np.nan)  # the twin's baseline per patch, water still / flowing
        g_c = net.g_cover[0]
        self.hidden_cover = net.c_cover / (g_c + net.g_cover_amb) > net.c_pipe / (g_c + net.g_pipe_amb)
        self._windows: dict[tuple[bool, float, int, int], np.ndarray] = {}

    def update(self, k: int, t: float, coupling: np.ndarray, twin: KalmanBank) -> np.ndarray:
        """Take this tick's water couplings; swap the twin's baselines where the water
        started or stopped. Returns the patches whose readings are to be ignored."""
        switched = coupling != self.coupling
        self.settle_until = np.where(switched, t + self.settle_s, self.settle_until)
        self.switch_tick = np.where(switched, k, self.switch_tick)
        was_flowing, flowing = self.coupling > 0, coupling > 0
        change = (was_flowing != flowing) & ~np.isnan(self.coupling)
        if any_set(change):
            rows = np.flatnonzero(change)
            self.baselines[rows, was_flowing[rows].astype(int)] = twin.q[rows]
            stored = self.baselines[rows, flowing[rows].astype(int)]
            twin.x[rows, -1] = np.where(np.isfinite(stored), stored, twin.q[rows])
        self.coupling = np.array(coupling, dtype=float)
        return t < self.settle_until

    def nuisance(self, k: int, twin: KalmanBank, heating: bool, window: int) -> Nuisance | None:
        """What the twin's cover error at each patch's last switch leaves in the test's
        window (see :meth:`KalmanBank.cover_error_signature`), for the patches whose window
        it still reaches; None where the cover is not hidden by the water."""
        if not self.hidden_cover:
            return None
        age = k - self.switch_tick
        rows = np.flatnonzero((age >= 0) & (age - window + 1 < FROZEN_TICKS))
        values = np.zeros((len(rows), window))
        couplings = np.round(self.coupling[rows], 6)
        for coupling in np.unique(couplings):
            key = (heating, float(coupling), self.blind, window)
            windows = self._windows.get(key)
            if windows is None:  # every window of the signature, by age: zeros before the switch and after its end
                nu = twin.cover_error_signature(heating, float(coupling), self.blind)
                windows = np.lib.stride_tricks.sliding_window_view(
                    np.concatenate([np.zeros(window), nu, np.zeros(window)]), window)
                if len(self._windows) > 64:
                    self._windows.clear()
                self._windows[key] = windows
            same = couplings == coupling
            values[same] = windows[age[rows[same]] + 1]
        return Nuisance(rows, values)
