"""When a step test may stop, and when a loop is at rest.

A step stops early once what is left of the response is predictable: three equally
spaced points of a first-order response give its asymptote,
``y_inf = y3 + (y3 - y2) r / (1 - r)`` with ``r = (y3 - y2) / (y2 - y1) = exp(-D / tau)``
(the estimate Marlin's M306 and Kalico's MPC_CALIBRATE use). When successive estimates
agree, the record holds what a fit needs, typically 1.5 to 2 time constants after the
dead time, not the 5 that settling takes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Asymptote:
    """Where a first-order response is going, and how fast (from three points)."""

    final: float
    tau_s: float


def three_point(y1: float, y2: float, y3: float, spacing_s: float) -> Asymptote | None:
    """The asymptote and time constant of a first-order response through three points
    ``spacing_s`` apart; None where the points are not those of a settling response."""
    d1, d2 = y2 - y1, y3 - y2
    if d1 == 0 or not math.isfinite(d1) or not math.isfinite(d2):
        return None
    r = d2 / d1
    if not 0.0 < r < 0.95:
        return None
    return Asymptote(y3 + d2 * r / (1.0 - r), -spacing_s / math.log(r))


def window_mean(t: np.ndarray, y: np.ndarray, at: float, half_s: float) -> float:
    """Mean of ``y`` over ``at`` +- ``half_s`` (NaN readings left out)."""
    sel = (t >= at - half_s) & (t <= at + half_s) & np.isfinite(y)
    return float(np.mean(y[sel])) if sel.any() else float("nan")


SPAN = 0.5
"""The share of a response (its latest) the three points of its asymptote are taken from."""


def response_start(t: np.ndarray, y: np.ndarray, t_step: float, y0: float, noise_c: float) -> float | None:
    """When a response to a step at ``t_step`` leaves the rest's noise (None while it has not)."""
    moved = np.abs(y - y0) > 5.0 * noise_c + 0.02
    hit = np.nonzero((t > t_step) & moved)[0]
    return float(t[hit[0]]) if hit.size else None


def asymptote(t: np.ndarray, y: np.ndarray, start: float, now: float) -> Asymptote | None:
    """The three-point asymptote of the response that began at ``start``, from windowed
    means over its last :data:`SPAN` (the start of a response through several lags is
    not first order: points there overshoot the asymptote); None until the points are
    10 s apart or where they are not those of a settling response."""
    first = now - SPAN * (now - start)
    spacing = (now - first) / 2.0
    if spacing < 10.0:
        return None
    half = min(max(spacing / 10.0, 2.0), 30.0)
    y1 = window_mean(t, y, first + half, half)
    y2 = window_mean(t, y, first + spacing, half)
    y3 = window_mean(t, y, now - half, half)
    return three_point(y1, y2, y3, spacing - half)


class StepWatch:
    """Follows one temperature's response to a step and says when the rest is predictable.

    :param noise_c: the reading's noise; agreement is judged against it and the change.
    :param agree: successive asymptotes must agree within this share of the change.
    :param checks: how many successive estimates must agree.
    :param min_taus: the record must span this many estimated time constants after the
        response began, so that the fit sees the curve's shape, not only its start.
    """

    def __init__(self, t_step: float, y0: float, noise_c: float, *, agree: float = 0.03, checks: int = 3,
                 min_taus: float = 2.0) -> None:
        self.t_step = t_step
        self.y0 = y0
        self.noise_c = noise_c
        self.agree = agree
        self.checks = checks
        self.min_taus = min_taus
        self.estimates: list[Asymptote] = []
        self.settled = False
        self.response_start_s: float | None = None

    def update(self, t: np.ndarray, y: np.ndarray, now: float) -> None:
        """Look at the record ``(t, y)`` up to ``now``; call at the check rate (about every 10 s)."""
        if now - self.t_step < 30.0 or self.settled:
            return
        if self.response_start_s is None:
            self.response_start_s = response_start(t, y, self.t_step, self.y0, self.noise_c)
            if self.response_start_s is None:
                return
        start = self.response_start_s
        est = asymptote(t, y, start, now)
        if est is None:
            if now - start >= 20.0:
                self.estimates.clear()
            return
        self.estimates.append(est)
        recent = self.estimates[-self.checks:]
        if len(recent) < self.checks:
            return
        change = abs(est.final - self.y0)
        finals = np.array([e.final for e in recent])
        taus = np.array([e.tau_s for e in recent])
        half = min(max((now - start) / 20.0, 2.0), 30.0)
        tolerance = max(self.agree * change, 4.0 * self.noise_c / math.sqrt(max(half * 2, 1.0)))
        agreed = float(np.ptp(finals)) <= tolerance and float(np.ptp(taus)) <= 0.15 * float(np.mean(taus))
        if agreed and now - start >= self.min_taus * float(np.mean(taus)):
            self.settled = True

    def remaining_s(self, now: float) -> float | None:
        """About how long until it settles, from the latest estimate (None before one)."""
        if self.settled:
            return 0.0
        if not self.estimates or self.response_start_s is None:
            return None
        tau = self.estimates[-1].tau_s
        return max(self.response_start_s + self.min_taus * tau - now, 0.0)


def at_rest(t: np.ndarray, y: np.ndarray, now: float, window_s: float, rate_c_s: float) -> tuple[bool, float]:
    """Whether ``y`` drifted less than ``rate_c_s`` over the last ``window_s`` (a least-squares
    slope), and that slope (NaN until the window is full)."""
    sel = (t >= now - window_s) & np.isfinite(y)
    if not sel.any() or t[sel][0] > now - 0.9 * window_s or sel.sum() < 5:
        return False, float("nan")
    slope = float(np.polyfit(t[sel] - now, y[sel], 1)[0])
    return abs(slope) < rate_c_s, slope
