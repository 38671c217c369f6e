"""FOPDT identification from step tests: output-error fits with bounds, a robust loss and
standard errors, and the reasons a fit is not to be trusted.

The model is the controllers' (:class:`skinframe.thermal.ModeParams`): the controlled
temperature answers the Peltier setpoint as first order plus dead time,
``y(t) = y0 + gain * du * (1 - exp(-(t - t_step - L) / tau))`` for ``t > t_step + L``. A
step may start from rest or on top of a response still under way (a cooling step that
follows a heating one): then what the earlier step's fitted model predicts is carried on
under it (superposition), so the later fit sees only its own step.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy.optimize import least_squares

from .settle import Asymptote

HOLDOUT_FRACTION = 0.2
"""The tail of a step's record kept out of the fit and used to judge it (NRMSE)."""
MAX_NRMSE = 0.08
"""A fit whose held-out tail misses by more than this share of the response is rejected."""
MAX_RELATIVE_ERROR = 0.25
"""A gain or time constant known no better than this (one standard error) is rejected."""
MAX_GAIN = 1.05
"""The most a passive thermal path can pass (1, plus what noise and a drifting rest allow)."""


@dataclass(frozen=True)
class StepInput:
    """One setpoint step: when it began, by how much, and over how long the setpoint
    slewed to its new level (the guard's rate limit): the fit takes the ramp as it was,
    so the dead time is the plant's own, whatever the step's size."""

    t_s: float
    du_c: float
    ramp_s: float = 0.0


@dataclass(frozen=True)
class FOPDTFit:
    """A fitted model, its standard errors and how well it predicts its held-out tail.

    ``problems`` says why the fit must not be used (empty when it may)."""

    gain: float
    tau_s: float
    dead_time_s: float
    gain_se: float
    tau_se: float
    dead_time_se: float
    nrmse: float
    samples: int
    problems: tuple[str, ...] = field(default=())

    @property
    def ok(self) -> bool:
        return not self.problems

    def response(self, t: np.ndarray, step: StepInput) -> np.ndarray:
        """This model's response (a deviation from the rest) to ``step``."""
        return step_response(t, step, self.gain, self.tau_s, self.dead_time_s)


def step_response(t: np.ndarray, step: StepInput, gain: float, tau_s: float, dead_time_s: float) -> np.ndarray:
    """The FOPDT's response to ``step`` and its ramp (zero before it and during the dead time)."""
    s = np.maximum(np.asarray(t, float) - step.t_s - dead_time_s, 0.0)
    if step.ramp_s <= 0:
        return gain * step.du_c * -np.expm1(-s / tau_s)
    r = step.ramp_s
    # the response to a ramp is the step response integrated over it
    rising = s - tau_s * -np.expm1(-s / tau_s)
    held = r - tau_s * (np.exp(-np.maximum(s - r, 0.0) / tau_s) - np.exp(-s / tau_s))
    return gain * step.du_c / r * np.where(s <= r, rising, held)


def initial_guess(t: np.ndarray, y: np.ndarray, step: StepInput, asymptote: float | None) -> tuple[float, float, float]:
    """Gain, time constant and dead time from the two-point method (28 % and 63 % of the
    change), on the asymptote where one is given, else on the last value."""
    if asymptote is not None and np.isfinite(asymptote):
        final = asymptote
    else:
        final = float(np.median(y[-max(3, len(y) // 20):]))
    change = final
    if change == 0 or step.du_c == 0:
        return 0.5, max(float(t[-1] - step.t_s) / 3, 1.0), 0.0
    frac = y / change
    after = t >= step.t_s

    def crossing(level: float) -> float | None:
        hit = np.nonzero(after & (frac >= level))[0]
        return float(t[hit[0]] - step.t_s) if hit.size else None

    t28, t63 = crossing(0.283), crossing(0.632)
    if t28 is None or t63 is None or t63 <= t28:
        return change / step.du_c, max(float(t[-1] - step.t_s) / 3, 1.0), 0.0
    tau = 1.5 * (t63 - t28)
    return change / step.du_c, max(tau, 1.0), max(t63 - tau, 0.0)


def fit_step(t: np.ndarray, y: np.ndarray, step: StepInput, *, noise_c: float, asymptote: Asymptote | None = None,
             max_dead_time_s: float | None = None) -> FOPDTFit:
    """Fit the response ``y(t)`` (a deviation from the rest, with whatever came before
    already taken off) to ``step``.

    Output-error least squares with a soft-L1 loss at three times ``noise_c`` (a stray
    reading does not pull the fit), bounded to positive time constants and dead times no
    longer than the record. The last :data:`HOLDOUT_FRACTION` of the record judges the fit.
    """
    t, y = np.asarray(t, float), np.asarray(y, float)
    keep = np.isfinite(y)
    t, y = t[keep], y[keep]
    if len(t) < 20:
        raise ValueError(f"a step record of {len(t)} valid samples is too short to fit (20 at least)")
    span = float(t[-1] - step.t_s)
    cut = step.t_s + (1.0 - HOLDOUT_FRACTION) * span
    fit_part, tail = t <= cut, t > cut
    k0, tau0, l0 = initial_guess(t, y, step, asymptote.final if asymptote is not None else None)
    dead_max = min(max_dead_time_s if max_dead_time_s is not None else span, span)
    lower = np.array([-MAX_GAIN, 1.0, 0.0])
    upper = np.array([MAX_GAIN, 20.0 * span, dead_max])
    x0 = np.clip([k0, tau0, l0], lower + 1e-9, upper - 1e-9)

    t_fit, y_fit = t[fit_part], y[fit_part]
    if asymptote is not None and asymptote.final * step.du_c > 0:
        t_fit, y_fit = _carried_on(t, y, asymptote)

    def residual(x: np.ndarray) -> np.ndarray:
        return step_response(t_fit, step, *x) - y_fit

    scale = 3.0 * max(noise_c, 1e-4)
    result = least_squares(residual, x0, bounds=(lower, upper), loss="soft_l1", f_scale=scale,
                           x_scale=[max(abs(k0), 0.05), max(tau0, 1.0), max(tau0 / 4, 1.0)])
    gain, tau, dead = (float(v) for v in result.x)
    real = int(fit_part.sum())  # the carried-on tail is a prediction, not evidence: errors from the record alone
    errors = _standard_errors(result.jac[:real], result.fun[:real], len(result.x))
    predicted = step_response(t[tail], step, gain, tau, dead)
    swing = max(abs(gain * step.du_c), 1e-9)
    nrmse = float(np.sqrt(np.mean((predicted - y[tail]) ** 2)) / swing) if tail.any() else float("nan")
    problems = _problems(result.x, errors, result.active_mask, lower, upper, nrmse, span)
    return FOPDTFit(gain, tau, dead, *errors, nrmse=nrmse, samples=int(fit_part.sum()), problems=problems)


TAIL_TAUS = 8.0


def _carried_on(t: np.ndarray, y: np.ndarray, asymptote: Asymptote) -> tuple[np.ndarray, np.ndarray]:
    """The record up to its held-out tail, then the asymptote's prediction on from its end,
    at the record's own spacing."""
    cut = t[0] + (1.0 - HOLDOUT_FRACTION) * (t[-1] - t[0])
    keep = t <= cut
    dt = float(np.median(np.diff(t)))
    end_y = float(np.mean(y[-max(5, len(y) // 50):]))
    extra = np.arange(t[-1] + dt, t[-1] + TAIL_TAUS * asymptote.tau_s, dt)
    tail = asymptote.final - (asymptote.final - end_y) * np.exp(-(extra - t[-1]) / asymptote.tau_s)
    return np.concatenate([t[keep], extra]), np.concatenate([y[keep], tail])


def _standard_errors(jac: np.ndarray, fun: np.ndarray, p: int) -> tuple[float, float, float]:
    """One standard error per parameter from the Jacobian at the optimum (inf where the
    data do not determine it)."""
    dof = max(len(fun) - p, 1)
    s2 = float(np.sum(fun ** 2)) / dof
    try:
        cov = np.linalg.inv(jac.T @ jac) * s2
        diag = np.diag(cov)
        if np.any(~np.isfinite(diag)) or np.any(diag < 0):
            raise np.linalg.LinAlgError
        se = np.sqrt(diag)
    except np.linalg.LinAlgError:
        se = np.full(p, np.inf)
    return float(se[0]), float(se[1]), float(se[2])


NAMES = ("gain", "tau_s", "dead_time_s")


def _problems(x: np.ndarray, se: Sequence[float], active: np.ndarray, lower: np.ndarray, upper: np.ndarray,
              nrmse: float, span: float) -> tuple[str, ...]:
    gain, tau, dead = x
    out = []
    for name, side, lo, hi in zip(NAMES, active, lower, upper):
        if side < 0 and name != "dead_time_s":  # no dead time is a plausible answer
            out.append(f"{name} sits on its lower bound ({lo:g})")
        elif side > 0:
            out.append(f"{name} sits on its upper bound ({hi:g}): the record is too short or the step too small")
    if gain <= 0:
        out.append(f"gain {gain:.3g} is not positive: the patch does not follow the Peltier (wrong sensor or valve?)")
    elif gain > MAX_GAIN:
        out.append(f"gain {gain:.3g} is above {MAX_GAIN}: more change than the Peltier gave")
    if np.isfinite(nrmse) and nrmse > MAX_NRMSE:
        out.append(f"the held-out tail misses by {nrmse:.0%} of the response (at most {MAX_NRMSE:.0%})")
    for name, v, e in (("gain", gain, se[0]), ("tau_s", tau, se[1])):
        if not np.isfinite(e) or (v != 0 and e / abs(v) > MAX_RELATIVE_ERROR):
            out.append(f"{name} is undetermined by the data (standard error {e:.3g} of {v:.3g})")
    if tau > 10 * span:
        out.append(f"tau_s {tau:.0f} s is over ten times the record ({span:.0f} s): the response barely started")
    return tuple(out)
