"""Banks of Kalman filters, one per patch, each with a disturbance state q for the heat
entering the cover that the network does not explain.

Two models of the corrected network (q enters the cover node):

- ``cover`` (the patch has a surface sensor): states [T_c, q]; inputs the measured pipe
  temperature and ambient; measured T_c. Pump and valves do not enter it at all: the
  pipe reading already says what the water does to the cover.
- ``pipe`` (pipe sensor alone): states [T_w, T_c, q]; inputs the water feeding the patch
  and ambient, the water coupling m (W/K, from pump duty and valves); measured T_w.

q is a random walk whose intensity sets the filter's bandwidth. The observer runs two
banks per model: a fast one whose q is the reported heat flow, and a slow twin whose q
is the no-contact baseline. The twin's q can be frozen per patch (while a contact is on)
and a known extra heat flow added (the contact's level); its normalised innovations are
white N(0, 1) while the model holds and nobody touches, and a step of contact heat
leaves a known signature in them (:attr:`Discrete.signature`), which is what the
detector's likelihood ratio test looks for. The filters are discretised exactly
(zero-order hold, matrix exponential) per distinct (heating, m), and the covariances
are propagated with numpy over all patches at once (Joseph form, valid for any gain).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from skinframe.arrays import any_set, readonly

from .network import PatchNetwork

MODELS = ("cover", "pipe")
SIGNATURE_TICKS = 1200  # the longest onset window, in ticks
FROZEN_TICKS = 3000  # beyond, a frozen filter's response to a step has settled


def initial_error_response(phi: np.ndarray, gain: np.ndarray, error: np.ndarray, ticks: int,
                           blind: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Innovations, and the state error (true - estimated) after each correction, of a
    filter with fixed ``gain`` whose estimate starts ``error`` off the true state, nobody
    touching; the first ``blind`` ticks it only predicts."""
    rho, errors = np.zeros(ticks), np.zeros((ticks, len(error)))
    for j in range(ticks):
        error = phi @ error
        if j >= blind:
            rho[j] = error[0]
            error = error - gain * rho[j]
        errors[j] = error
    return rho, errors


def step_response(phi: np.ndarray, gain: np.ndarray, ticks: int) -> tuple[np.ndarray, np.ndarray]:
    """Innovations, and the state error after each correction, of a filter with fixed
    ``gain`` when the true q steps by 1 W over the first tick (from rest): a q estimate
    1 W off."""
    error = np.zeros(phi.shape[0])
    error[-1] = 1.0
    return initial_error_response(phi, gain, error, ticks)


@dataclass(frozen=True)
class Discrete:
    """One discretised model, x+ = phi x + gamma u, and what its steady-state filter does."""

    phi: np.ndarray
    gamma: np.ndarray
    gain: np.ndarray  # steady-state Kalman gain (n x 1)
    innovation_var: float  # steady-state variance of the innovation
    signature: np.ndarray  # normalised innovations after a 1 W step of q, ticks 1..SIGNATURE_TICKS
    frozen_signature: np.ndarray  # the same with the filter's q frozen, ticks 1..FROZEN_TICKS
    frozen_error: np.ndarray  # (true - estimated) state then, per tick (FROZEN_TICKS x n)


def continuous(model: str, net: PatchNetwork, heating: bool, m: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of ``model`` with inputs u = [feed temperature, ambient]."""
    g_c = net.g_cover[0 if heating else 1]
    cc, cw = net.c_cover, net.c_pipe
    if model == "cover":
        a = np.array([[-(g_c + net.g_cover_amb) / cc, 1.0 / cc], [0.0, 0.0]])
        b = np.array([[g_c / cc, net.g_cover_amb / cc], [0.0, 0.0]])
        return a, b
    a = np.array([[-(m + g_c + net.g_pipe_amb) / cw, g_c / cw, 0.0],
                  [g_c / cc, -(g_c + net.g_cover_amb) / cc, 1.0 / cc],
                  [0.0, 0.0, 0.0]])
    b = np.array([[m / cw, net.g_pipe_amb / cw], [0.0, net.g_cover_amb / cc], [0.0, 0.0]])
    return a, b


def zoh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation with inputs held over ``dt``."""
    n, nu = a.shape[0], b.shape[1]
    block = np.zeros((n + nu, n + nu))
    block[:n, :n], block[:n, n:] = a, b
    e = sla.expm(block * dt)
    return e[:n, :n], e[:n, n:]


@dataclass(frozen=True)
class FilterDesign:
    """What the filters assume: measurement noise, q's random walk, model noise on temperatures."""

    noise_c: float  # std of a reading (noise and quantisation)
    q_walk_w: float  # std of q's change per sqrt(s) (W / sqrt(s))
    temp_walk_c: float  # std of unmodelled temperature change per sqrt(s)
    dt: float


@functools.lru_cache(maxsize=256)
def discretised(model: str, net: PatchNetwork, design: FilterDesign, heating: bool, m: float) -> Discrete:
    """``model`` at (heating, m) discretised, with its steady-state filter's figures: shared,
    read-only, by every bank of the same network and design (a Riccati solve and two step
    responses of a few thousand ticks each: observers of one network are built often)."""
    a, b = continuous(model, net, heating, m)
    phi, gamma = zoh(a, b, design.dt)
    n = len(phi)
    h = np.zeros((1, n))
    h[0, 0] = 1.0
    qd = np.diag([design.temp_walk_c ** 2] * (n - 1) + [design.q_walk_w ** 2]) * design.dt
    p = sla.solve_discrete_are(phi.T, h.T, qd, np.array([[design.noise_c ** 2]]))
    s = float((h @ p @ h.T)[0, 0] + design.noise_c ** 2)
    k = p @ h.T / s
    rho, _ = step_response(phi, k[:, 0], SIGNATURE_TICKS)
    frozen_gain = k[:, 0].copy()
    frozen_gain[-1] = 0.0
    rho_frozen, error_frozen = step_response(phi, frozen_gain, FROZEN_TICKS)
    return Discrete(*(readonly(x) for x in (phi, gamma, k)), s, *(readonly(x) for x in (
        rho / np.sqrt(s), rho_frozen / np.sqrt(s), error_frozen)))


class KalmanBank:
    """Kalman filters of one model for a set of patches (arrays over patches)."""

    def __init__(self, model: str, net: PatchNetwork, design: FilterDesign, count: int, initial_c: float,
                 q_uncertainty_w: float = 1.0) -> None:
        if model not in MODELS:
            raise ValueError(f"unknown model '{model}' (expected one of: {', '.join(MODELS)})")
        self.model, self.net, self.design = model, net, design
        self.n = n = 2 if model == "cover" else 3
        self.x = np.zeros((count, n))
        self.x[:, : n - 1] = initial_c
        p0 = np.diag([design.noise_c ** 2 * 4] * (n - 1) + [q_uncertainty_w ** 2])
        self.P = np.repeat(p0[None], count, axis=0)
        self.Qd = np.diag([design.temp_walk_c ** 2] * (n - 1) + [design.q_walk_w ** 2]) * design.dt
        self.R = design.noise_c ** 2
        self.innovation = np.zeros(count)  # last normalised innovation per patch (0: no reading)
        self._last_feed = np.full(count, np.nan)
        self._cache: dict[tuple[bool, float], Discrete] = {}
        self._cover_error: dict[tuple[bool, float, int], np.ndarray] = {}
        self._per_patch: tuple[bool, np.ndarray | None, PatchModels] | None = None

    @property
    def q(self) -> np.ndarray:
        """The estimated disturbance heat flow into each cover (W)."""
        return self.x[:, -1]

    def discrete(self, heating: bool, m: float) -> Discrete:
        """The discretised model at (heating, m) and its steady-state figures (cached)."""
        key = (heating, round(m, 6) if self.model == "pipe" else 0.0)
        got = self._cache.get(key)
        if got is None:
            got = discretised(self.model, self.net, self.design, *key)
            if len(self._cache) > 512:
                self._cache.clear()
            self._cache[key] = got
        return got

    def cover_error_signature(self, heating: bool, m: float, blind: int) -> np.ndarray:
        """Pipe model: the normalised innovations, ticks 1..FROZEN_TICKS, of the steady-state
        filter at (heating, m) whose cover estimate is 1 K off at a switch to that coupling,
        readings ignored for the first ``blind`` ticks (cached).

        While water flows the cover is barely observable and its estimate drifts; once a
        valve closes, the pipe relaxes towards the true cover and this is what the drift
        leaves in the innovations, of unknown size."""
        key = (heating, round(m, 6), blind)
        got = self._cover_error.get(key)
        if got is None:
            d = self.discrete(heating, m)
            error = np.zeros(self.n)
            error[1] = 1.0
            got = initial_error_response(d.phi, d.gain[:, 0], error, FROZEN_TICKS, blind)[0] / np.sqrt(d.innovation_var)
            if len(self._cover_error) > 512:
                self._cover_error.clear()
            self._cover_error[key] = got
        return got

    def account_contact(self, mask: np.ndarray, theta_w: np.ndarray, since_onset: np.ndarray,
                        since_end: np.ndarray, heating: bool, m: float) -> None:
        """A contact of ``theta_w`` watts, from ``since_onset`` to ``since_end`` ticks ago,
        ran while q was frozen and the filter did not know of it: correct the temperatures
        it disturbed (Willsky and Jones), so the filter goes on as if it had known."""
        d = self.discrete(heating, m)
        rows = np.flatnonzero(mask)
        last = FROZEN_TICKS - 1
        a = np.clip(since_onset[mask], 0, last)
        e = np.clip(since_end[mask], 0, last)
        shift = d.frozen_error[a] - np.where((since_end[mask] > 0)[:, None], d.frozen_error[e], 0.0)
        self.x[rows, : self.n - 1] += theta_w[mask][:, None] * shift[:, : self.n - 1]

    def start_at(self, measured_c: np.ndarray, cover_c: np.ndarray) -> None:
        """Start from the first readings: the measured node, and the cover (for the pipe
        model the cover is not measured: ``cover_c`` is the best guess of it)."""
        n = self.n
        ok = np.isfinite(measured_c)
        self.x[ok, 0] = measured_c[ok]
        if n == 3:
            guess = np.where(np.isfinite(cover_c), cover_c, measured_c)
            self.x[ok, 1] = guess[ok]

    def take_over(self, mask: np.ndarray, other: "KalmanBank") -> None:
        """Restart the temperatures of the patches in ``mask`` from ``other``'s (same model),
        keeping q: for a filter that has lost the plant."""
        n = self.n
        self.x[mask, : n - 1] = other.x[mask, : n - 1]
        self.P[mask, : n - 1, :] = 0.0
        self.P[mask, :, : n - 1] = 0.0
        self.P[mask, : n - 1, : n - 1] = other.P[mask, : n - 1, : n - 1]
        self.P[mask, n - 1, n - 1] = np.maximum(self.P[mask, n - 1, n - 1], other.P[mask, n - 1, n - 1])

    def _models(self, heating: bool, coupling: np.ndarray | None) -> "PatchModels":
        """Per patch: the models at this tick's water couplings (:class:`PatchModels`). Kept
        while the couplings do not change (they change only when the pump or a valve switches)."""
        count = len(self.x)
        last = self._per_patch
        uncoupled = self.model != "pipe" or coupling is None
        if last is not None and last[0] == heating and (
                last[1] is None if uncoupled else np.array_equal(last[1], coupling)):
            return last[2]
        key = None if uncoupled else np.array(coupling, dtype=float)
        if uncoupled:
            coupling = np.zeros(count)
        keys, inverse = np.unique(np.round(coupling, 6), return_inverse=True)
        models = [self.discrete(heating, float(m)) for m in keys]
        got = PatchModels.of(models, inverse, self.n, self.Qd, self.R)
        self._per_patch = (heating, key, got)
        return got

    def step(self, feed_c: np.ndarray, ambient_c: float, measured_c: np.ndarray, heating: bool,
             coupling: np.ndarray | None = None, extra_q_w: np.ndarray | None = None,
             frozen: np.ndarray | None = None, steady: bool = False) -> None:
        """Predict over one tick and correct with ``measured_c`` (NaN: predict only).

        ``extra_q_w`` is heat known to enter each cover besides q (W); where ``frozen``, q
        is not corrected. ``steady``: use the steady-state gain (so a step leaves exactly
        the signature computed for it) and leave the covariance as it is. Leaves the
        normalised innovation in :attr:`innovation`.
        """
        count, n = self.x.shape
        models = self._models(heating, coupling)
        # the state and the inputs side by side: one batched product predicts every patch
        xu = np.empty((count, n + 2))
        xu[:, :n] = self.x
        # the feed over the tick: the mean of its readings at both ends (a valve opening
        # changes the water within a tick; holding one end's value would read as heat)
        feed = np.array(feed_c, dtype=float)
        last = self._last_feed
        mean = 0.5 * (feed + last)
        if not math.isfinite(np.add.reduce(mean)):  # no reading at the start: the one at the end
            mean = np.where(np.isfinite(last), mean, feed)
        xu[:, n] = mean
        xu[:, n + 1] = ambient_c
        self._last_feed = feed
        x = np.matmul(models.transition, xu[:, :, None])[:, :, 0]
        if extra_q_w is not None:
            x[:, : n - 1] += models.phi[:, : n - 1, n - 1] * extra_q_w[:, None]
        innovation = measured_c - x[:, 0]
        # every reading there and every prediction finite (a NaN anywhere in a row's state or
        # inputs makes its whole prediction NaN): most ticks, and nothing to mask
        clean = math.isfinite(np.add.reduce(innovation))
        ok = None if clean else np.isfinite(innovation)
        if ok is not None:
            innovation = np.where(ok, innovation, 0.0)
        if steady:
            P = self.P
            k = models.gains if ok is None else np.where(ok[:, None], models.gains, 0.0)
        else:
            P = np.matmul(models.kron, self.P.reshape(count, n * n, 1)).reshape(count, n, n) + models.process_noise
            if frozen is not None and any_set(frozen):  # a frozen q neither learns nor wanders
                P[frozen, n - 1, n - 1] -= self.Qd[n - 1, n - 1]
            s = P[:, 0, 0] + self.R
            k = P[:, :, 0] / s[:, None]
            if ok is not None:
                k = np.where(ok[:, None], k, 0.0)
        if frozen is not None and any_set(frozen):
            if k is models.gains:
                k = k.copy()
            k[frozen, n - 1] = 0.0
        x += k * innovation[:, None]
        if not steady:
            optimal = P - k[:, :, None] * P[:, None, 0, :]
            if frozen is not None and any_set(frozen):  # a gain that is not the optimal one: Joseph form
                # (I - k h') P (I - k h')' + R k k' with h = e0, written out: P - k P0' - P0 k' + (P00 + R) k k'
                kf, pf = k[frozen], P[frozen]
                p0 = pf[:, :, 0]
                outer = kf[:, :, None] * p0[:, None, :]
                optimal[frozen] = (pf - outer - np.swapaxes(outer, 1, 2)
                                   + (pf[:, 0, 0] + self.R)[:, None, None] * kf[:, :, None] * kf[:, None, :])
            P = optimal
        # no feed reading: hold the estimate rather than carry NaN (the sum of the states is
        # finite exactly when every one is: one reduction instead of a mask and another)
        if not clean and not math.isfinite(np.add.reduce(x, None)):
            stale = ~np.isfinite(x).all(axis=1)
            x[stale] = self.x[stale]
            P[stale] = self.P[stale]
        self.x, self.P = x, P
        self.innovation = innovation / (models.innovation_std if steady else np.sqrt(s))


@dataclass(frozen=True)
class PatchModels:
    """Per patch, its model at the couplings of this tick: ``transition`` [phi | gamma]
    (patches x n x n + 2), ``phi``, the steady-state gain and the std of the steady-state
    innovation, kron(phi, phi) (phi P phi' on the flattened P, one small product
    instead of two batched ones), and the noise the prediction adds to P."""

    transition: np.ndarray
    phi: np.ndarray
    gains: np.ndarray
    innovation_std: np.ndarray
    kron: np.ndarray
    process_noise: np.ndarray

    @staticmethod
    def of(models: list[Discrete], inverse: np.ndarray, n: int, qd: np.ndarray, r: float) -> "PatchModels":
        """The models of each patch: ``models[inverse[patch]]``, for a bank whose process noise
        is ``qd`` and whose readings' variance is ``r``."""
        transition = np.stack([np.concatenate([d.phi, d.gamma], axis=1) for d in models])[inverse]
        # the feed reading's noise enters like process noise (the mean of two readings: r / 2)
        feed_gain = transition[:, :, n]
        return PatchModels(transition, np.ascontiguousarray(transition[:, :, :n]),
                           np.stack([d.gain[:, 0] for d in models])[inverse],
                           np.sqrt(np.array([d.innovation_var for d in models])[inverse]),
                           np.stack([np.kron(d.phi, d.phi) for d in models])[inverse],
                           qd + 0.5 * r * feed_gain[:, :, None] * feed_gain[:, None, :])
