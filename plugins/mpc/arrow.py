"""A primal-dual interior-point solver for the shared loop's QP, by its structure.

The loop's QP (:class:`.qp.LoopProblem`) is an arrow: the Peltier trajectory ``T`` (one
value per block) is shared, and every branch's drive ``v_b`` and shortfall ``e_b`` touch
only ``T`` (through the supply ``S = S_free + Mt T``) and themselves. This solver keeps
that shape through every Newton step, in the reduced variables ``T``, ``u_b = s v_b``
(``s`` +1 heating, -1 cooling) and ``e_b`` for the branches whose valve may open:

- per branch, the rows ``-u <= 0``, ``u - e - s Mt T <= s (S_free - ref)``, ``-e <= 0``;
  ``e`` enters its own block diagonally and is eliminated first, then ``u`` through the
  inverse of its ``nb x nb`` block, all branches at once (batched);
- the hub, ``nb x nb``: the moves, the Peltier's range and rate, and what every branch's
  elimination leaves on ``T``.

A step costs one batched inversion of the branches' blocks (Gauss-Jordan, every branch at
once) and one ``nb x nb`` Cholesky, so time grows linearly in branches with a small
constant, and nothing depends on a sparse factorisation's ordering. Mehrotra's
predictor-corrector, one step length for primal and dual, started from the last period's
optimum where there is one (:meth:`ArrowIPM.solve`). The result is returned in :class:`.qp.LoopQP`'s variables and rows, so the
controller decodes it, and reads which branches strained a failed solve, as it does any
backend's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from .qp import LoopProblem, LoopQP, Solution

#: Below this many branches LAPACK's inverse, one matrix after the other, is quicker than
#: the batched elimination (whose cost is numpy's per-call overhead there); above it the
#: elimination is (measured on a 2-core machine, 10 x 10 blocks: 9 against 120 us at one
#: branch, 240 against 280 at 100, 1140 against 800 at 500).
LAPACK_BELOW_BRANCHES = 128


def spd_inverses(K: np.ndarray) -> np.ndarray:
    """The inverses of symmetric positive definite matrices stacked on the last axis,
    ``(n, n, B)``: LAPACK's for few of them (:data:`LAPACK_BELOW_BRANCHES`), else (or
    where LAPACK finds one singular or gives a non-finite entry) :func:`spd_inverses_batched`."""
    if K.shape[2] < LAPACK_BELOW_BRANCHES:
        try:
            X = np.ascontiguousarray(np.linalg.inv(K.transpose(2, 0, 1)).transpose(1, 2, 0))
        except np.linalg.LinAlgError:
            return spd_inverses_batched(K)
        if math.isfinite(np.add.reduce(X, axis=None)):
            return X
    return spd_inverses_batched(K)


def spd_inverses_batched(K: np.ndarray) -> np.ndarray:
    """The inverses of symmetric positive definite matrices stacked on the last axis,
    ``(n, n, B)``, by Gauss-Jordan elimination of all of them at once (no pivoting is
    needed: every pivot of a positive definite matrix is positive). A pivot that rounding
    has taken below ``1e-13`` of its own diagonal entry is raised to that (dynamic
    regularisation: the Newton step is then a little inexact, which the next step's
    residuals correct)."""
    X = K.copy()
    for k in range(K.shape[0]):
        pivot = X[k, k]
        floor = 1e-13 * K[k, k]
        inv_pivot = 1.0 / np.where(pivot > floor, pivot, floor)
        col = X[:, k].copy()
        row = X[k] * inv_pivot
        X -= col[:, None, :] * row[None, :, :]
        X[k] = row
        X[:, k] = -col * inv_pivot
        X[k, k] = inv_pivot
    return X


def regularised_cholesky(matrix: np.ndarray) -> np.ndarray:
    """The lower Cholesky factor of a symmetric positive definite ``matrix``; where rounding
    has cost it its definiteness (row weights near the end of a solve span 30 orders of
    magnitude), of ``matrix + delta I`` with the smallest ``delta`` (relative to its largest
    diagonal entry: 1e-14, 1e-11, 1e-8) that has one. The Newton step it gives is then a
    little inexact, which the next step's residuals correct. Raises
    ``numpy.linalg.LinAlgError`` if none does."""
    scale = float(np.abs(np.diag(matrix)).max())
    for relative in (0.0, 1e-14, 1e-11, 1e-8):
        try:
            return np.linalg.cholesky(matrix + (relative * scale) * np.eye(len(matrix)) if relative else matrix)
        except np.linalg.LinAlgError:
            continue
    raise np.linalg.LinAlgError("the hub's matrix is not positive definite")


class _Reduced:
    """One period's problem in the reduced variables (see module docstring).

    Branch quantities are stored with the branch last (``u``, ``e``: ``(nb, Ba)``, blocks
    ``(nb, nb, Ba)``), so that every operation runs over all branches at once. Rows,
    flattened in this order: per branch ``-u <= 0``, ``u - e - s Mt T <= h``, ``-e <= 0``
    (each ``(nb, Ba)``), then the hub's ``T <= max``, ``-T <= -min``,
    ``D T <= gaps + first``, ``-D T <= gaps - first`` (each ``nb``)."""

    def __init__(self, qp: LoopQP, p: LoopProblem) -> None:
        n, lengths, reg = qp.nb, qp.lengths.astype(float), p.regularisation
        self.n, self.sign, self.reg = n, (1.0 if p.heating else -1.0), reg
        self.Mt = qp.tank_rows
        mu = np.asarray(p.throttle, dtype=float)
        self.active = np.flatnonzero(np.asarray(p.active, dtype=bool))
        a, s, Ba = self.active, self.sign, len(self.active)
        self.Ba = Ba
        self.split = 3 * Ba * n  # where the hub's rows start
        self.m = self.split + 4 * n
        s0 = np.asarray(p.tank_free, dtype=float)
        # hub: moves and every branch's throttle on the supply, through S = s0 + Mt T
        self.D = d = np.eye(n) - np.eye(n, k=-1)  # T_0 - prev, T_1 - T_0, ...
        p_ss = 2.0 * float(mu.sum()) * lengths + reg
        pulled = (2.0 * mu * np.asarray(p.pull, dtype=float))[:, None] * lengths[None, :]
        q_s = -pulled.sum(axis=0)
        self.H_T = 2.0 * p.move_weight * d.T @ d + reg * np.eye(n) + self.Mt.T @ (p_ss[:, None] * self.Mt)
        q_t = np.zeros(n)
        q_t[0] = -2.0 * p.move_weight * p.previous_setpoint_c
        self.g_T = q_t + self.Mt.T @ (p_ss * s0 + q_s)
        # branches whose valve may open, branch last
        self.H_u = np.ascontiguousarray(2.0 * np.transpose(p.branch_blocks[a], (1, 2, 0)))
        self.diag = np.arange(n)
        self.c = -2.0 * lengths[:, None] * mu[a][None, :]  # S-v coupling, diagonal per branch
        self.H_u[self.diag, self.diag, :] += reg - self.c
        self.g_u = s * (p.branch_linear[a].T + pulled[a].T + self.c * s0[:, None])
        self.g_e = lengths[:, None] * np.asarray(p.soft, dtype=float)[a][None, :]
        self.h = np.zeros(self.m)
        self.h[Ba * n: 2 * Ba * n] = (s * (s0[:, None] - np.asarray(p.reference, dtype=float)[a][None, :])).ravel()
        gaps = qp.rate_gaps(p.rate_c_s)
        first = np.zeros(n)
        first[0] = p.previous_setpoint_c
        self.h[self.split:] = np.concatenate([np.full(n, p.max_c), np.full(n, -p.min_c), gaps + first, gaps - first])
        self.s0 = s0
        self.h_scale = 1.0 + float(np.abs(self.h).max())
        # per group of variables: the shortfalls' penalty (~1e6) must not set the tracking's tolerance
        self.g_scales = tuple(1.0 + (float(np.abs(g).max()) if g.size else 0.0) for g in (self.g_T, self.g_u, self.g_e))

    # --- the operators ----------------------------------------------------------------

    def branch(self, flat: np.ndarray) -> np.ndarray:
        """The branch rows of a flat row vector, ``(3, nb, Ba)`` (a view)."""
        return flat[: self.split].reshape(3, self.n, self.Ba)

    def hub(self, flat: np.ndarray) -> np.ndarray:
        """The hub rows of a flat row vector, ``(4, nb)`` (a view)."""
        return flat[self.split:].reshape(4, self.n)

    def G(self, T: np.ndarray, u: np.ndarray, e: np.ndarray) -> np.ndarray:
        """The rows' left-hand sides, flat."""
        out = np.empty(self.m)
        b, h = self.branch(out), self.hub(out)
        np.negative(u, out=b[0])
        np.subtract(u, e, out=b[1])
        b[1] -= self.sign * (self.Mt @ T)[:, None]
        np.negative(e, out=b[2])
        h[0] = T
        h[1] = -T
        h[2] = self.D @ T
        h[3] = -h[2]
        return out

    def GT(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``G' y`` in (T, u, e)."""
        b, h = self.branch(y), self.hub(y)
        t = h[0] - h[1] + self.D.T @ (h[2] - h[3]) - self.sign * (self.Mt.T @ b[1].sum(axis=1))
        return t, b[1] - b[0], -b[1] - b[2]

    @staticmethod
    def times(blocks: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Every branch's block times its vector: ``(nb, nb, Ba) x (nb, Ba)``."""
        return np.einsum("ijb,jb->ib", blocks, x)  # (twice as quick as the broadcast product and sum)

    def hessian_times(self, T: np.ndarray, u: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``H x`` in (T, u, e)."""
        t = self.H_T @ T + self.sign * (self.Mt.T @ (self.c * u).sum(axis=1))
        hu = self.times(self.H_u, u) + self.sign * self.c * (self.Mt @ T)[:, None]
        return t, hu, self.reg * e

    def objective(self, T: np.ndarray, u: np.ndarray, e: np.ndarray,
                  hx: tuple[np.ndarray, np.ndarray, np.ndarray]) -> float:
        """``1/2 x'Hx + g'x`` (constants left out), given ``hx`` = :meth:`hessian_times` of x."""
        ht, hu, he = hx
        return float(0.5 * (T @ ht + np.sum(u * hu) + np.sum(e * he)) + self.g_T @ T + np.sum(self.g_u * u)
                     + np.sum(self.g_e * e))

    # --- the Newton system -------------------------------------------------------------

    def factorise(self, w: np.ndarray) -> "_Factors":
        """Eliminate ``e`` then ``u`` of every branch, for row weights ``w = z / s`` (flat)."""
        w1, w2, w3 = self.branch(w)
        wh = self.hub(w)
        d_e = self.reg + w2 + w3
        ratio = w2 / d_e
        kept = w2 * (1.0 - ratio)  # what a branch's supply row leaves once its shortfall is eliminated
        K = self.H_u.copy()
        K[self.diag, self.diag, :] += w1 + kept
        f = self.c - kept
        k_inv = spd_inverses(K)
        coupling = np.diag(kept.sum(axis=1)) - np.einsum("ib,ijb,jb->ij", f, k_inv, f)  # sum_b F_b K_b^-1 F_b
        hub = self.H_T + np.diag(wh[0] + wh[1]) + self.D.T @ ((wh[2] + wh[3])[:, None] * self.D) \
            + self.Mt.T @ coupling @ self.Mt
        return _Factors(d_e, ratio, f, k_inv, regularised_cholesky(hub))

    def solve(self, fac: "_Factors", r_t: np.ndarray, r_u: np.ndarray,
              r_e: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(dT, du, de)`` with ``M (dT, du, de) = (r_t, r_u, r_e)``, by the factors."""
        s = self.sign
        ratio_re = fac.ratio * r_e
        k_ru = self.times(fac.k_inv, r_u + ratio_re)
        dT = scipy.linalg.cho_solve((fac.hub_chol, True), r_t - s * (self.Mt.T @ (ratio_re + fac.f * k_ru).sum(axis=1)),
                                   check_finite=False)
        mt_dt = s * (self.Mt @ dT)[:, None]
        du = k_ru - self.times(fac.k_inv, fac.f * mt_dt)
        de = r_e / fac.d_e + fac.ratio * (du - mt_dt)
        return dT, du, de


@dataclass
class _Factors:
    d_e: np.ndarray
    ratio: np.ndarray
    f: np.ndarray
    k_inv: np.ndarray
    hub_chol: np.ndarray


@dataclass
class _Iterate:
    """Primal ``T`` (nb), ``u``, ``e`` (nb, Ba); slacks ``s`` and multipliers ``z`` of the
    rows, flat (see :class:`_Reduced`)."""

    T: np.ndarray
    u: np.ndarray
    e: np.ndarray
    s: np.ndarray
    z: np.ndarray


class ArrowIPM:
    """The structured interior-point solver (see module docstring), one per controller.

    ``settings``: ``max_iter``, ``tol_feas`` and ``tol_gap`` (relative; :attr:`TOLERANCE`),
    ``warm_iter`` (steps a warm start may take before the solve starts again cold)."""

    #: Relative residual and duality gap a solve stops at. What is applied is the first
    #: move, sent at 0.01 degC and a valve duty a tick of the period resolves (0.1 at 1 s):
    #: at 1e-6 it is within 4e-4 degC and 2e-5 in duty of the solve to 1e-8 (clarabel's
    #: default), closed loop over 100 branches, in 6 steps a period where that takes 10.
    TOLERANCE = 1e-6

    #: How far inside its bound a warm start puts every slack and multiplier: close enough
    #: that the previous period's optimum is still near, far enough to leave room to move.
    WARM_MARGIN = 1e-3
    #: The relative residual a solve that rounding stalls is still accepted at (clarabel's
    #: reduced tolerance for feasibility is 1e-4).
    REDUCED_TOL = 1e-5

    def __init__(self, qp: LoopQP, settings: dict[str, Any]) -> None:
        self.qp = qp
        self.max_iter = int(settings.get("max_iter", 50))
        self.tol_feas = float(settings.get("tol_feas", self.TOLERANCE))
        self.tol_gap = float(settings.get("tol_gap", self.TOLERANCE))
        self.warm_iter = int(settings.get("warm_iter", 35))
        self._last: tuple[float, np.ndarray, _Iterate] | None = None  # sign, active branches, optimum
        self.shift = self.shift_matrix(qp.lengths)

    @staticmethod
    def shift_matrix(lengths: np.ndarray) -> np.ndarray:
        """Block means of a move-blocked trajectory one period later (the last block held)."""
        n = len(lengths)
        out = np.eye(n) * (1.0 - 1.0 / lengths)[:, None]
        out[np.arange(n - 1), np.arange(1, n)] = 1.0 / lengths[:-1]
        out[-1, -1] = 1.0
        return out

    def prepare(self) -> None:
        """Nothing to import or build ahead."""

    def reset(self) -> None:
        """Forget the last optimum: the next solve starts cold."""
        self._last = None

    def solve(self, problem: LoopProblem) -> Solution:
        """The optimum of ``problem`` in :class:`.qp.LoopQP`'s variables, with the rows'
        multipliers in its row order (of the last iterate, if the solve failed).

        It starts from the last period's optimum where there is one for the same mode (the
        problem moves little from one period to the next: about half the steps of a cold
        start); if that does not converge within ``warm_iter`` steps, it starts again cold."""
        red = _Reduced(self.qp, problem)
        iterations = 0
        try:
            warm = self._warm_start(red)
            status = "not started"
            if warm is not None:
                x, status, iterations = self._iterate(red, warm, self.warm_iter)
            if status not in ("Solved", "AlmostSolved"):
                x, status, cold = self._iterate(red, self._cold_start(red), self.max_iter)
                iterations += cold
        except np.linalg.LinAlgError as exc:
            self._last = None
            return Solution(None, f"NumericalError ({exc})", iterations)
        ok = status in ("Solved", "AlmostSolved")
        self._last = (red.sign, red.active, x) if ok else None
        z = self._full(red, x) if ok else None
        return Solution(z, status, iterations, self._duals(red, x))

    def _cold_start(self, red: _Reduced) -> _Iterate:
        """Least squares (every row weight 1), then Mehrotra's shift of slacks and multipliers."""
        fac = red.factorise(np.ones(red.m))
        gt, gu, ge = red.GT(red.h)
        T, u, e = red.solve(fac, gt - red.g_T, gu - red.g_u, ge - red.g_e)
        slack = red.h - red.G(T, u, e)
        z = -slack
        slack = slack + max(0.0, -1.5 * float(slack.min()))
        z = z + max(0.0, -1.5 * float(z.min()))
        product = float(slack @ z)
        slack = np.maximum(slack + 0.5 * product / max(float(z.sum()), 1e-300), 1e-8)
        z = np.maximum(z + 0.5 * product / max(float(slack.sum()), 1e-300), 1e-8)
        return _Iterate(T, u, e, slack, z)

    def _warm_start(self, red: _Reduced) -> _Iterate | None:
        """The last optimum one period on (:meth:`shift_matrix`), its slacks recomputed for
        this problem, everything at least ``WARM_MARGIN`` inside its bound. A branch that
        was closed starts halfway between no drive and its supply's whole difference, with
        no shortfall, centred as the rest (its shortfall's multiplier: the penalty)."""
        if self._last is None or self._last[0] != red.sign:
            return None
        _, was_active, last = self._last
        n, Ba, margin = red.n, red.Ba, self.WARM_MARGIN
        T = self.shift @ last.T
        u, e = np.zeros((n, Ba)), np.zeros((n, Ba))
        z = np.empty(red.m)
        zb = red.branch(z)
        known = np.zeros(Ba, dtype=bool)
        if len(was_active) and Ba:
            position = np.minimum(np.searchsorted(was_active, red.active), len(was_active) - 1)
            known = was_active[position] == red.active
            u[:, known], e[:, known] = self.shift @ last.u[:, position[known]], self.shift @ last.e[:, position[known]]
            zb[:, :, known] = last.z[: 3 * len(was_active) * n].reshape(3, n, len(was_active))[:, :, position[known]]
        red.hub(z)[:] = last.z[-4 * n:].reshape(4, n)
        new = ~known
        if new.any():
            self._open(red, T, new, u, zb)
        slack = np.maximum(red.h - red.G(T, u, e), 1e-12)
        z = np.maximum(z, 1e-12)
        # every pair at least `margin` from complementarity: the smaller of the two raised
        short = slack * z < margin
        raise_slack = short & (z >= slack)
        slack[raise_slack] = margin / z[raise_slack]
        raise_z = short & ~raise_slack
        z[raise_z] = margin / slack[raise_z]
        return _Iterate(T, u, e, slack, z)

    @staticmethod
    def _open(red: _Reduced, T: np.ndarray, new: np.ndarray, u: np.ndarray, zb: np.ndarray) -> None:
        """Start the newly opened branches halfway between no drive and the supply's whole
        difference at ``T``, with the multipliers of their bounds from their cost's gradient
        there (in place). (Their own optimum with ``T`` held, clipped to that range, sits on
        a bound in most blocks: from there a solve took 10 to 13 steps, from halfway 5 or 6.)"""
        mt_t = red.sign * (red.Mt @ T)[:, None]
        room = np.maximum(red.branch(red.h)[1][:, new] + mt_t, 0.0)
        drive = 0.5 * room
        grad = _Reduced.times(red.H_u[:, :, new], drive) + red.g_u[:, new] + red.c[:, new] * mt_t
        u[:, new] = drive
        # (set wherever the gradient points, not only where a bound holds the drive: the
        # larger products keep the start central enough for long first steps)
        zb[0][:, new] = np.maximum(grad, 0.0)
        zb[1][:, new] = np.maximum(-grad, 0.0)
        zb[2][:, new] = red.g_e[:, new]  # a zero shortfall carries its whole penalty

    def _iterate(self, red: _Reduced, x: _Iterate, max_iter: int) -> tuple[_Iterate, str, int]:
        """Mehrotra's predictor-corrector from ``x``: the last iterate, its status
        (``Solved``; ``AlmostSolved`` when rounding stalls it within :attr:`REDUCED_TOL`;
        else ``MaxIterations``, ``Stalled`` or ``NumericalError``) and the steps taken."""
        stalled = 0
        worst = np.inf
        for iteration in range(1, max_iter + 1):
            rp = red.G(x.T, x.u, x.e) + x.s - red.h
            hx = ht, hu, he = red.hessian_times(x.T, x.u, x.e)
            gt, gu, ge = red.GT(x.z)
            rd = (ht + red.g_T + gt, hu + red.g_u + gu, he + red.g_e + ge)
            gap = float(x.s @ x.z)
            feasibility = max(float(np.abs(rp).max()) / red.h_scale,
                              max(float(np.abs(r).max()) / scale for r, scale in zip(rd, red.g_scales) if r.size))
            gap_rel = gap / max(1.0, abs(red.objective(x.T, x.u, x.e, hx)))
            if feasibility <= self.tol_feas and gap_rel <= self.tol_gap:
                return x, "Solved", iteration - 1
            # complementarity done, feasibility no longer improving: rounding has the last word
            stalled = stalled + 1 if gap_rel <= self.tol_gap and feasibility > 0.9 * worst else 0
            worst = min(worst, feasibility)
            if stalled >= 2:
                return x, ("AlmostSolved" if feasibility <= self.REDUCED_TOL else "Stalled"), iteration - 1
            w = x.z / x.s
            fac = red.factorise(w)


            def direction(rc: np.ndarray) -> tuple[np.ndarray, ...]:
                rc_s = rc / x.s
                gt, gu, ge = red.GT(w * rp + rc_s)
                dT, du, de = red.solve(fac, -(rd[0] + gt), -(rd[1] + gu), -(rd[2] + ge))
                dz = w * (red.G(dT, du, de) + rp) + rc_s
                return dT, du, de, (rc - x.s * dz) / x.z, dz

            sz = x.s * x.z
            aff = direction(-sz)
            alpha = self._max_step(x, aff[3], aff[4], 1.0)
            gap_aff = float((x.s + alpha * aff[3]) @ (x.z + alpha * aff[4]))
            sigma = (gap_aff / gap) ** 3 if gap > 0 else 0.0
            comb = direction(sigma * gap / red.m - sz - aff[3] * aff[4])
            alpha = min(1.0, 0.99 * self._max_step(x, comb[3], comb[4], np.inf))
            x = _Iterate(x.T + alpha * comb[0], x.u + alpha * comb[1], x.e + alpha * comb[2],
                         x.s + alpha * comb[3], x.z + alpha * comb[4])
            if not np.isfinite(x.T).all():
                return x, "NumericalError", iteration
        return x, "MaxIterations", max_iter

    @staticmethod
    def _max_step(x: _Iterate, ds: np.ndarray, dz: np.ndarray, cap: float) -> float:
        """The longest step (at most ``cap``) that keeps every slack and multiplier non-negative."""
        step = cap
        for values, changes in ((x.s, ds), (x.z, dz)):
            with np.errstate(divide="ignore", invalid="ignore"):  # a change of 0 is not falling: where() drops it
                room = np.where(changes < 0, values / -changes, np.inf)
            step = min(step, float(np.minimum.reduce(room)))
        return step

    def _full(self, red: _Reduced, x: _Iterate) -> np.ndarray:
        """``z = [T, S, v_0.., e_0..]`` of :class:`.qp.LoopQP` (closed branches: 0)."""
        qp, n = self.qp, red.n
        z = np.zeros(qp.n)
        z[:n] = x.T
        z[n: 2 * n] = red.s0 + red.Mt @ x.T
        drives = np.zeros((qp.branches, n))
        shortfalls = np.zeros((qp.branches, n))
        drives[red.active] = red.sign * x.u.T
        shortfalls[red.active] = x.e.T
        z[qp.drives] = drives.ravel()
        z[qp.shortfalls] = shortfalls.ravel()
        return z

    def _duals(self, red: _Reduced, x: _Iterate) -> np.ndarray:
        """The multipliers in :class:`.qp.LoopQP`'s row order (its equalities: 0)."""
        qp, n, B = self.qp, red.n, self.qp.branches
        zb = red.branch(x.z)
        out = np.zeros(qp.m)
        bounds = np.zeros((B, 2, n))
        bounds[red.active, 0] = zb[0].T
        bounds[red.active, 1] = zb[1].T
        out[n: n + 2 * n * B] = bounds.ravel()
        short = np.zeros((B, n))
        short[red.active] = zb[2].T
        out[n + 2 * n * B: n + 3 * n * B] = short.ravel()
        out[n + 3 * n * B:] = red.hub(x.z).ravel()
        return out
