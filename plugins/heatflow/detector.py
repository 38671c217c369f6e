"""A generalised likelihood ratio (GLR) test for steps of contact heat flow, over patches.

Input: each patch's normalised innovations ``e`` of the no-contact twin filter
(:mod:`.kalman`), white N(0, 1) while nobody touches. A step of ``theta`` watts in the
heat entering the cover, ``j`` ticks ago, adds ``theta * rho[0..j-1]`` to the last ``j``
innovations (``rho``: the filter's signature). For every candidate onset ``j`` in a set of
lags the test computes the maximum-likelihood ``theta`` and the log-likelihood ratio

    llr_j = (sum_i rho_i e_i)^2 / (2 sum_i rho_i^2),   theta_j = sum_i rho_i e_i / sum_i rho_i^2

and fires when the largest exceeds ``h`` for ``min_on`` ticks; the arg-max over every lag
up to the window (computed only then) is the onset estimate (Willsky & Jones 1976). Lags
are spread geometrically up to the window, so a firm grasp is seen within ticks and a
light touch over seconds.

``h`` is set for a false-alarm rate: :func:`calibrate_threshold` runs the test on white
noise, which is what it sees at rest when the model holds; the rate a layout sets is
what the design gives. Where the sign of a contact is known (skin warmer than the
cover), only steps of that sign are alarms, which by symmetry halves the rate at any
threshold: those patches are tested against ``h_signed``, set for twice the rate.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

import numpy as np

from skinframe.arrays import any_set, readonly


def onset_lags(window_ticks: int, count: int = 18, shortest: int = 3) -> np.ndarray:
    """Candidate onsets (ticks ago), from ``shortest`` growing geometrically up to ``window_ticks``.

    The shortest lags are left out: a contact's first ticks carry almost no evidence, and
    a test over one or two ticks would fire on a single outlying reading.
    """
    shortest = min(shortest, window_ticks)
    return np.unique(np.round(np.geomspace(shortest, window_ticks, count)).astype(int))


def signature_matrix(signature: np.ndarray, lags: np.ndarray) -> np.ndarray:
    """Columns of the matched filters: for lag j, rho[0..j-1] on the newest j rows of the window."""
    m = int(lags.max())
    w = np.zeros((m, len(lags)))
    for c, j in enumerate(lags):
        w[m - j:, c] = signature[:j]
    return w


def every_lag_filters(signature: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Matched filters for every onset from 1 to ``window`` ticks ago (:func:`signature_matrix`),
    and their energies (sums of squares)."""
    w = signature_matrix(signature, np.arange(1, window + 1))
    return w, (w ** 2).sum(axis=0)


@dataclass
class Nuisance:
    """A signature of unknown size in the windows of some patches (``rows``, each once, in
    any order): its values on each row's window (oldest first), which the test projects out.

    What is left of a step's signature after the projection is what can be told from the
    nuisance; a lag where little is left (under ``MIN_LEFT`` of its energy) is not tested."""

    rows: np.ndarray
    window: np.ndarray  # len(rows) x window ticks
    energy: np.ndarray | None = None  # each row's sum of squares, where known ahead
    filtered: np.ndarray | None = None  # each row's window through the test's own filters (rows x lags), likewise

    MIN_LEFT = 0.1

    def project(self, data: np.ndarray, a: np.ndarray, w: np.ndarray, energy: np.ndarray,
                filtered: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The matched filters' outputs ``a`` (rows x lags) of ``data`` (rows x window) and
        their energies, after the nuisance is fitted and taken out of data and filters
        (``filtered``: the nuisance through ``w``, where it is known ahead); and per row the
        fitted nuisance at the newest tick."""
        nu = self.window
        f = self.energy if self.energy is not None else (nu * nu).sum(axis=1)
        inverse = np.where(f > 1e-9, 1.0 / np.maximum(f, 1e-300), 0.0)
        b = (nu * data).sum(axis=1)
        c = filtered if filtered is not None else nu @ w
        size = b * inverse
        a_p = a - c * size[:, None]
        e_p = energy[None, :] - c * c * inverse[:, None]
        testable = e_p > self.MIN_LEFT * energy[None, :]
        return np.where(testable, a_p, 0.0), np.where(testable, e_p, energy[None, :]), size * nu[:, -1]


@dataclass
class Alarm:
    """Patches whose test fired this tick; for those, the estimated step (W) and how many
    ticks ago it began (0 for the others)."""

    fired: np.ndarray
    theta_w: np.ndarray
    lag: np.ndarray


class GlrDetector:
    """The windowed GLR over a set of patches sharing one signature."""

    def __init__(self, signature: np.ndarray, lags: np.ndarray, threshold: float, min_on: int, count: int,
                 signed_threshold: float | None = None) -> None:
        self.lags = lags
        self.signature = signature
        self._dense_filters: tuple[np.ndarray, np.ndarray] | None = None
        w = signature_matrix(signature, lags)
        self.energy = (w ** 2).sum(axis=0)
        # single precision for the matched filters: half the time, and sums of a few hundred
        # unit-variance innovations lose nothing a threshold of about 10 would notice
        self.w = w.astype(np.float32)
        self._inverse_energy = (1.0 / self.energy).astype(np.float32)
        self.m = m = int(lags.max())
        self.h = threshold
        self.h_signed = threshold if signed_threshold is None else signed_threshold
        self.min_on = min_on
        self.buffer = np.zeros((count, 2 * m), dtype=np.float32)  # each innovation written twice: a contiguous window
        self.pos = 0
        self.above = np.zeros(count, dtype=int)
        self.llr = np.zeros(count)
        self._nuisance: Nuisance | None = None  # this tick's, for locating an onset
        self.explained: np.ndarray | None = None  # this tick's innovations' part the nuisance explains (None: none)
        self.z2 = np.zeros((count, len(lags)), dtype=np.float32)
        self.scale = np.ones((count, len(lags)), dtype=np.float32)  # each lag's output variance at rest (>= 1)
        # an alarm's step and lag where none fired (most ticks): shared, never written
        self._no_step, self._no_lag = readonly(np.zeros(count)), readonly(np.zeros(count, dtype=int))

    def learn_scale(self, mask: np.ndarray, rate: float) -> None:
        """Learn, for the patches in ``mask`` (at rest), each lag's output variance: 1 on white
        innovations; more where a misfit the model leaves is slow (its power sits at the long
        lags, which the innovations' own spread does not show). The test then asks that much
        more at those lags rather than fire more often."""
        rows = np.flatnonzero(mask)
        if len(rows):
            learnt = self.scale[rows] + np.float32(rate) * (self.z2[rows] - self.scale[rows])
            self.scale[rows] = np.maximum(learnt, 1.0)

    def update(self, e: np.ndarray, enabled: np.ndarray, stricter: np.ndarray | None = None,
               signed: np.ndarray | None = None, nuisance: "Nuisance | None" = None,
               factor: np.ndarray | None = None) -> Alarm:
        """Take this tick's innovations; which patches fire (``enabled`` ones only). Those in
        ``signed`` take only one sign of step as an alarm (the caller sets the others aside),
        and are tested against ``h_signed``; those in ``stricter`` need twice their threshold,
        and every threshold is multiplied by ``factor`` (per patch) where it is given.
        A ``nuisance`` signature of unknown size in some patches' window is projected out
        of their test first."""
        m = self.m
        self.buffer[:, self.pos] = e
        self.buffer[:, self.pos + m] = e
        self.pos = (self.pos + 1) % m
        window = self.buffer[:, self.pos:self.pos + m]
        # one product over the whole window: cutting it into blocks of lags (a short lag's
        # filter is zero beyond its ticks) saves work but costs more in numpy's calls, at
        # 1 to 500 patches
        a = np.matmul(window, self.w)
        self.z2 = a * a * self._inverse_energy  # each lag's filter output, squared, in its own std
        self._nuisance = nuisance
        self.explained = None
        if nuisance is not None and len(nuisance.rows):
            data = self.buffer[nuisance.rows, self.pos:self.pos + m]
            a_p, e_p, newest = nuisance.project(data, a[nuisance.rows], self.w, self.energy, nuisance.filtered)
            self.z2[nuisance.rows] = a_p * a_p / e_p
            self.explained = np.zeros(len(e))
            self.explained[nuisance.rows] = newest
        # the largest over lags; reduced along the first axis of a contiguous copy, which
        # numpy does several times faster than along a short last axis
        self.llr = 0.5 * np.maximum.reduce(np.ascontiguousarray((self.z2 / self.scale).T), axis=0).astype(np.float64)
        h = self.h if signed is None else np.where(signed, self.h_signed, self.h)
        if stricter is not None:
            h = np.where(stricter, 2.0 * h, h)
        if factor is not None:
            h = h * factor
        self.above = np.where(enabled & (self.llr > h), self.above + 1, 0)
        fired = self.above >= self.min_on
        if not any_set(fired):
            return Alarm(fired, self._no_step, self._no_lag)
        theta, lag = np.zeros(len(e)), np.zeros(len(e), dtype=int)
        f = np.flatnonzero(fired)
        lag[f], theta[f] = self.locate(fired)  # the onset on every tick, not just the test's lags
        return Alarm(fired, theta, lag)

    def locate(self, mask: np.ndarray, longest: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """For the patches in ``mask``: the most likely onset (ticks ago, every tick up to the
        window or ``longest``) of a step in the window, and the step (W)."""
        f = np.flatnonzero(mask)
        w, energy = self._dense()
        window = self.buffer[f, self.pos:self.pos + self.m].astype(np.float64)
        a = window @ w
        e_f = np.broadcast_to(energy, a.shape)
        nuisance = self._nuisance
        if nuisance is not None and len(nuisance.rows):
            hit = np.isin(f, nuisance.rows)
            if any_set(hit):
                order = np.argsort(nuisance.rows)
                pick = order[np.searchsorted(nuisance.rows[order], f[hit])]
                sub = Nuisance(nuisance.rows[pick], nuisance.window[pick],
                               None if nuisance.energy is None else nuisance.energy[pick])
                a, e_f = a.copy(), e_f.copy()
                a[hit], e_f[hit], _ = sub.project(window[hit], a[hit], w, energy)
        llr = a * a / e_f
        if longest is not None:
            llr = np.where(np.arange(1, self.m + 1)[None, :] <= longest[f][:, None], llr, -np.inf)
        best = np.argmax(llr, axis=1)
        rows = np.arange(len(f))
        return best + 1, a[rows, best] / e_f[rows, best]

    def _dense(self) -> tuple[np.ndarray, np.ndarray]:
        """Matched filters for every lag up to the window (built on first use)."""
        if self._dense_filters is None:
            self._dense_filters = every_lag_filters(self.signature, self.m)
        return self._dense_filters

    def fit_out(self, mask: np.ndarray) -> None:
        """Take the last tick's nuisance, fitted, out of the windows of the patches in ``mask``
        for good: its cause is over (a new switch begins; from it on the new switch's is
        projected), and what it left in the window must not be read as a step once it is no
        longer projected out. Called before this tick's :meth:`update`."""
        nuisance = self._nuisance
        if nuisance is None or not len(nuisance.rows):
            return
        pick = np.flatnonzero(mask[nuisance.rows])
        if not len(pick):
            return
        rows, m = nuisance.rows[pick], self.m
        window = self.buffer[rows, self.pos:self.pos + m].astype(np.float64)
        shape = np.asarray(nuisance.window[pick], dtype=np.float64)
        energy = (shape * shape).sum(axis=1)
        size = np.where(energy > 1e-9, (shape * window).sum(axis=1) / np.maximum(energy, 1e-300), 0.0)
        corrected = (window - size[:, None] * shape).astype(np.float32)
        for offset in (self.pos, (self.pos + m) % (2 * m)):  # both copies of each innovation
            cols = (np.arange(m) + offset) % (2 * m)
            self.buffer[rows[:, None], cols[None, :]] = corrected

    def clear(self, mask: np.ndarray) -> None:
        """Forget the evidence of the patches in ``mask`` (after a change has been accounted)."""
        if not any_set(mask):
            return
        self.buffer[mask] = 0.0
        self.above[mask] = 0
        self.llr[mask] = 0.0
        self.z2[mask] = 0.0


def fft_length(n: int) -> int:
    """The smallest length of at least ``n`` whose only factors are 2, 3 and 5 (fast FFTs)."""
    best = 1 << max(n - 1, 0).bit_length()
    p5 = 1
    while p5 < best:
        p35 = p5
        while p35 < best:
            p = p35 * (1 << max((-(-n // p35)) - 1, 0).bit_length())  # the power of 2 that brings p35 to n
            best = min(best, p)
            p35 *= 3
        p5 *= 5
    return best


def lag_maximum(e: np.ndarray, w: np.ndarray, llr: Callable[[np.ndarray, int], np.ndarray]) -> np.ndarray:
    """At every tick of ``e`` (ticks x channels, the window's worth before the first), the
    largest over the lags of ``llr(output, lag's column)``, the outputs of each matched
    filter of ``w`` by FFT correlation (the readings' transform taken once for every lag)."""
    ticks, rows = e.shape[0], w.shape[0]
    n = fft_length(ticks)
    spectrum = np.fft.rfft(e, n, axis=0)
    out = np.full((ticks - rows + 1, e.shape[1]), -np.inf)
    for c in range(w.shape[1]):
        # Correlation with the filter is convolution with it reversed; the circular wrap
        # touches only the first rows - 1 outputs, which are not kept.
        kernel = np.fft.rfft(w[::-1, c], n)
        output = np.fft.irfft(spectrum * kernel[:, None], n, axis=0)[rows - 1:ticks]
        np.maximum(out, llr(output, c), out=out)
    return out


def glr_statistic(e: np.ndarray, w: np.ndarray, energy: np.ndarray) -> np.ndarray:
    """The largest llr over lags at every tick of ``e`` (ticks x channels), the step's size unknown."""
    return lag_maximum(e, w, lambda a, c: a * a / (2.0 * energy[c]))


def alarm_count(stat: np.ndarray, threshold: float, min_on: int, dead: int) -> int:
    """Alarms on ``stat`` (ticks x channels): ``min_on`` ticks over the threshold, counted
    once per burst (a run starting within ``dead`` ticks of the previous one is the same)."""
    above = stat > threshold
    held = above.copy()
    for k in range(1, min_on):
        held[k:] &= above[:-k]
        held[:k] = False
    starts = held.copy()
    starts[1:] &= ~held[:-1]
    channel, tick = np.nonzero(starts.T)  # sorted by channel, then tick
    if not len(tick):
        return 0
    new = np.ones(len(tick), dtype=bool)
    new[1:] = (channel[1:] != channel[:-1]) | (tick[1:] - tick[:-1] > dead)
    return int(new.sum())


THRESHOLD_GRID = np.linspace(4.0, 20.0, 17)


@dataclass(frozen=True)
class RateCounts:
    """Alarms an hour at each threshold of a grid, and how many hours they were counted on."""

    per_h: np.ndarray
    hours: float


def calibrate_threshold(signature: tuple[float, ...], lags: tuple[int, ...], min_on: int,
                        false_alarms_per_h: float, dt: float, seed: int = 2024) -> float:
    """The threshold ``h`` giving ``false_alarms_per_h`` per patch when nobody touches.

    Runs the test on 33 h of white noise (100 channels of 20 minutes; about a third of a
    second, cached for every rate of the same test), then :func:`threshold_from_rates`.
    """
    return threshold_from_rates(THRESHOLD_GRID, _white_noise_rates(signature, lags, min_on, dt, seed),
                                false_alarms_per_h)


@lru_cache(maxsize=32)
def _white_noise_rates(signature: tuple[float, ...], lags: tuple[int, ...], min_on: int, dt: float,
                       seed: int) -> RateCounts:
    rho, lag_arr = np.array(signature), np.array(lags)
    w = signature_matrix(rho, lag_arr)
    energy = (w ** 2).sum(axis=0)
    rng = np.random.default_rng(seed)
    channels, steps = 100, int(round(1200.0 / dt))
    stat = glr_statistic(rng.standard_normal((steps + w.shape[0] - 1, channels)), w, energy)
    return alarm_rates(stat, stat.size * dt / 3600.0, min_on, w.shape[0])


def alarm_rates(stat: np.ndarray, hours: float, min_on: int, dead: int) -> RateCounts:
    """The alarms an hour (:func:`alarm_count`) that ``stat`` (ticks x channels, ``hours`` of
    them in all, nobody touching) raises at each threshold of :data:`THRESHOLD_GRID`."""
    counts = np.array([alarm_count(stat, h, min_on, dead) for h in THRESHOLD_GRID])
    return RateCounts(counts / hours, hours)


def threshold_for_rate(stat: np.ndarray, hours: float, per_h: float, min_on: int, dead: int) -> float:
    """The threshold at which ``stat`` (ticks x channels, ``hours`` of them in all, nobody
    touching) raises ``per_h`` alarms an hour (:func:`alarm_count`, :func:`threshold_from_rates`)."""
    return threshold_from_rates(THRESHOLD_GRID, alarm_rates(stat, hours, min_on, dead), per_h)


def threshold_from_rates(grid: np.ndarray, rates: RateCounts, per_h: float) -> float:
    """The threshold giving ``per_h`` alarms an hour from the rates counted over ``grid``; below
    the rates that can be counted (fewer than 10 alarms), extrapolated on the last points: the
    log of the rate falls linearly with the threshold (the tail of a likelihood ratio)."""
    counted = rates.per_h
    usable = counted * rates.hours >= 10
    if per_h >= counted[0]:
        return float(grid[0])
    hs, logr = grid[usable], np.log(counted[usable])
    if len(hs) >= 2 and per_h >= counted[usable][-1]:
        return float(np.interp(-np.log(per_h), -logr, hs))
    slope, icept = np.polyfit(hs[-4:], logr[-4:], 1)
    return float((np.log(per_h) - icept) / slope)
