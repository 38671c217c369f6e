"""The shared-loop QP: one Peltier trajectory and one drive per branch, move-blocked.

Variables ``z = [T (nb), S (nb), v_0 (nb), ..., v_{B-1} (nb), e_0 (nb), ..., e_{B-1} (nb)]``:
``T`` the Peltier setpoint per block (degC), ``S`` the supply (tank) temperature per
block, tied to ``T`` by the tank's lag through equality rows, ``v_b`` branch b's drive:
the valve duty times the difference between the supply and the branch's patches, and
``e_b`` how far the plan lets the supply fall short of that branch's patches. Once the
sign is fixed for the horizon the problem is convex: heating ``0 <= v_b <= S - T_branch + e_b``,
cooling ``S - T_branch - e_b <= v_b <= 0`` (docs/explanation/control.md). A branch whose
patches are on the wrong side of the supply for the mode keeps its valve closed this period.

Feasible by construction: the only hard constraints are the actuator's own (the Peltier's
range and rate, a drive in the valve's direction). Whether the supply stays on the right
side of an active branch's patches depends on the plant (a touch can warm a cover past
where the Peltier can take the supply in time), so it is soft: ``e_b >= 0`` with the exact
(linear) penalty ``soft_weight`` per degC and period, large enough that it is zero whenever
it can be. ``z = (previous setpoint held, its supply, no drive, e = the shortfall)`` is
always feasible.

Each patch is condensed: its predicted temperatures are an affine function of its
branch's drive, so its tracking cost adds a dense ``nb x nb`` block to its branch. Every
branch touches the shared ``S`` and ``T`` through diagonal couplings only, so the KKT
system is an arrow, which factorises in time linear in the number of branches.

A period's problem is a :class:`LoopProblem` (its parts). :mod:`.arrow` solves it by its
structure (the default); :class:`LoopQP` assembles it as sparse matrices, with a pattern
built once so that a persistent clarabel solver is updated in place
(``presolve_enable = False``), or handed to any qpsolvers backend (the tests' oracle).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp


@dataclass
class LoopProblem:
    """One period's QP, by its parts (what :class:`LoopQP` assembles, and what a
    structured solver reads directly). Per branch ``b`` (``B`` of them) and block ``i``:

    - ``branch_blocks`` ``(B, nb, nb)``: the tracking cost's quadratic block of the drive
      (the cost is ``v' blocks v + linear' v``), ``branch_linear`` ``(B, nb)`` its linear part;
    - ``throttle`` ``(B,)``: the throttle weight of each branch (0 where it does not count),
      ``pull`` ``(B,)`` where it pulls the supply; ``move_weight`` per degC^2 of setpoint move;
    - ``soft`` ``(B,)``: the shortfall's penalty per degC and period;
    - ``heating``, ``active`` ``(B,)`` (closed valves for the others), ``tank_free`` ``(nb,)``
      the supply with the Peltier at 0 degC, ``reference`` ``(B,)`` each branch's patches,
      the Peltier's range and rate, and the setpoint applied last.
    """

    branch_blocks: np.ndarray
    branch_linear: np.ndarray
    throttle: np.ndarray
    pull: np.ndarray
    move_weight: float
    soft: np.ndarray
    heating: bool
    active: np.ndarray
    tank_free: np.ndarray
    reference: np.ndarray
    min_c: float
    max_c: float
    rate_c_s: float
    previous_setpoint_c: float
    regularisation: float = 1e-8


@dataclass
class Solution:
    """A solve's outcome: the optimal ``z`` (None when it failed), status text, iterations,
    and the constraints' multipliers of the last iterate (None when the backend gives none;
    after a failure they show which rows strained the problem)."""

    z: np.ndarray | None
    status: str
    iterations: int
    duals: np.ndarray | None = None


class LoopQP:
    """The structure and values of one loop's QP (see module docstring).

    Variables ``z = [T (nb), S (nb), v_0 (nb), ..., v_{B-1} (nb), e_0 (nb), ...]``: Peltier
    setpoints, supply (tank) temperatures, branch drives and branch shortfalls (soft
    constraints' slacks) per block. The supply is tied to the
    setpoints by ``nb`` equality rows ``S - Mt T = S_free`` (``tank_rows`` is ``Mt``:
    mean supply over block ``i`` per degC of setpoint in block ``j``), so every branch
    touches one supply entry per block and the KKT system stays an arrow.
    """

    def __init__(self, lengths: np.ndarray, branches: int, ts: float, tank_rows: np.ndarray) -> None:
        self.lengths = np.asarray(lengths, dtype=int)
        self.nb = nb = len(lengths)
        self.branches = branches
        self.ts = ts
        self.n = nb * (2 + 2 * branches)
        self.n_eq = nb
        self.tank_rows = np.where(np.abs(tank_rows) > 1e-9 * np.abs(tank_rows).max(), tank_rows, 0.0)
        self._mt_r, self._mt_c = np.nonzero(self.tank_rows)
        self._p_rows, self._p_cols = self._p_pattern()
        self._a_rows, self._a_cols = self._a_pattern()
        self.m = int(self._a_rows.max()) + 1
        self._p_order = self._csc_order(self._p_rows, self._p_cols, (self.n, self.n))
        self._a_order = self._csc_order(self._a_rows, self._a_cols, (self.m, self.n))

    # --- patterns ------------------------------------------------------------------

    def branch_strain(self, duals: np.ndarray) -> np.ndarray:
        """Per branch, the largest multiplier magnitude on its rows (its drive's bounds and
        its shortfall's); non-finite multipliers count as infinite."""
        nb, B = self.nb, self.branches
        bounds = np.abs(duals[nb: nb + 2 * nb * B]).reshape(B, 2 * nb)
        shortfalls = np.abs(duals[nb + 2 * nb * B: nb + 3 * nb * B]).reshape(B, nb)
        strain = np.maximum(bounds.max(axis=1), shortfalls.max(axis=1))
        bad = ~np.isfinite(bounds).all(axis=1) | ~np.isfinite(shortfalls).all(axis=1)
        return np.where(bad, np.inf, strain)

    @property
    def drives(self) -> slice:
        """Where every branch's drives sit in ``z`` (branch after branch)."""
        return slice(2 * self.nb, self.nb * (2 + self.branches))

    @property
    def shortfalls(self) -> slice:
        """Where every branch's shortfalls sit in ``z`` (branch after branch)."""
        return slice(self.nb * (2 + self.branches), self.n)

    def _p_pattern(self) -> tuple[np.ndarray, np.ndarray]:
        nb = self.nb
        i = np.arange(nb)
        ur, uc = np.triu_indices(nb)
        rows = [i, i[:-1], nb + i]  # T-T: diagonal and super-diagonal (moves); S-S: diagonal
        cols = [i, i[1:], nb + i]
        for b in range(self.branches):
            off = nb * (2 + b)
            rows += [nb + i, off + ur]  # S_i - v_bi, then v_b - v_b (dense upper triangle)
            cols += [off + i, off + uc]
        shortfalls = np.arange(nb * (2 + self.branches), self.n)
        rows.append(shortfalls)  # e - e: diagonal (regularisation only)
        cols.append(shortfalls)
        return np.concatenate(rows), np.concatenate(cols)

    def _a_pattern(self) -> tuple[np.ndarray, np.ndarray]:
        nb = self.nb
        i = np.arange(nb)
        rows = [i, self._mt_r]  # equality rows first: S_i - sum_j Mt[i, j] T_j = S_free_i
        cols = [nb + i, self._mt_c]
        r = nb
        for b in range(self.branches):
            off, e_off = nb * (2 + b), nb * (2 + self.branches + b)
            rows += [r + i, r + nb + i, r + nb + i, r + nb + i]  # -s v <= 0; s v - s S - e <= -s ref
            cols += [off + i, off + i, nb + i, e_off + i]
            r += 2 * nb
        rows.append(r + np.arange(nb * self.branches))  # -e <= 0
        cols.append(np.arange(nb * (2 + self.branches), self.n))
        r += nb * self.branches
        rows += [r + i, r + nb + i]  # T <= max, -T <= -min
        cols += [i, i]
        r += 2 * nb
        rows += [r + i, r + nb + i, r + i[1:], r + nb + i[1:]]  # rate limits
        cols += [i, i, i[:-1], i[:-1]]
        return np.concatenate(rows), np.concatenate(cols)

    @staticmethod
    def _csc_order(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]) -> sp.csc_matrix:
        """A CSC matrix whose ``data`` holds the COO index of each entry (to reorder values)."""
        m = sp.coo_matrix((np.arange(len(rows), dtype=float) + 1.0, (rows, cols)), shape=shape).tocsc()
        m.sort_indices()
        m.data = m.data - 1.0
        return m

    @staticmethod
    def _csc(order: sp.csc_matrix, values: np.ndarray) -> sp.csc_matrix:
        out = order.copy()
        out.data = values[order.data.astype(int)]
        return out

    # --- values --------------------------------------------------------------------

    def matrices(self, problem: LoopProblem) -> tuple[sp.csc_matrix, np.ndarray, sp.csc_matrix, np.ndarray]:
        """``P`` (upper triangle), ``q``, ``A`` and ``b`` of ``problem``: minimise
        ``1/2 z'Pz + q'z`` with the first ``n_eq`` rows of ``A z = b``, the rest ``<=``."""
        A, b = self.constraints(problem)
        return self.hessian(problem), self.gradient(problem), A, b

    def hessian(self, problem: LoopProblem) -> sp.csc_matrix:
        """Upper triangle of P: moves, throttles, each branch's tracking block."""
        nb, lengths = self.nb, self.lengths.astype(float)
        lam, mu, reg = problem.move_weight, np.asarray(problem.throttle, dtype=float), problem.regularisation
        d_diag = np.full(nb, 2.0)
        d_diag[-1] = 1.0  # D'D of the first differences T_0 - T_prev, T_1 - T_0, ...
        values = [2 * lam * d_diag + reg, np.full(nb - 1, -2 * lam), 2 * float(mu.sum()) * lengths + reg]
        ur, uc = np.triu_indices(nb)
        # per branch, in pattern order: S-v coupling (nb), then its block's upper triangle
        coupling = -2 * mu[:, None] * lengths[None, :]
        upper = 2 * problem.branch_blocks[:, ur, uc]
        upper[:, ur == uc] += 2 * mu[:, None] * lengths[None, :] + reg
        values.append(np.concatenate([coupling, upper], axis=1).ravel())
        values.append(np.full(nb * self.branches, reg))
        return self._csc(self._p_order, np.concatenate(values))

    def gradient(self, problem: LoopProblem) -> np.ndarray:
        """q: tracking, moves, throttle and the shortfalls' penalty.

        The throttle of a branch is ``mu_b sum len (S - pull_b - v_b)^2``.
        """
        nb, lengths, mu = self.nb, self.lengths.astype(float), np.asarray(problem.throttle, dtype=float)
        q = np.zeros(self.n)
        q[0] = -2 * problem.move_weight * problem.previous_setpoint_c
        q[self.shortfalls] = (np.asarray(problem.soft, dtype=float)[:, None] * lengths[None, :]).ravel()
        pulled = (2 * mu * problem.pull)[:, None] * lengths[None, :]  # (B, nb)
        q[self.drives] = (problem.branch_linear + pulled).ravel()
        q[nb: 2 * nb] -= pulled.sum(axis=0)
        return q

    def rate_gaps(self, rate_c_s: float) -> np.ndarray:
        """How far the setpoint may move into each block (from the previous block's)."""
        return np.concatenate([[1.0], self.lengths[:-1].astype(float)]) * self.ts * rate_c_s

    def constraints(self, problem: LoopProblem) -> tuple[sp.csc_matrix, np.ndarray]:
        """A and b of ``A z (=, <=) b`` (the first ``n_eq`` rows equalities): the supply's
        lag, drives between 0 and the supply-to-patch difference of active branches plus
        their shortfall (closed valves for the others), shortfalls >= 0, Peltier range and rate."""
        nb, s = self.nb, 1.0 if problem.heating else -1.0
        values = [np.ones(nb), -self.tank_rows[self._mt_r, self._mt_c]]
        b_parts = [problem.tank_free]
        on = np.asarray(problem.active, dtype=float)[:, None] * np.ones(nb)  # (B, nb)
        # per branch, in pattern order: -s v; s v, -s on S, -on e (rows: -s v <= 0; s v - s S - e <= -s ref)
        values.append(np.concatenate([np.full_like(on, -s), np.full_like(on, s), -s * on, -on], axis=1).ravel())
        bounds = np.concatenate([np.zeros_like(on), -s * np.asarray(problem.reference, dtype=float)[:, None] * on],
                                axis=1)
        b_parts.append(bounds.ravel())
        values.append(-np.ones(nb * self.branches))
        b_parts.append(np.zeros(nb * self.branches))
        values += [np.ones(nb), -np.ones(nb), np.ones(nb), -np.ones(nb), -np.ones(nb - 1), np.ones(nb - 1)]
        b_parts += [np.full(nb, problem.max_c), np.full(nb, -problem.min_c)]
        gaps = self.rate_gaps(problem.rate_c_s)
        first = np.zeros(nb)
        first[0] = problem.previous_setpoint_c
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
        self._last_P = self._last_A = np.empty(0)

    def prepare(self) -> None:
        """Nothing: clarabel is imported when this is built."""

    def solve(self, P: sp.csc_matrix, q: np.ndarray, A: sp.csc_matrix, b: np.ndarray, n_eq: int = 0) -> Solution:
        """Solve ``min 1/2 z'Pz + q'z`` s.t. the first ``n_eq`` rows of ``A z = b``, the rest ``<=``."""
        if self.solver is None:
            cones = [self._clarabel.NonnegativeConeT(A.shape[0] - n_eq)]
            if n_eq:
                cones.insert(0, self._clarabel.ZeroConeT(n_eq))
            self.solver = self._clarabel.DefaultSolver(P, q, A, b, cones, self.settings)
            self._last_P, self._last_A = P.data.copy(), A.data.copy()
        else:
            # P changes only with the weights and the model set, A with the mode and which
            # branches are open: hand clarabel only what changed (less to rescale)
            changed: dict[str, np.ndarray] = {"q": q, "b": b}
            if not np.array_equal(P.data, self._last_P):
                changed["P"] = self._last_P = P.data.copy()
            if not np.array_equal(A.data, self._last_A):
                changed["A"] = self._last_A = A.data.copy()
            self.solver.update(**changed)
        sol = self.solver.solve()
        status = str(sol.status)
        ok = status in ("Solved", "AlmostSolved")
        return Solution(np.array(sol.x) if ok else None, status, int(sol.iterations), np.array(sol.z))


class QpsolversBackend:
    """Any qpsolvers backend (``clarabel``, ``piqp``, ...), a new problem every call."""

    def __init__(self, solver: str, settings: dict[str, Any]) -> None:
        self.solver = solver
        self.settings = settings

    def prepare(self) -> None:
        """Import qpsolvers and its backend now (about 50 ms), not in the first solve."""
        import qpsolvers
        if self.solver not in qpsolvers.available_solvers:
            raise ValueError(f"QP solver '{self.solver}' is not installed (available: "
                             f"{', '.join(qpsolvers.available_solvers)})")

    def solve(self, P: sp.csc_matrix, q: np.ndarray, A: sp.csc_matrix, b: np.ndarray, n_eq: int = 0) -> Solution:
        """As :meth:`InPlaceClarabel.solve`, through qpsolvers."""
        import qpsolvers
        full = (P + sp.triu(P, k=1).T).tocsc()
        A = A.tocsr()
        if n_eq:
            problem = qpsolvers.Problem(full, q, A[n_eq:].tocsc(), b[n_eq:], A[:n_eq].tocsc(), b[:n_eq])
        else:
            problem = qpsolvers.Problem(full, q, A.tocsc(), b)
        sol = qpsolvers.solve_problem(problem, solver=self.solver, **self.settings)
        if not sol.found or sol.x is None or not np.all(np.isfinite(sol.x)):
            return Solution(None, "not found", 0)
        return Solution(np.asarray(sol.x), "Solved", 0)


class SparseLoopSolver:
    """A loop's problems assembled by :class:`LoopQP` and handed to a general backend."""

    def __init__(self, qp: LoopQP, backend: Any) -> None:
        self.qp = qp
        self.backend = backend

    def prepare(self) -> None:
        """The backend's imports, ahead of the first solve."""
        self.backend.prepare()

    def reset(self) -> None:
        """Nothing to forget: each solve stands on its own."""

    def solve(self, problem: LoopProblem) -> Solution:
        """The backend's solution of ``problem`` in :class:`LoopQP`'s variables."""
        return self.backend.solve(*self.qp.matrices(problem), self.qp.n_eq)


def make_backend(solver: str, in_place: bool, settings: dict[str, Any]) -> Any:
    """The in-place clarabel solver, or a qpsolvers backend by name (``auto``: clarabel)."""
    if solver == "auto":
        solver = "clarabel"
    if solver == "arrow":
        raise ValueError("solver 'arrow' solves the shared loop's problem only (kind 'mpc'); "
                         "here: clarabel or a qpsolvers backend by name")
    if solver == "clarabel" and in_place:
        return InPlaceClarabel(settings)
    return QpsolversBackend(solver, {} if solver != "clarabel" else {k: v for k, v in settings.items()})


#: ``solver: auto`` takes the in-place clarabel solver for loops of fewer branches than this,
#: ``arrow`` from it on. Below it clarabel is the quicker (arrow's iterations cost numpy's
#: per-call overhead more than arithmetic), and its solve time varies less (each solve starts
#: cold and takes the same steps); above it arrow is, by a factor growing with the branches
#: (measured on a 2-core machine, docs/explanation/control.md).
AUTO_ARROW_FROM_BRANCHES = 32


def make_loop_solver(qp: LoopQP, solver: str, in_place: bool, settings: dict[str, Any]) -> Any:
    """``arrow`` (the structured interior-point solver), ``auto`` (arrow from
    :data:`AUTO_ARROW_FROM_BRANCHES` branches on, clarabel below: in place unless
    ``in_place`` is off), or a general backend by name."""
    if solver == "auto":
        solver = "arrow" if qp.branches >= AUTO_ARROW_FROM_BRANCHES else "clarabel"
    if solver == "arrow":
        from .arrow import ArrowIPM
        return ArrowIPM(qp, {"max_iter": settings["max_iter"]} if "max_iter" in settings else {})
    return SparseLoopSolver(qp, make_backend(solver, in_place, settings))
