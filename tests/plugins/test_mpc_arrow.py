"""The structured interior-point solver of the shared loop's QP (``solver: arrow``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import example, given, settings
from hypothesis import strategies as st

from skinframe.lab.bench.mpc import timed_run
from skinframe.records import LoopCommand
from skinframe_plugins.mpc.arrow import LAPACK_BELOW_BRANCHES, ArrowIPM, spd_inverses, spd_inverses_batched
from skinframe_plugins.mpc.qp import InPlaceClarabel, LoopProblem, SparseLoopSolver
from tests.plugins.test_mpc import THREE_BRANCHES, controller, state_for


def problems_of(measured, targets, previous: float, supply: float, duty, steps: int = 1) -> tuple:
    """The controller (THREE_BRANCHES) and the problems it poses over ``steps`` periods."""
    ctrl = controller(THREE_BRANCHES)
    posed: list[LoopProblem] = []
    real = ctrl.backend.solve

    def record(problem: LoopProblem):
        posed.append(problem)
        return real(problem)

    ctrl.backend.solve = record
    last = LoopCommand(previous, True, 100.0, np.asarray(duty, dtype=float))
    for step in range(steps):
        last = ctrl.plan(state_for(ctrl, measured, targets, last, peltier_c=supply, t=float(step)))
    ctrl.backend.solve = real
    return ctrl, posed


def clarabel_solution(ctrl, problem: LoopProblem) -> np.ndarray:
    solution = SparseLoopSolver(ctrl.qp, InPlaceClarabel({})).solve(problem)
    assert solution.z is not None, solution.status
    return solution.z


def assert_same_optimum(ctrl, problem: LoopProblem, z: np.ndarray, reference: np.ndarray,
                        duals: np.ndarray | None = None) -> None:
    """``z`` is as good as ``reference`` and makes the same first move. (Along the later
    blocks' setpoints the cost can be flat to 1e-9 of itself, where solvers differ.)

    A reference that leaves its constraints by a solver's tolerance can cost less than the
    optimum: a shortfall 1e-7 below zero gains about 1 of a cost of 1e5 through its penalty
    of ~1e6 per degC. With ``duals`` (the multipliers of ``z``'s solve, in the assembled
    problem's row order) the reference is charged what its violations are worth to them
    (Lagrangian duality: the optimum costs at most the reference's cost plus the multipliers
    times its violations)."""
    P, q, A, b = ctrl.qp.matrices(problem)
    full = P + sp.triu(P, k=1).T

    def cost(x: np.ndarray) -> float:
        return float(0.5 * x @ full @ x + q @ x)

    credit = 0.0
    if duals is not None:
        n_eq = ctrl.qp.n_eq
        residual = A @ reference - b
        credit = float(np.abs(duals[:n_eq]) @ np.abs(residual[:n_eq])
                       + np.maximum(duals[n_eq:], 0.0) @ np.maximum(residual[n_eq:], 0.0))
    assert cost(z) <= cost(reference) + credit + 1e-6 * max(1.0, abs(cost(reference)))
    assert abs(z[0] - reference[0]) < 0.02  # the oracle tolerance of the run test


@pytest.mark.parametrize("branches", [1, 70, LAPACK_BELOW_BRANCHES + 30])
def test_batched_inverses_match_numpy_and_a_singular_block_stays_finite(branches):
    rng = np.random.default_rng(3)
    a = rng.normal(size=(branches, 10, 10))
    spd = a @ a.transpose(0, 2, 1) + 0.1 * np.eye(10)
    stacked = np.ascontiguousarray(spd.transpose(1, 2, 0))
    for inverse in (spd_inverses, spd_inverses_batched):  # the one the branches pick, and the elimination
        assert np.allclose(inverse(stacked).transpose(2, 0, 1), np.linalg.inv(spd), rtol=1e-9, atol=1e-9)
    singular = stacked.copy()
    singular[:, :, -1] = 1.0  # rank one: rounding's worst case, regularised, never NaN
    assert np.isfinite(spd_inverses(singular)).all()
    assert np.allclose(spd_inverses(singular)[:, :, :-1], spd_inverses_batched(stacked)[:, :, :-1])


@pytest.mark.slow
@settings(max_examples=25, deadline=None)
@given(measured=st.lists(st.floats(15, 41), min_size=4, max_size=4),
       targets=st.lists(st.floats(15, 41), min_size=4, max_size=4),
       previous=st.floats(10, 40), supply=st.floats(5, 45), duty=st.lists(st.floats(0, 1), min_size=3, max_size=3))
# clarabel's optimum 8e-8 outside its constraints, 4e-6 of the cost below arrow's feasible one
@example(measured=[15.0, 22.0, 17.0, 40.0], targets=[15.0, 36.0, 40.0, 17.625], previous=10.0, supply=17.0,
         duty=[0.0, 0.0, 0.0])
def test_arrow_finds_clarabels_optimum_from_any_state(measured, targets, previous, supply, duty):
    ctrl, posed = problems_of(measured, targets, previous, supply, duty, steps=2)
    solver = ArrowIPM(ctrl.qp, {})
    for problem in posed:  # the first starts cold, the second from the first's optimum
        solution = solver.solve(problem)
        reference = clarabel_solution(ctrl, problem)
        assert solution.status in ("Solved", "AlmostSolved")
        assert_same_optimum(ctrl, problem, solution.z, reference, solution.duals)


def test_the_multipliers_come_in_the_assembled_problems_row_order():
    ctrl, (problem,) = problems_of([25, 25, 25, 23], [30, 30, 27, 24], 30.0, 30.0, [0.3, 0.7, 0.2])
    solution = ArrowIPM(ctrl.qp, {}).solve(problem)
    _, _, A, b = ctrl.qp.matrices(problem)
    n_eq = ctrl.qp.n_eq
    slack = (b - A @ solution.z)[n_eq:]
    duals = solution.duals[n_eq:]
    assert np.abs(slack[slack < 0]).max(initial=0) < 1e-6  # feasible
    assert (duals >= 0).all() and duals.max() > 1.0  # some bound holds the optimum
    assert np.abs(duals * slack).max() < 1e-4 * max(1.0, duals.max())  # complementary, row by row


def test_a_warm_start_gives_the_cold_optimum_in_fewer_steps():
    ctrl, posed = problems_of([25, 25, 25, 23], [30, 30, 27, 24], 30.0, 30.0, [0.3, 0.7, 0.2], steps=4)
    warm = ArrowIPM(ctrl.qp, {})
    steps = [warm.solve(problem) for problem in posed]
    cold = [ArrowIPM(ctrl.qp, {}).solve(problem) for problem in posed]
    for problem, w, c in zip(posed, steps, cold):
        assert_same_optimum(ctrl, problem, w.z, c.z)
    assert all(w.iterations < c.iterations for w, c in zip(steps[1:], cold[1:])), \
        ([w.iterations for w in steps], [c.iterations for c in cold])
    warm.reset()  # what the controller's reset does (a cleared trip, a restart): the next one is cold
    assert warm.solve(posed[-1]).iterations == cold[-1].iterations


def test_branches_that_open_or_close_and_a_change_of_mode_still_give_the_optimum():
    ctrl, (problem,) = problems_of([25, 25, 25, 23], [30, 30, 27, 24], 30.0, 30.0, [0.3, 0.7, 0.2])
    solver = ArrowIPM(ctrl.qp, {})
    variants = [problem, dataclasses.replace(problem, active=np.array([True, False, True])), problem,
                dataclasses.replace(problem, heating=False, active=np.array([False, False, True])), problem]
    for variant in variants:
        solution = solver.solve(variant)
        assert solution.status == "Solved"
        assert_same_optimum(ctrl, variant, solution.z, clarabel_solution(ctrl, variant), solution.duals)
        closed = ~variant.active
        assert np.all(solution.z[ctrl.qp.drives].reshape(3, ctrl.nb)[closed] == 0.0)


def test_a_loop_heating_from_rest_plans_its_first_periods_in_few_steps_as_its_branches_open():
    """Heating 30 patches from rest, the branches become worth opening one after the other as
    the supply warms past them: each period opens some. Each new branch starts halfway
    between no drive and the supply's whole difference; from its own optimum clipped to that
    range (on a bound in most blocks) those first solves took 11 or 12 steps where later ones
    take 4, and they set the solve time's 95th percentile."""
    times = timed_run(30, 120.0, "arrow", 10.0)  # every solve after the first, cold one
    assert times.iterations.max() <= 8, times.iterations


def test_a_solve_cut_short_fails_with_the_multipliers_of_its_last_step():
    ctrl, (problem,) = problems_of([25, 25, 25, 23], [30, 30, 27, 24], 30.0, 30.0, [0.3, 0.7, 0.2])
    solution = ArrowIPM(ctrl.qp, {"max_iter": 2}).solve(problem)
    assert solution.z is None and solution.status == "MaxIterations"
    assert solution.duals is not None and len(solution.duals) == ctrl.qp.m
    assert np.isfinite(ctrl.qp.branch_strain(solution.duals)).all()
