"""Valve duty (0..1 per branch, from a controller) to on/off valve states over time.

Time-proportioning: within each period of ``period_s`` a branch's valve is open for the
first ``duty * period_s`` seconds. Duties 0 and 1 give closed and open without switching.
"""

from __future__ import annotations

import numpy as np


class ValveModulator:
    """Turns per-branch duties into a valve bit mask at a given time."""

    def __init__(self, valves: np.ndarray, period_s: float = 120.0) -> None:
        self.bits = [1 << int(v) for v in valves]  # Python ints: a simulated loop may have > 63 valves
        self.period_s = period_s
        self._masks: dict[bytes, int] = {}  # by the open branches' bytes: few patterns recur

    def open_branches(self, duty: np.ndarray, t: float) -> np.ndarray:
        """Which branches' valves are open at time ``t`` for branch duties ``duty``."""
        phase = (t % self.period_s) / self.period_s
        return np.asarray(duty) > phase

    def mask_of(self, open_branches: np.ndarray) -> int:
        """The valve bit mask of the open branches."""
        key = np.asarray(open_branches, dtype=bool).tobytes()
        mask = self._masks.get(key)
        if mask is None:
            mask = sum(self.bits[i] for i in np.flatnonzero(open_branches))
            if len(self._masks) > 1024:
                self._masks.clear()
            self._masks[key] = mask
        return mask

    def mask(self, duty: np.ndarray, t: float) -> int:
        """The valve mask at time ``t`` for branch duties ``duty``."""
        return self.mask_of(self.open_branches(duty, t))
