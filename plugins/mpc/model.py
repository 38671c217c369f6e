"""Discrete FOPDT models, their condensed predictions, move blocking and input history.

``x(k+1) = a x(k) + b u(k - d)``: ``x`` the controlled temperature's deviation (from
ambient for ``mpc``), ``u`` the input, ``d`` whole periods of dead time. Predictions use
the inputs already sent for the first ``d`` steps, so dead time costs no decision
variables.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from skinframe.arrays import all_set, readonly


@dataclass(frozen=True)
class DiscreteFOPDT:
    """One patch's sampled model: ``p(k+1) = lag p(k) + (1 - lag) u(k - d)``, then
    ``x(k+1) = a x(k) + b p(k+1)``. With ``lag = 0`` it is the plain first order plus dead
    time ``x(k+1) = a x(k) + b u(k - d)``; a lag models a fast node (the pipe's water) in
    front of the slow one, which keeps heating it for a while after the input stops."""

    a: float
    b: float
    d: int
    lag: float = 0.0


def discretise(tau_s: float, dead_time_s: float, gain: float, ts: float, method: str = "zoh") -> DiscreteFOPDT:
    """Sample a FOPDT model every ``ts`` seconds.

    ``zoh`` is exact for an input held over each period: ``a = exp(-ts/tau)``. ``paper``
    is the prototype's eq. 7: ``a = tau / (tau + ts)`` (backward Euler).
    """
    if method == "zoh":
        a = math.exp(-ts / tau_s)
    elif method == "paper":
        a = tau_s / (tau_s + ts)
    else:
        raise ValueError(f"unknown discretisation {method!r}")
    return DiscreteFOPDT(a, gain * (1.0 - a), int(round(dead_time_s / ts)))


def pulse_response(m: DiscreteFOPDT, horizon: int) -> np.ndarray:
    """``r[j]``: ``x(k+1+j)`` after a unit input at ``k`` alone (dead time included)."""
    out = np.empty(horizon)
    p = x = 0.0
    for j in range(horizon):
        p = m.lag * p + (1.0 - m.lag) * (1.0 if j == m.d else 0.0)
        x = m.a * x + m.b * p
        out[j] = x
    return out


def forced_matrix(m: DiscreteFOPDT, horizon: int) -> np.ndarray:
    """``Phi[i-1, s]``: effect on ``x(k+i)`` (i = 1..H) of a unit input at ``k+s`` (s = 0..H-1)."""
    r = pulse_response(m, horizon)
    i = np.arange(horizon)[:, None]
    s = np.arange(horizon)[None, :]
    return np.where(i >= s, r[np.clip(i - s, 0, horizon - 1)], 0.0)


def block_lengths(horizon: int, blocks: int, growth: float = 1.25) -> np.ndarray:
    """Lengths (in periods) of ``blocks`` move blocks covering ``horizon``, short ones first."""
    blocks = max(1, min(blocks, horizon))
    raw = growth ** np.arange(blocks)
    lengths = np.maximum(1, np.floor(raw / raw.sum() * horizon)).astype(int)
    lengths[-1] += horizon - lengths.sum()
    while lengths[-1] < 1:  # rounding left the last block empty: borrow from the longest
        k = int(np.argmax(lengths[:-1]))
        lengths[k] -= 1
        lengths[-1] += 1
    return lengths


def horizon_and_blocks(horizon_s: float, blocks: int, ts: float) -> tuple[int, np.ndarray]:
    """The horizon in periods (at least 2) and its move-block lengths."""
    horizon = max(2, int(round(horizon_s / ts)))
    return horizon, block_lengths(horizon, blocks)


def block_matrix(lengths: np.ndarray) -> np.ndarray:
    """``B`` such that the input sequence is ``B @ blocked`` (each block held over its length)."""
    rows = int(lengths.sum())
    out = np.zeros((rows, len(lengths)))
    start = 0
    for j, n in enumerate(lengths):
        out[start:start + n, j] = 1.0
        start += n
    return out


def free_response(a: np.ndarray, b: np.ndarray, d: np.ndarray, x0: np.ndarray, history: np.ndarray,
                  horizon: int, lag: np.ndarray | None = None, p0: np.ndarray | None = None) -> np.ndarray:
    """Predicted ``x(k+1..k+H)`` of many models with no new input, from the inputs already sent.

    ``history[j, -1]`` is model j's input at ``k-1``, ``history[j, -2]`` at ``k-2``, ...;
    ``lag`` and ``p0`` give the fast nodes (none by default). Returns shape (models, H).

    While inputs already sent are still arriving (the longest dead time), by each model's
    responses to them (:func:`_arrival_maps`, tabled once); then in closed form: with no
    input, ``p`` decays as ``lag^k`` and ``x`` as ``a^k x + b lag p (a^k - lag^k) / (a - lag)``
    (``b p k a^k`` where ``a == lag``).
    """
    n = len(x0)
    out = np.empty((n, horizon))
    x = x0.astype(float).copy()
    lag = np.zeros(n) if lag is None else np.asarray(lag, dtype=float)
    p = np.zeros(n) if p0 is None else p0.astype(float).copy()
    depth = history.shape[1]
    stepped = min(horizon, int(np.max(d, initial=0)) + 1) if n else horizon
    if stepped and n:
        # the inputs already sent, as they arrive over the first ticks (0 once they are all in)
        offset = np.arange(stepped)[None, :] - np.asarray(d, dtype=int)[:, None]  # relative to now
        arriving = np.where(offset < 0, history[np.arange(n)[:, None], np.clip(depth + offset, 0, depth - 1)], 0.0)
    for a_g, lag_g, rows in _model_groups(a, lag):
        x_g, bp_g = x[rows], b[rows] * p[rows]
        if stepped:
            maps = _arrival_maps(a_g, lag_g, stepped)
            sent = arriving[rows]
            out[rows, :stepped] = (np.column_stack([x_g, bp_g]) @ maps.free
                                   + b[rows, None] * (sent @ maps.x_from_u))
            x_g = out[rows, stepped - 1]
            bp_g = b[rows] * (p[rows] * maps.p_from_p + sent @ maps.p_from_u)
        if stepped < horizon:
            out[rows, stepped:] = np.column_stack([x_g, bp_g]) @ _decay(a_g, lag_g, horizon - stepped)
    return out


@dataclass(frozen=True)
class ArrivalMaps:
    """Over ``steps`` ticks of ``p_i = lag p_(i-1) + (1 - lag) u_i``, ``x_i = a x_(i-1) + b p_i``:
    ``free`` (2 x steps), ``x_i`` per unit of ``x_0`` and of ``b p_0``; ``x_from_u`` (steps x
    steps, ``[k, i]``), ``x_i`` per unit of ``b u_k``; and ``p_steps`` per unit of ``p_0`` and
    of each ``u_k``."""

    free: np.ndarray
    x_from_u: np.ndarray
    p_from_p: float
    p_from_u: np.ndarray


@functools.lru_cache(maxsize=256)
def _arrival_maps(a: float, lag: float, steps: int) -> ArrivalMaps:
    """:class:`ArrivalMaps`, by stepping every source at once (once per model and dead time:
    a plan then takes one product where it took a step per tick of dead time)."""
    sources = steps + 2  # x_0, p_0, u_1 .. u_steps
    x, p = np.zeros(sources), np.zeros(sources)
    x[0], p[1] = 1.0, 1.0
    xs = np.empty((steps, sources))
    for i in range(steps):
        u = np.zeros(sources)
        u[2 + i] = 1.0
        p = lag * p + (1.0 - lag) * u
        x = a * x + p  # (x_0's own column has no p: it decays as a^i)
        xs[i] = x
    return ArrivalMaps(readonly(np.ascontiguousarray(xs[:, :2].T)), readonly(np.ascontiguousarray(xs[:, 2:].T)),
                       float(p[1]), readonly(p[2:].copy()))  # shared by every plan: never written


@functools.lru_cache(maxsize=256)
def _decay(a: float, lag: float, ticks: int) -> np.ndarray:
    """``x_k`` over ``ticks`` ticks with no input (2 x ticks): per unit of ``x_0``, ``a^k``;
    per unit of ``b p_0``, ``(a^k - lag^k) lag / (a - lag)`` (``k a^k`` where ``a == lag``)."""
    k = np.arange(1, ticks + 1, dtype=float)
    a_k, lag_k = a ** k, lag ** k
    gap = a - lag
    shape = k * a_k if abs(gap) <= 1e-12 * abs(a) else (a_k - lag_k) * (lag / gap)
    return readonly(np.vstack([a_k, shape]))


def _model_groups(a: np.ndarray, lag: np.ndarray) -> list[tuple[float, float, Any]]:
    """The models' distinct ``(a, lag)``, each with its rows (a slice where all share one: a
    layout has few models however many patches)."""
    if not len(a) or (all_set(a == a[0]) and all_set(lag == lag[0])):
        return [(float(a[0]), float(lag[0]), slice(None))] if len(a) else []
    pairs, which = np.unique(np.stack([a, lag], axis=1), axis=0, return_inverse=True)
    which = which.ravel()
    return [(float(a_g), float(lag_g), np.flatnonzero(which == g)) for g, (a_g, lag_g) in enumerate(pairs)]


class InputHistory:
    """The last ``depth`` inputs of several channels (newest last)."""

    def __init__(self, channels: int, depth: int, initial: float = 0.0) -> None:
        self.values = np.full((channels, max(depth, 1)), initial)

    def push(self, inputs: np.ndarray) -> None:
        self.values = np.roll(self.values, -1, axis=1)
        self.values[:, -1] = inputs


def cover_drive_model(tau_s: float, dead_time_s: float, gain: float, tank_tau_s: float, fast_tau_s: float,
                      ts: float) -> DiscreteFOPDT:
    """The patch driven by ``v = duty * (T_supply - T_patch)``, from its FOPDT at full flow.

    At full flow the FOPDT says ``C dT/dt = G_c (T_s - T) - G_loss (T - T_amb)`` with
    ``G_c / C = K / tau`` and ``G_loss / C = (1 - K) / tau``. Written in the drive ``v``,
    the patch (deviation from ambient) is first order with time constant
    ``tau / (1 - K)`` and gain ``K / (1 - K)``: opening a valve heats it with ``tau``,
    closing it leaves it to coast with the much slower loss time constant, as the plant
    does. In front of it sits the fast node (``fast_tau_s``, the pipe's water or a thin
    cover), which goes on heating for a while after a valve closes. The dead time left to
    the valve is the FOPDT's less the tank's and the fast node's lags.
    """
    k = min(max(gain, 1e-3), 0.995)
    a = math.exp(-ts * (1.0 - k) / tau_s)
    lag = math.exp(-ts / fast_tau_s) if fast_tau_s > 0 else 0.0
    d = int(round(max(0.0, dead_time_s - tank_tau_s - fast_tau_s) / ts))
    return DiscreteFOPDT(a, k / (1.0 - k) * (1.0 - a), d, lag)


def tank_model(tau_s: float, ts: float) -> DiscreteFOPDT:
    """The supply (tank) temperature following the Peltier setpoint with unit gain."""
    a = math.exp(-ts / max(tau_s, 1e-6))
    return DiscreteFOPDT(a, 1.0 - a, 0)
