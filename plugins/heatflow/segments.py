"""Contacts in progress: the level of each (its heat flow), its changes and its end.

Once the GLR test (:mod:`.detector`) has found a contact's onset, the no-contact twin
filter keeps running with q frozen and without knowing of the contact, so its
innovations are ``theta * rho_f[age]`` plus white noise, ``rho_f`` the frozen-filter
signature and ``age`` the ticks since the segment began. The level ``theta`` is their
least-squares (maximum-likelihood) fit since then, sharpening as the contact goes on.

A contact's heat flow is not constant (a grasp tightens, a thin cover saturates at skin
temperature), so each tick two likelihood ratios are computed over lags up to a minute
(a light touch's end shows slowly; a history of the running fit gives the level before
each candidate change), each against "unchanged, the level fitted on all the data":
"ended ``j`` ticks ago" (the level back to zero) and "changed ``j`` ticks ago to a new
level fitted on the data since". An end over the threshold for ``end_hold`` ticks ends the
contact there, if it survives a change of level well before it (tested again on the data
since that change, the level there refitted): else the level, not the heat flow, was what
was off (a long grasp's heat flow decays as the cover warms). A change needs twice the
threshold (a ramp-like signature lets a small early step mimic a late large one); the
segment then ends and a new one begins at the new level (the caller tells the filter about
the old one, and the innovations kept are corrected to match), unless the new level is
within ``fade_sigma`` std of zero or of the other sign: an end. A contact whose level fades to within ``fade_sigma`` std of zero,
or below ``least_w`` (less than any contact gives), ends too: after a short contact the
level fitted since the onset falls only slowly. Every change point, and where such a
contact ended, is then located on every tick of the window. Once a contact of one
segment is over, how likely it is a grasp is weighed over every onset and end near the
ones found (:meth:`ContactSegments.grasp_probability`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from skinframe.arrays import any_set, readonly

from .detector import every_lag_filters, signature_matrix

ODDS_DURATIONS = 48  # candidate durations when weighing the odds of a grasp
RIVAL_LAGS = 4  # an end is weighed against changes of level at least this many times as long ago


def log_durations(longest: int) -> tuple[np.ndarray, np.ndarray]:
    """Durations (ticks) from 1 to ``longest`` spread evenly in their logarithm (every tick
    where that is finer), and each one's share of the logarithm's range: a prior that
    favours no scale of contact."""
    durations = np.unique(np.round(np.geomspace(1, longest, ODDS_DURATIONS)).astype(int))
    edges = np.concatenate([[0.5], np.sqrt(durations[1:] * durations[:-1]), [longest + 0.5]])
    share = np.diff(np.log(edges))
    return durations, share / share.sum()


@dataclass
class ChangePoints:
    """This tick's change points: contacts that ended, contacts whose level changed.

    ``lag``: how many ticks ago; ``before_w``: the level of the segment that closed (W), and
    ``before_std_w`` its std (a segment of a few ticks has a level known only roughly);
    ``after_w``: the new level (changed ones).
    """

    ended: np.ndarray
    changed: np.ndarray
    lag: np.ndarray
    before_w: np.ndarray
    after_w: np.ndarray
    before_std_w: np.ndarray

    @classmethod
    def none(cls, count: int, writeable: bool = True) -> "ChangePoints":
        """No change point at any of ``count`` patches (read-only arrays unless ``writeable``)."""
        got = cls(np.zeros(count, dtype=bool), np.zeros(count, dtype=bool), np.zeros(count, dtype=int),
                  np.zeros(count), np.zeros(count), np.full(count, np.inf))
        if not writeable:
            for a in (got.ended, got.changed, got.lag, got.before_w, got.after_w, got.before_std_w):
                readonly(a)
        return got


class ContactSegments:
    """Per patch of one bank: the current segment's start, level fit and change test."""

    def __init__(self, frozen_signature: np.ndarray, lags: np.ndarray, threshold: float, min_on: int,
                 count: int, fade_sigma: float = 2.0, least_w: float = 0.0, end_hold: int = 1) -> None:
        self.rho = frozen_signature
        self.lags = lags
        self.m = m = int(lags.max())
        self.w = signature_matrix(frozen_signature, lags)  # a change's own signature, per lag
        self.energy = (self.w ** 2).sum(axis=0)
        self.last = signature_matrix(np.ones(m), lags)  # sums over the last j samples
        self.h, self.min_on, self.fade_sigma, self.least_w = threshold, min_on, fade_sigma, least_w
        self.end_hold = max(end_hold, min_on)
        self.buffer = np.zeros((count, 2 * m), dtype=np.float32)  # the last m innovations, twice (see GlrDetector)
        self.pos = 0
        self.active = np.zeros(count, dtype=bool)
        self.onset_tick = np.zeros(count, dtype=int)  # first innovation the current segment touched
        self.a = np.zeros(count)  # sum of rho_f * e over the segment
        self.b = np.zeros(count)  # sum of rho_f^2 over the segment
        self.a_hist = np.zeros((count, m))  # a and b at each of the last m ticks (ring, by tick % m)
        self.b_hist = np.zeros((count, m))
        self.above = np.zeros(count, dtype=int)
        self.above_end = np.zeros(count, dtype=int)  # ticks the end test has held in a row
        # per patch: the std of the innovations given, in the units the signature is per watt
        # of (set as a segment begins): the levels are told in watts whatever it is
        self.scale = np.ones(count)
        self._dense_filters: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._overlaps: np.ndarray | None = None
        self._no_change = ChangePoints.none(count, writeable=False)  # most ticks' answer, shared

    @property
    def theta_w(self) -> np.ndarray:
        """The level of each contact in progress (W; 0 where none)."""
        return np.where(self.active & (self.b > 0), self.scale * self.a / np.maximum(self.b, 1e-300), 0.0)

    @property
    def theta_std_w(self) -> np.ndarray:
        """Std of that level (W)."""
        return np.where(self.b > 0, self.scale / np.sqrt(np.maximum(self.b, 1e-300)), np.inf)

    def _window(self, rows: np.ndarray) -> np.ndarray:
        """The last m innovations of ``rows``, oldest first."""
        return self.buffer[rows, self.pos:self.pos + self.m].astype(np.float64)

    def _rho_at(self, ages: np.ndarray) -> np.ndarray:
        return np.where(ages >= 0, np.take(self.rho, ages, mode="clip"), 0.0)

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

    def start(self, mask: np.ndarray, k: int, lag: np.ndarray, scale: np.ndarray | None = None) -> None:
        """Segments begin at the patches in ``mask``, ``lag`` ticks ago (this tick recorded);
        ``scale``: the std of their innovations (per patch; as before where not given)."""
        rows = np.flatnonzero(mask)
        if scale is not None:
            self.scale[rows] = scale[rows]
        self.active[rows] = True
        self.onset_tick[rows] = k - lag[rows] + 1
        rho = self._rho_at(self._ages(k, rows))
        a_cum = np.cumsum(rho * self._window(rows), axis=1)
        b_cum = np.cumsum(rho * rho, axis=1)
        self.a[rows], self.b[rows] = a_cum[:, -1], b_cum[:, -1]
        ticks = (k - np.arange(self.m - 1, -1, -1)) % self.m
        self.a_hist[rows[:, None], ticks[None, :]] = a_cum
        self.b_hist[rows[:, None], ticks[None, :]] = b_cum
        self.above[rows] = self.above_end[rows] = 0

    def update(self, k: int, e: np.ndarray) -> ChangePoints:
        """Take this tick's innovations ``e`` (already recorded); this tick's change points."""
        if not any_set(self.active):
            return self._no_change
        rows = np.flatnonzero(self.active & (self.onset_tick < k))  # a segment begun this tick waits a tick
        if not len(rows):
            return self._no_change
        out = ChangePoints.none(len(e))
        age = k - self.onset_tick[rows]
        rho_now = self._rho_at(age)
        self.a[rows] += rho_now * e[rows]
        self.b[rows] += rho_now * rho_now
        self.a_hist[rows, k % self.m] = self.a[rows]
        self.b_hist[rows, k % self.m] = self.b[rows]
        theta_on = self.a[rows] / self.b[rows]
        pick = np.arange(len(rows))
        change, end, before, step = self._llr(k, rows, age, theta_on, self.lags, self.w, self.last, self.energy)
        best_end, best_change = np.argmax(end, axis=1), np.argmax(change, axis=1)
        # an end (the level back to zero: one parameter fewer) has the threshold; a change of
        # level, which a ramp-like signature lets a smaller, earlier step mimic, needs twice it
        over_end = end[pick, best_end] > self.h
        over_change = change[pick, best_change] > 2.0 * self.h
        self.above[rows] = np.where(over_end | over_change, self.above[rows] + 1, 0)
        self.above_end[rows] = np.where(over_end, self.above_end[rows] + 1, 0)
        fired = self.above[rows] >= self.min_on
        # an end must hold for end_hold ticks: over a long contact a few noisy readings would
        # otherwise end it now and then, and a true end only grows clearer
        ending = over_end & (self.above_end[rows] >= self.end_hold)
        # and it must survive a change of level well before it (RIVAL_LAGS times as long ago,
        # or more: nearer, a change of a ramp-like signature mimics the end itself): a long
        # grasp's heat flow decays as the cover warms, and a level fitted since long ago then
        # runs high for the last seconds, which "ended" explains better than "unchanged".
        # Where the end, tested after the best such change, is no longer over the threshold,
        # the level was what was off: if that change passes its own test the segment is
        # re-anchored there, else nothing yet
        reanchor, earliest = None, None
        if any_set(ending):
            reanchor = np.zeros(len(rows), dtype=bool)
            earliest = RIVAL_LAGS * self.lags[best_end]
            rival = np.where(self.lags[None, :] >= earliest[:, None], change, -np.inf)
            best_rival = np.argmax(rival, axis=1)
            weigh = np.flatnonzero(ending & np.isfinite(rival[pick, best_rival]))
            if len(weigh):
                survives = self._end_after_change(k, rows[weigh], self.lags[best_end[weigh]],
                                                  self.lags[best_rival[weigh]], before[weigh, best_rival[weigh]])
                doubtful = weigh[survives <= self.h]
                ending[doubtful] = False
                reanchor[doubtful] = rival[doubtful, best_rival[doubtful]] > 2.0 * self.h
                over_end[reanchor] = False
                self.above_end[rows[reanchor]] = 0
        fired &= ending | ~over_end
        changing = fired & ~over_end & over_change
        lag = np.ones(len(rows), dtype=int)
        before_b = theta_on.copy()
        before_info = self.b[rows].copy()  # the information (1 / variance) of the level before
        after_b = np.zeros(len(rows))
        # a level within fade_sigma std of zero, or below what any contact gives, is a contact
        # that has ended: where, the end test says (its level fitted since the onset falls
        # only slowly after a short contact, so it is reached long after the end)
        scale = self.scale[rows]
        faded = ~fired & ((np.abs(theta_on) * np.sqrt(self.b[rows]) < self.fade_sigma)
                          | (np.abs(theta_on) * scale < self.least_w))
        ending |= faded
        located = fired | faded
        if any_set(located):  # the change point on every tick, not just the test's lags
            f = np.flatnonzero(located)
            w, last, energy = self._dense()
            dense = np.arange(1, self.m + 1)
            change_d, end_d, before_d, step_d = self._llr(k, rows[f], age[f], theta_on[f], dense, w, last, energy)
            if reanchor is not None and earliest is not None:  # a re-anchored segment changes where its rival did
                change_d = np.where(reanchor[f][:, None] & (dense[None, :] < earliest[f][:, None]), -np.inf, change_d)
            best_d = np.where(ending[f], np.argmax(end_d, axis=1), np.argmax(change_d, axis=1))
            pick_d = np.arange(len(f))
            lag[f] = dense[best_d]
            before_b[f] = before_d[pick_d, best_d]
            before_info[f] = self.b_hist[rows[f], (k - lag[f]) % self.m]
            after_b[f] = np.where(ending[f], 0.0, (before_d + step_d)[pick_d, best_d])
            after_std = 1.0 / np.sqrt(energy[best_d])
            gone = (np.abs(after_b[f]) < self.fade_sigma * after_std) | (np.sign(after_b[f]) != np.sign(before_b[f]))
            ending[f] |= changing[f] & gone
            changing[f] &= ~gone
        out.ended[rows] = ending
        out.changed[rows] = changing
        out.lag[rows] = lag
        out.before_w[rows] = before_b * scale
        out.before_std_w[rows] = scale / np.sqrt(np.maximum(before_info, 1e-300))
        out.after_w[rows] = after_b * scale
        return out

    def grasp_probability(self, row: int, k: int, end_lag: int, sign: float, reach: int, earliest_lag: int,
                          difference_k: float, grasp_w_k: float, skin_spread_c: float = 0.0) -> float:
        """A contact of one segment and of ``sign``, found over and ended ``end_lag`` ticks ago:
        how likely it is a grasp (contact conductance at least ``grasp_w_k`` across
        ``difference_k``, the skin's temperature known to ``skin_spread_c``), given the window:
        over every end within ``reach`` ticks of the one found and durations
        spread evenly in their logarithm (:func:`log_durations`: no scale of contact
        favoured), the onset within ``reach`` of the one found and at most ``earliest_lag``
        ticks ago, each with its best level. About half a millisecond, once per contact.

        At a surface sensor's noise a light contact's energy is known well but not how it was
        spread over time: a long light touch and a short firm grasp of the same energy fit
        nearly alike, and the label is then a guess, which this says."""
        w, _, energy = self._dense()
        m = self.m
        a = self._window(np.array([row]))[0] @ w  # per lag j: sum of rho * e over the last j ticks
        on_lag = k - int(self.onset_tick[row]) + 1
        # every end near the fit, and durations spread evenly in their logarithm (every tick
        # for the shortest), each weighed by its share of that logarithm
        durations, prior = log_durations(m - 1)
        ends = np.arange(max(end_lag - reach, 1), min(end_lag + reach, m - 1) + 1)
        end, duration = np.meshgrid(ends, durations, indexing="ij")
        on = end + duration
        valid = (on <= min(earliest_lag, m)) & (np.abs(on - on_lag) <= reach)
        cross = self._overlap()[duration, end]
        on = np.minimum(on, m)
        num = a[on - 1] - a[end - 1]
        den = energy[on - 1] + energy[end - 1] - 2.0 * cross
        ok = valid & (den > 1e-12)
        theta = np.where(ok, num / np.where(ok, den, 1.0), 0.0)
        llr = np.where(ok & (np.sign(theta) == sign), 0.5 * theta * num, -np.inf)
        if not np.isfinite(llr).any():
            return float("nan")
        weight = np.exp(llr - llr.max()) * prior[None, :]
        # per timing, its best level across the difference, the skin's temperature not known
        # better than its spread: the odds that the conductance is a grasp's
        size = np.maximum(np.abs(theta), 1e-300) * self.scale[row]
        grasp = ndtr(np.log(size / (grasp_w_k * difference_k)) * difference_k / max(skin_spread_c, 1e-9))
        return float((weight * grasp).sum() / weight.sum())

    def _end_after_change(self, k: int, rows: np.ndarray, end_lag: np.ndarray, change_lag: np.ndarray,
                          level_before: np.ndarray) -> np.ndarray:
        """Per row: the log-likelihood ratio of an end ``end_lag`` ticks ago given a change of
        level ``change_lag`` ticks ago (further back) from ``level_before``: the new level
        fitted on the data since the change with and without the end."""
        m = self.m
        ages = self._ages(k, rows)
        since = np.arange(m)[None, :] - (m - change_lag[:, None])  # 0 at the first tick after the change
        since_end = np.arange(m)[None, :] - (m - end_lag[:, None])
        after = since >= 0
        rho_change = self._rho_at(since)  # 0 before the change
        # what is left once the level before the change is accounted for, from the change on
        left = np.where(after, self._window(rows) - level_before[:, None] * (self._rho_at(ages) - rho_change), 0.0)
        with_end = rho_change - self._rho_at(since_end)

        def explained(x: np.ndarray) -> np.ndarray:  # the sum of squares a fitted level takes out
            return (x * left).sum(axis=1) ** 2 / np.maximum((x * x).sum(axis=1), 1e-300)

        return 0.5 * (explained(with_end) - explained(rho_change))

    def _overlap(self) -> np.ndarray:
        """``[d, n]``: sum over u < n of rho[u + d] rho[u], a step's signature against one d
        ticks older (built on first use)."""
        if self._overlaps is None:
            m = self.m
            d = np.arange(m + 1)[:, None]
            u = np.arange(m)[None, :]
            products = np.take(self.rho, d + u, mode="clip") * self.rho[:m][None, :]
            self._overlaps = np.concatenate([np.zeros((m + 1, 1)), np.cumsum(products, axis=1)], axis=1)
        return self._overlaps

    def _dense(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Matched filters for every lag up to the window (built on first use)."""
        if self._dense_filters is None:
            w, energy = every_lag_filters(self.rho, self.m)
            self._dense_filters = (w, every_lag_filters(np.ones(self.m), self.m)[0], energy)
        return self._dense_filters

    def _llr(self, k: int, rows: np.ndarray, age: np.ndarray, theta_on: np.ndarray, lags: np.ndarray,
             w: np.ndarray, last: np.ndarray, energy: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per row and lag: the log-likelihood ratios of a change of level there and of an
        end there (the level back to zero), the level before it, and the step at it."""
        t_on = theta_on[:, None]
        rho_a = self._rho_at(self._ages(k, rows))
        e_w = self._window(rows)
        s1 = (e_w * rho_a) @ last  # sums over the last j samples, per lag j
        s2 = (rho_a * rho_a) @ last
        s3 = e_w @ w
        s4 = rho_a @ w
        at = (k - lags[None, :]) % self.m  # the tick before each candidate change
        b_pre = self.b_hist[rows[:, None], at]
        before = np.where(b_pre > 0, self.a_hist[rows[:, None], at] / np.maximum(b_pre, 1e-300), 0.0)
        c = s3 - before * s4  # what the change's signature explains of the residuals after it
        step = c / energy[None, :]
        # the fit before the change is better than the overall one, and the residuals of the
        # last j samples are smaller with the change
        ss_on = -2 * t_on * s1 + t_on ** 2 * s2
        ss_pre = -2 * before * s1 + before ** 2 * s2
        ss_change = ss_pre - c * step
        ss_end = ss_pre + 2 * before * c + before ** 2 * energy[None, :]
        fit_before = 0.5 * b_pre * (t_on - before) ** 2
        possible = lags[None, :] < age[:, None]  # not before the segment began
        change = np.where(possible, fit_before + 0.5 * (ss_on - ss_change), -np.inf)
        end = np.where(possible, fit_before + 0.5 * (ss_on - ss_end), -np.inf)
        return change, end, before, step

    def change(self, mask: np.ndarray, k: int, lag: np.ndarray, before_w: np.ndarray) -> None:
        """Close the segments in ``mask`` ``lag`` ticks ago at level ``before_w`` and begin new
        ones there. The innovations kept are corrected as if the closed segment had been
        known to the filter (the caller corrects the filter itself)."""
        rows = np.flatnonzero(mask)
        ages = self._ages(k, rows)
        since_change = ages - (ages[:, -1:] - lag[rows][:, None] + 1)  # 0 at the first tick after it
        known = (before_w[rows] / self.scale[rows])[:, None] * (self._rho_at(ages) - self._rho_at(since_change))
        corrected = self._window(rows) - known
        for offset in (self.pos, (self.pos + self.m) % (2 * self.m)):
            cols = (np.arange(self.m) + offset) % (2 * self.m)
            self.buffer[rows[:, None], cols[None, :]] = corrected
        self.start(mask, k, lag)

    def stop(self, mask: np.ndarray) -> None:
        """Forget the contacts in ``mask`` (ended, or cut short by a bad reading)."""
        self.active[mask] = False
        self.a[mask] = self.b[mask] = 0.0
        self.above[mask] = self.above_end[mask] = 0
