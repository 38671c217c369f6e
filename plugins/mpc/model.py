"""Discrete FOPDT models, their condensed predictions, move blocking and input history.

``x(k+1) = a x(k) + b u(k - d)``: ``x`` the controlled temperature's deviation (from
ambient for ``mpc``), ``u`` the input, ``d`` whole periods of dead time. Predictions use
the inputs already sent for the first ``d`` steps, so dead time costs no decision
variables.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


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

    Step by step while inputs already sent are still arriving (the longest dead time), then
    in closed form: with no input, ``p`` decays as ``lag^k`` and ``x`` as
    ``a^k x + b lag p (a^k - lag^k) / (a - lag)`` (``b p k a^k`` where ``a == lag``).
    """
    n = len(x0)
    out = np.empty((n, horizon))
    x = x0.astype(float).copy()
    lag = np.zeros(n) if lag is None else np.asarray(lag, dtype=float)
    p = np.zeros(n) if p0 is None else p0.astype(float).copy()
    rows = np.arange(n)
    depth = history.shape[1]
    stepped = min(horizon, int(np.max(d, initial=0)) + 1) if n else horizon
    for i in range(1, stepped + 1):
        offset = i - 1 - d  # input index relative to now: negative means already sent
        past = offset < 0
        u = np.zeros(n)
        if past.any():
            u[past] = history[rows[past], depth + offset[past]]
        p = lag * p + (1.0 - lag) * u
        x = a * x + b * p
        out[:, i - 1] = x
    if stepped < horizon:
        # powers per distinct (a, lag): a layout has few models however many patches
        pairs, which = np.unique(np.stack([a, lag], axis=1), axis=0, return_inverse=True)
        which = which.ravel()
        k = np.arange(1, horizon - stepped + 1, dtype=float)
        a_k = np.power(pairs[:, :1], k[None, :])
        lag_k = np.power(pairs[:, 1:], k[None, :])
        gap = pairs[:, 0] - pairs[:, 1]
        close = np.abs(gap) <= 1e-12 * np.abs(pairs[:, 0])
        # per distinct pair, the fast node's share per unit of b p: (a^k - lag^k) lag / (a - lag), or k a^k
        shape = np.where(close[:, None], k[None, :] * a_k,
                         (a_k - lag_k) * (pairs[:, 1] / np.where(close, 1.0, gap))[:, None])
        out[:, stepped:] = x[:, None] * a_k[which] + (b * p)[:, None] * shape[which]
    return out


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
