"""Contacts in progress: the level of each (its heat flow), its changes and its end.

Once the GLR test (:mod:`.detector`) has found a contact's onset, the no-contact twin
filter keeps running with q frozen and without knowing of the contact, so its
innovations are ``theta * rho_f[age]`` plus white noise, ``rho_f`` the frozen-filter
signature and ``age`` the ticks since the segment began. The level ``theta`` is their
least-squares (maximum-likelihood) fit since then, sharpening as the contact goes on.

A contact's heat flow is not constant (a grasp tightens, a thin cover saturates at skin
temperature), so each tick a generalised likelihood ratio tests "the level changed
``j`` ticks ago, to a new value fitted on the data since" against "unchanged, the level
fitted on all the data" over lags up to a minute (a light touch's end shows slowly; a
history of the running fit gives the level before each candidate change). When it
exceeds the threshold for ``min_on`` ticks there is a change point: if the new level is
within ``fade_sigma`` std of zero, or of the other sign, the contact has ended there;
otherwise the segment ends and a new one begins at the new level (the caller tells the
filter about the old one, and the innovations kept are corrected to match). A contact
whose level fades to within ``fade_sigma`` std of zero ends too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .detector import signature_matrix


@dataclass
class ChangePoints:
    """This tick's change points: contacts that ended, contacts whose level changed.

    ``lag``: how many ticks ago; ``before_w``: the level of the segment that closed (W);
    ``after_w``: the new level (changed ones).
    """

    ended: np.ndarray
    changed: np.ndarray
    lag: np.ndarray
    before_w: np.ndarray
    after_w: np.ndarray

    @classmethod
    def none(cls, count: int) -> "ChangePoints":
        return cls(np.zeros(count, dtype=bool), np.zeros(count, dtype=bool), np.zeros(count, dtype=int),
                   np.zeros(count), np.zeros(count))


class ContactSegments:
    """Per patch of one bank: the current segment's start, level fit and change test."""

    def __init__(self, frozen_signature: np.ndarray, lags: np.ndarray, threshold: float, min_on: int,
                 count: int, fade_sigma: float = 2.0) -> None:
        self.rho = frozen_signature
        self.lags = lags
        self.m = m = int(lags.max())
        self.w = signature_matrix(frozen_signature, lags)  # a change's own signature, per lag
        self.energy = (self.w ** 2).sum(axis=0)
        self.last = signature_matrix(np.ones(m), lags)  # sums over the last j samples
        self.h, self.min_on, self.fade_sigma = threshold, min_on, fade_sigma
        self.buffer = np.zeros((count, 2 * m))  # the last m innovations, each written twice (see GlrDetector)
        self.pos = 0
        self.active = np.zeros(count, dtype=bool)
        self.onset_tick = np.zeros(count, dtype=int)  # first innovation the current segment touched
        self.a = np.zeros(count)  # sum of rho_f * e over the segment
        self.b = np.zeros(count)  # sum of rho_f^2 over the segment
        self.a_hist = np.zeros((count, m))  # a and b at each of the last m ticks (ring, by tick % m)
        self.b_hist = np.zeros((count, m))
        self.above = np.zeros(count, dtype=int)

    @property
    def theta_w(self) -> np.ndarray:
        """The level of each contact in progress (W; 0 where none)."""
        return np.where(self.active & (self.b > 0), self.a / np.maximum(self.b, 1e-300), 0.0)

    @property
    def theta_std_w(self) -> np.ndarray:
        """Std of that level (W)."""
        return np.where(self.b > 0, 1.0 / np.sqrt(np.maximum(self.b, 1e-300)), np.inf)

    def _window(self) -> np.ndarray:
        return self.buffer[:, self.pos:self.pos + self.m]

    def _rho_at(self, ages: np.ndarray) -> np.ndarray:
        return np.where(ages >= 0, self.rho[np.clip(ages, 0, len(self.rho) - 1)], 0.0)

    def _ages(self, k: int, rows: np.ndarray) -> np.ndarray:
        """Age (ticks since the segment began) of every sample of the window, oldest first."""
        newest = k - self.onset_tick[rows]
        return newest[:, None] - np.arange(self.m - 1, -1, -1)[None, :]

    def record(self, e: np.ndarray) -> None:
        """Keep this tick's innovations."""
        m = self.m
        self.buffer[:, self.pos] = e
        self.buffer[:, self.pos + m] = e
        self.pos = (self.pos + 1) % m

    def start(self, mask: np.ndarray, k: int, lag: np.ndarray) -> None:
        """Segments begin at the patches in ``mask``, ``lag`` ticks ago (this tick recorded)."""
        rows = np.flatnonzero(mask)
        self.active[rows] = True
        self.onset_tick[rows] = k - lag[rows] + 1
        rho = self._rho_at(self._ages(k, rows))
        a_cum = np.cumsum(rho * self._window()[rows], axis=1)
        b_cum = np.cumsum(rho * rho, axis=1)
        self.a[rows], self.b[rows] = a_cum[:, -1], b_cum[:, -1]
        ticks = (k - np.arange(self.m - 1, -1, -1)) % self.m
        self.a_hist[rows[:, None], ticks[None, :]] = a_cum
        self.b_hist[rows[:, None], ticks[None, :]] = b_cum
        self.above[rows] = 0

    def update(self, k: int, e: np.ndarray) -> ChangePoints:
        """Take this tick's innovations ``e`` (already recorded); this tick's change points."""
        out = ChangePoints.none(len(e))
        rows = np.flatnonzero(self.active & (self.onset_tick < k))  # a segment begun this tick waits a tick
        if not len(rows):
            return out
        age = k - self.onset_tick[rows]
        rho_now = self._rho_at(age)
        self.a[rows] += rho_now * e[rows]
        self.b[rows] += rho_now * rho_now
        self.a_hist[rows, k % self.m] = self.a[rows]
        self.b_hist[rows, k % self.m] = self.b[rows]
        theta_on = (self.a[rows] / self.b[rows])[:, None]
        rho_a = self._rho_at(self._ages(k, rows))
        e_w = self._window()[rows]
        s1 = (e_w * rho_a) @ self.last  # sums over the last j samples, per lag j
        s2 = (rho_a * rho_a) @ self.last
        s3 = e_w @ self.w
        s4 = rho_a @ self.w
        at = (k - self.lags[None, :]) % self.m  # the tick before each candidate change
        b_pre = self.b_hist[rows[:, None], at]
        before = np.where(b_pre > 0, self.a_hist[rows[:, None], at] / np.maximum(b_pre, 1e-300), 0.0)
        c = s3 - before * s4  # what the change's signature explains of the residuals after it
        step = c / self.energy[None, :]
        # log-likelihood ratio: the fit before the change is better than the overall one,
        # and the residuals of the last j samples are smaller with the change
        ss_on = -2 * theta_on * s1 + theta_on ** 2 * s2
        ss_change = -2 * before * s1 + before ** 2 * s2 - c * step
        llr = 0.5 * b_pre * (theta_on - before) ** 2 + 0.5 * (ss_on - ss_change)
        llr = np.where(self.lags[None, :] < age[:, None], llr, -np.inf)  # not before the segment began
        best = np.argmax(llr, axis=1)
        pick = np.arange(len(rows))
        self.above[rows] = np.where(llr[pick, best] > self.h, self.above[rows] + 1, 0)
        fired = self.above[rows] >= self.min_on
        before_b, after_b = before[pick, best], (before + step)[pick, best]
        after_std = 1.0 / np.sqrt(self.energy[best])
        gone = (np.abs(after_b) < self.fade_sigma * after_std) | (np.sign(after_b) != np.sign(before_b))
        faded = ~fired & (np.abs(theta_on[:, 0]) * np.sqrt(self.b[rows]) < self.fade_sigma)
        out.ended[rows] = (fired & gone) | faded
        out.changed[rows] = fired & ~gone
        out.lag[rows] = np.where(fired, self.lags[best], 1)
        out.before_w[rows] = np.where(fired, before_b, theta_on[:, 0])
        out.after_w[rows] = after_b
        return out

    def change(self, mask: np.ndarray, k: int, lag: np.ndarray, before_w: np.ndarray) -> None:
        """Close the segments in ``mask`` ``lag`` ticks ago at level ``before_w`` and begin new
        ones there. The innovations kept are corrected as if the closed segment had been
        known to the filter (the caller corrects the filter itself)."""
        rows = np.flatnonzero(mask)
        ages = self._ages(k, rows)
        since_change = ages - (ages[:, -1:] - lag[rows][:, None] + 1)  # 0 at the first tick after it
        known = before_w[rows][:, None] * (self._rho_at(ages) - self._rho_at(since_change))
        window = self._window()
        corrected = window[rows] - known
        for offset in (self.pos, (self.pos + self.m) % (2 * self.m)):
            cols = (np.arange(self.m) + offset) % (2 * self.m)
            self.buffer[rows[:, None], cols[None, :]] = corrected
        self.start(mask, k, lag)

    def stop(self, mask: np.ndarray) -> None:
        """Forget the contacts in ``mask`` (ended, or cut short by a bad reading)."""
        self.active[mask] = False
        self.a[mask] = self.b[mask] = 0.0
        self.above[mask] = 0
