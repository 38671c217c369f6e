"""The shared-loop QP: one Peltier trajectory and one drive per branch, move-blocked.

Variables ``z = [T (nb), v_0 (nb), ..., v_{B-1} (nb)]``: ``T`` the Peltier setpoint per
block (degC), ``v_b`` branch b's drive, the valve duty times the supply-to-ambient
difference, which keeps the problem convex: when heating ``0 <= v_b <= T - T_amb``,
when cooling ``T - T_amb <= v_b <= 0``, linear in ``T`` (DESIGN.md section 3).

Each patch is condensed: its predicted temperatures are an affine function of its
branch's drive, so its tracking cost adds a dense ``nb x nb`` block to its branch. With
the couplings to ``T`` the Hessian is an arrow, which factorises in time linear in the
number of branches. The sparsity pattern is built once; each period only values change,
so a persistent clarabel solver is updated in place (``presolve_enable = False``); the
qpsolvers path builds the same problem for any backend (and is the tests' oracle).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp


@dataclass
class Solution:
    """A solve's outcome: the optimal ``z`` (None when it failed), status text and iterations."""

    z: np.ndarray | None
    status: str
    iterations: int


class LoopQP:
    """The structure and values of one loop's QP (see module docstring)."""

    def __init__(self, lengths: np.ndarray, branches: int, ts: float) -> None:
        self.lengths = np.asarray(lengths, dtype=int)
        self.nb = nb = len(lengths)
        self.branches = branches
        self.ts = ts
        self.n = nb * (1 + branches)
        self._p_rows, self._p_cols = self._p_pattern()
        self._a_rows, self._a_cols = self._a_pattern()
        self.m = int(self._a_rows.max()) + 1
        self._p_order, self.P_triu_shape = self._csc_order(self._p_rows, self._p_cols, (self.n, self.n))
        self._a_order, _ = self._csc_order(self._a_rows, self._a_cols, (self.m, self.n))

    # --- patterns ------------------------------------------------------------------

    def v_slice(self, b: int) -> slice:
        return slice(self.nb * (1 + b), self.nb * (2 + b))

    def _p_pattern(self) -> tuple[np.ndarray, np.ndarray]:
        nb, rows, cols = self.nb, [], []
        i = np.arange(nb)
        rows += [i, i[:-1]]  # T-T: diagonal and first super-diagonal (upper triangle only)
        cols += [i, i[1:]]
        for b in range(self.branches):
            off = nb * (1 + b)
            rows.append(i)  # T-v_b coupling (T rows come first: upper triangle)
            cols.append(off + i)
            r, c = np.triu_indices(nb)
            rows.append(off + r)
            cols.append(off + c)
        return np.concatenate(rows), np.concatenate(cols)

    def _a_pattern(self) -> tuple[np.ndarray, np.ndarray]:
        nb, rows, cols = self.nb, [], []
        i = np.arange(nb)
        r = 0
        for b in range(self.branches):
            off = nb * (1 + b)
            rows.append(r + i)  # -s v <= 0
            cols.append(off + i)
            rows += [r + nb + i, r + nb + i]  # s v - s T <= -s amb
            cols += [off + i, i]
            r += 2 * nb
        rows += [r + i, r + nb + i]  # T <= max, -T <= -min
        cols += [i, i]
        r += 2 * nb
        rows += [r + i, r + nb + i]  # rate: T_i - T_{i-1} <= rate gap, and the negative
        cols += [i, i]
        rows += [r + i[1:], r + nb + i[1:]]
        cols += [i[:-1], i[:-1]]
        return np.concatenate(rows), np.concatenate(cols)

    @staticmethod
    def _csc_order(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]) -> tuple[sp.csc_matrix, tuple]:
        """A CSC matrix whose ``data`` holds the COO index of each entry (to reorder values)."""
        m = sp.coo_matrix((np.arange(len(rows), dtype=float) + 1.0, (rows, cols)), shape=shape).tocsc()
        m.sort_indices()
        order = m.copy()
        order.data = (order.data - 1.0).astype(int)
        return order, shape

    def _csc(self, order: sp.csc_matrix, values: np.ndarray) -> sp.csc_matrix:
        out = order.copy().astype(float)
        out.data = values[order.data.astype(int)]
        return out

    # --- values --------------------------------------------------------------------

    def hessian(self, branch_blocks: np.ndarray, move_weight: float, throttle_weight: float,
                regularisation: float = 1e-8) -> sp.csc_matrix:
        """Upper triangle of P from each branch's tracking block ``(B, nb, nb)`` and the weights."""
        nb, lengths = self.nb, self.lengths.astype(float)
        lam, mu = move_weight, throttle_weight
        d_diag = np.full(nb, 2.0)
        d_diag[-1] = 1.0  # D'D of the first differences T_0 - T_prev, T_1 - T_0, ...
        d_off = np.full(nb - 1, -1.0)
        tt_diag = 2 * lam * d_diag + 2 * mu * self.branches * lengths + regularisation
        values = [tt_diag, 2 * lam * d_off]
        r, c = np.triu_indices(nb)
        for b in range(self.branches):
            values.append(-2 * mu * lengths)
            block = 2 * branch_blocks[b] + np.diag(2 * mu * lengths + regularisation)
            values.append(block[r, c])
        return self._csc(self._p_order, np.concatenate(values))

    def gradient(self, branch_linear: np.ndarray, move_weight: float, throttle_weight: float,
                 ambient_c: float, previous_setpoint_c: float) -> np.ndarray:
        """q from each branch's tracking gradient ``(B, nb)`` (already times 2), moves and throttle."""
        lengths = self.lengths.astype(float)
        q = np.zeros(self.n)
        q[: self.nb] = -2 * throttle_weight * self.branches * lengths * ambient_c
        q[0] += -2 * move_weight * previous_setpoint_c
        for b in range(self.branches):
            q[self.v_slice(b)] = branch_linear[b] + 2 * throttle_weight * lengths * ambient_c
        return q

    def constraints(self, heating: bool, ambient_c: float, min_c: float, max_c: float, rate_c_s: float,
                    previous_setpoint_c: float) -> tuple[sp.csc_matrix, np.ndarray]:
        """A and b of ``A z <= b`` for the mode (heating or cooling) and limits."""
        nb, s = self.nb, 1.0 if heating else -1.0
        values = []
        b_parts = []
        for _ in range(self.branches):
            values += [np.full(nb, -s), np.full(nb, s), np.full(nb, -s)]
            b_parts += [np.zeros(nb), np.full(nb, -s * ambient_c)]
        values += [np.ones(nb), -np.ones(nb), np.ones(nb), -np.ones(nb), -np.ones(nb - 1), np.ones(nb - 1)]
        b_parts += [np.full(nb, max_c), np.full(nb, -min_c)]
        gaps = np.concatenate([[1.0], self.lengths[:-1].astype(float)]) * self.ts * rate_c_s
        first = np.zeros(nb)
        first[0] = previous_setpoint_c
        b_parts += [gaps + first, gaps - first]
        return self._csc(self._a_order, np.concatenate(values)), np.concatenate(b_parts)


class InPlaceClarabel:
    """One persistent clarabel solver, built at the first solve, updated in place after."""

    def __init__(self, settings: dict[str, Any]) -> None:
        import clarabel
        self._clarabel = clarabel
        self.settings = clarabel.DefaultSettings()
        self.settings.verbose = False
        self.settings.presolve_enable = False
        self.settings.input_sparse_dropzeros = False
        for key, value in settings.items():
            setattr(self.settings, key, value)
        self.solver: Any = None

    def solve(self, P: sp.csc_matrix, q: np.ndarray, A: sp.csc_matrix, b: np.ndarray) -> Solution:
        if self.solver is None:
            cones = [self._clarabel.NonnegativeConeT(A.shape[0])]
            self.solver = self._clarabel.DefaultSolver(P, q, A, b, cones, self.settings)
        else:
            self.solver.update(P=P.data, q=q, A=A.data, b=b)
        sol = self.solver.solve()
        status = str(sol.status)
        ok = status in ("Solved", "AlmostSolved")
        return Solution(np.array(sol.x) if ok else None, status, int(sol.iterations))


class QpsolversBackend:
    """Any qpsolvers backend (``clarabel``, ``piqp``, ...), a new problem every call."""

    def __init__(self, solver: str, settings: dict[str, Any]) -> None:
        self.solver = solver
        self.settings = settings

    def solve(self, P: sp.csc_matrix, q: np.ndarray, A: sp.csc_matrix, b: np.ndarray) -> Solution:
        import qpsolvers
        full = (P + sp.triu(P, k=1).T).tocsc()
        problem = qpsolvers.Problem(full, q, A, b)
        sol = qpsolvers.solve_problem(problem, solver=self.solver, **self.settings)
        if not sol.found or sol.x is None or not np.all(np.isfinite(sol.x)):
            return Solution(None, "not found", 0)
        return Solution(np.asarray(sol.x), "Solved", 0)


def make_backend(solver: str, in_place: bool, settings: dict[str, Any]) -> Any:
    """The in-place clarabel solver, or a qpsolvers backend by name."""
    if solver == "clarabel" and in_place:
        return InPlaceClarabel(settings)
    return QpsolversBackend(solver, {} if solver != "clarabel" else {k: v for k, v in settings.items()})
