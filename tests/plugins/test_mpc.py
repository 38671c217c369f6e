"""Model predictive control: discretisation, dead time, bounds, failures, equivalences, tracking."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from skinframe.config.reader import parse_layout
from skinframe.engine.skin import Skin
from skinframe.events.bus import FaultEvent
from skinframe.lab.bench.replay import with_observer
from skinframe.records import LoopCommand, LoopState
from skinframe_plugins.mpc.model import block_lengths, block_matrix, discretise, forced_matrix, free_response
from skinframe_plugins.mpc.multi import MultiPatchMPC
from skinframe_plugins.mpc.qp import QpsolversBackend, Solution
from tests.helpers.common import ONE_PATCH, wait_until

THREE_BRANCHES = """\
skin: three
devices: {b: {kind: sim, seed: 2}}
loops:
  l:
    actuator: b
    peltier: {min_c: 10, max_c: 40, rate_c_s: 0.5}
    pump: {flow_ml_min: 300}
    controller: {kind: mpc, period_s: 1.0, horizon_s: 300, blocks: 8}
    sensors: {tank: b/ch0}
    branches:
      - {valve: 0, patches: [{name: a1, sensors: {pipe: b/ch1, surface: b/ch2}, target_c: 30},
                             {name: a2, sensors: {pipe: b/ch3, surface: b/ch4}, target_c: 30}]}
      - {valve: 1, patches: [{name: b1, sensors: {pipe: b/ch5, surface: b/ch6}, target_c: 27}]}
      - {valve: 2, patches: [{name: c1, sensors: {pipe: b/ch7, surface: b/ch8}, target_c: 24, weight: 2}]}
"""


def controller(text: str) -> MultiPatchMPC:
    layout = parse_layout(text)
    skin = Skin(layout)
    return skin.loops[0].controller


def state_for(ctrl, measured, targets, last: LoopCommand, peltier_c: float = 22.0, t: float = 0.0) -> LoopState:
    n = len(measured)
    m = np.asarray(measured, float)
    return LoopState(t=t, tank_c=peltier_c, peltier_c=peltier_c, pump_duty_pct=last.pump_duty_pct, flow_ml_min=0.0,
                     fault_flags=0, pipe_c=m, surface_c=m, inlet_c=np.full(n, np.nan),
                     target_c=np.asarray(targets, float), controlled_c=m, valid=np.ones(n, bool),
                     heat_flow_w=np.zeros(n), contact=np.zeros(n, bool), last_command=last)


def test_zoh_discretisation_matches_the_continuous_step_response():
    m = discretise(tau_s=405.0, dead_time_s=38.0, gain=0.93, ts=1.0)
    assert m.d == 38
    k = np.arange(1, 2001)
    x = free_response(np.array([m.a]), np.array([m.b]), np.array([0]), np.zeros(1), np.zeros((1, 1)), 1)
    assert x.shape == (1, 1)
    step = forced_matrix(m, 2000) @ np.ones(2000)  # unit input held from now on
    continuous = np.where(k > m.d, 0.93 * (1 - np.exp(-(k - m.d) / 405.0)), 0.0)
    assert np.allclose(step, continuous, atol=1e-12)
    paper = discretise(500.0, 45.0, 1.0, 1.0, method="paper")
    step = forced_matrix(paper, 2000) @ np.ones(2000)
    assert paper.a == pytest.approx(500.0 / 501.0)
    assert np.max(np.abs(step - np.where(k > 45, 1 - np.exp(-(k - 45) / 500.0), 0.0))) < 1e-3


def test_dead_time_is_respected_and_costs_no_variables():
    m = discretise(300.0, 20.0, 1.0, 1.0)
    phi = forced_matrix(m, 100)
    assert np.all(phi[: m.d, :] == 0.0)  # nothing decided now shows before the dead time
    assert phi[m.d, 0] > 0.0
    history = np.zeros((1, m.d + 1))
    history[0, -1] = 1.0  # an input already sent one period ago
    free = free_response(np.array([m.a]), np.array([m.b]), np.array([m.d]), np.zeros(1), history, 100)[0]
    assert np.all(free[: m.d - 1] == 0.0) and free[m.d - 1] > 0.0  # arrives exactly after the dead time


def test_the_free_response_equals_stepping_the_models_over_a_long_horizon():
    # past the longest dead time the prediction is in closed form: it must be the models stepped
    rng = np.random.default_rng(4)
    n, horizon = 6, 600
    a = np.array([0.998, 0.998, 0.995, 0.99, 0.9, 0.998])
    lag = np.array([0.9, 0.998, 0.0, 0.5, 0.95, 0.9])  # the second's fast node as slow as its pole
    b, d = 1.0 - a, np.array([40, 0, 12, 45, 3, 40])
    x0, p0, history = rng.normal(size=n), rng.normal(size=n), rng.normal(size=(n, 46))
    expected = np.empty((n, horizon))
    x, p = x0.copy(), p0.copy()
    for i in range(horizon):
        u = np.array([history[j, history.shape[1] + i - d[j]] if i < d[j] else 0.0 for j in range(n)])  # sent at k+i-d
        p = lag * p + (1.0 - lag) * u
        x = a * x + b * p
        expected[:, i] = x
    assert np.allclose(free_response(a, b, d, x0, history, horizon, lag, p0), expected, rtol=1e-10, atol=1e-12)


def test_block_lengths_cover_the_horizon():
    for horizon, blocks in ((120, 10), (600, 10), (7, 10), (300, 1)):
        lengths = block_lengths(horizon, blocks)
        assert lengths.sum() == horizon and np.all(lengths >= 1) and lengths[0] <= lengths[-1]
        assert block_matrix(lengths).sum(axis=1).tolist() == [1.0] * horizon


@pytest.mark.faults
def test_failed_solve_follows_the_last_plan_then_goes_safe_and_reports():
    ctrl = controller(THREE_BRANCHES)
    last = LoopCommand(30.0, True, 100.0, np.ones(3))
    good = ctrl.plan(state_for(ctrl, [25, 25, 25, 23], [30, 30, 27, 24], last, 30.0, t=0.0))
    assert good.peltier_enable and not ctrl.pending_faults

    def broken(*args):
        raise ArithmeticError("factorisation failed")

    ctrl.backend.solve = broken
    held = ctrl.plan(state_for(ctrl, [25, 25, 25, 23], [30, 30, 27, 24], good, 30.0, t=1.0))
    assert held.peltier_enable and held.peltier_setpoint_c == pytest.approx(good.peltier_setpoint_c, abs=1.0)
    assert "QP solve raised ArithmeticError: factorisation failed; following the plan" in ctrl.pending_faults[0]
    late = ctrl.plan(state_for(ctrl, [25, 25, 25, 23], [30, 30, 27, 24], held, 30.0, t=20.0))
    assert late.is_safe and "no recent plan: safe command" in ctrl.pending_faults[-1]


@pytest.mark.faults
def test_a_supply_that_cannot_reach_the_patches_is_planned_not_infeasible():
    # Heating with the Peltier capped below ambient: no drive can heat, yet the problem is
    # feasible (the supply's shortfall is soft): full Peltier, valve shut, and no fault.
    text = ONE_PATCH.replace("kind: bangbang, period_s: 1.0", "kind: mpc, period_s: 1.0, ambient_c: 25").replace(
        "min_c: 10, max_c: 40", "min_c: 10, max_c: 20")
    skin = Skin(parse_layout(text))
    commands: list = []
    summary = skin.run(5.0, on_tick=lambda info: commands.append(skin.devices["board1"].applied))
    assert summary.events == 0 and not summary.trips  # published synchronously: no fault event at all
    applied = commands[-1]
    assert applied.peltier_enable and applied.peltier_setpoint_c == pytest.approx(20.0, abs=1e-6)
    assert applied.pump_duty_pct == 0


@pytest.mark.faults
def test_failed_solves_in_a_run_give_fault_events_and_the_safe_command_not_an_exception():
    text = ONE_PATCH.replace("kind: bangbang, period_s: 1.0", "kind: mpc, period_s: 1.0, fallback_s: 2")
    skin = Skin(parse_layout(text))
    ctrl = skin.loops[0].controller
    ctrl.backend.solve = lambda *args: Solution(None, "NumericalError", 50)
    events: list = []
    skin.subscribe(events.append)
    skin.run(5.0)
    wait_until(lambda: any(isinstance(e, FaultEvent) for e in events))
    faults = [e for e in events if isinstance(e, FaultEvent)]
    assert faults and faults[0].reason.endswith("QP solve failed (NumericalError); no recent plan: safe command")
    assert faults[0].source == "plugin 'skinframe_plugins.mpc' (kind 'mpc')" and not faults[0].latched
    assert not skin.guard.trips  # reported, not tripped: the controller itself sent the safe command
    assert skin.devices["board1"].applied.pump_duty_pct == 0


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["auto", "arrow"])  # auto: clarabel at three branches
@settings(max_examples=50, deadline=None)
@given(measured=st.lists(st.floats(15, 41), min_size=4, max_size=4),
       targets=st.lists(st.floats(15, 41), min_size=4, max_size=4),
       previous=st.floats(10, 40), supply=st.floats(5, 45), duty=st.lists(st.floats(0, 1), min_size=3, max_size=3),
       flowing=st.booleans())
def test_every_solve_is_feasible_and_within_the_bounds_however_far_the_plant_is_from_the_plan(
        solver, measured, targets, previous, supply, duty, flowing):
    # covers and supply anywhere (a touch, a restart, a stuck Peltier): never an infeasible problem
    ctrl = controller(THREE_BRANCHES.replace("blocks: 8}", f"blocks: 8, solver: {solver}}}"))
    assert (type(ctrl.backend).__name__ == "ArrowIPM") == (solver == "arrow")
    loop = ctrl.context.loop
    last = LoopCommand(previous, True, 100.0 if flowing else 0.0, np.array(duty))
    for step in range(3):
        state = state_for(ctrl, measured, targets, last, peltier_c=supply, t=float(step))
        cmd = ctrl.plan(state)
        assert not ctrl.pending_faults, ctrl.pending_faults
        assert ctrl.last_solution.status in ("Solved", "AlmostSolved")
        assert cmd.peltier_enable and loop.peltier.min_c <= cmd.peltier_setpoint_c <= loop.peltier.max_c
        assert abs(cmd.peltier_setpoint_c - min(max(last.peltier_setpoint_c, 10.0), 40.0)) \
            <= loop.peltier.rate_c_s * 1.0 + 1e-4
        assert np.all((cmd.valve_duty >= 0) & (cmd.valve_duty <= 1)) and cmd.valve_duty.shape == (3,)
        assert 0 <= cmd.pump_duty_pct <= 100
        last = cmd


class StrainedBackend:
    """Fails the first solve, its multipliers straining one branch's rows; then the real backend."""

    def __init__(self, ctrl: MultiPatchMPC, branch: int) -> None:
        self.real, self.ctrl, self.branch, self.calls = ctrl.backend, ctrl, branch, []

    def solve(self, problem):
        self.calls.append(problem)
        if len(self.calls) > 1:
            return self.real.solve(problem)
        nb, duals = self.ctrl.nb, np.full(self.ctrl.qp.m, 1e-3)
        duals[nb + 2 * nb * self.branch: nb + 2 * nb * (self.branch + 1)] = 1e6
        return Solution(None, "NumericalError", 50, duals)


@pytest.mark.faults
def test_a_failed_solve_holds_the_branch_that_strained_it_and_controls_the_rest():
    ctrl = controller(THREE_BRANCHES)
    last = LoopCommand(30.0, True, 100.0, np.array([0.3, 0.7, 0.2]))
    state = state_for(ctrl, [25, 25, 25, 23], [30, 30, 27, 24], last, 30.0)
    backend = ctrl.backend = StrainedBackend(ctrl, branch=1)
    cmd = ctrl.plan(state)
    assert len(backend.calls) == 2  # the failed solve, then the loop without branch 1
    assert cmd.peltier_enable and cmd.valve_duty[1] == pytest.approx(0.7)  # held where it was
    # the retry differs from the failed problem in branch 1 alone: its valve closed in the plan
    first, retry = backend.calls
    assert first.active.all() and list(retry.active) == [True, False, True]
    assert np.array_equal(first.branch_linear, retry.branch_linear) and first.heating == retry.heating
    assert ctrl.pending_faults == ["QP solve failed (NumericalError); branch 'b1' held at its valve duty, "
                                   "the rest of the loop controlled"]
    # without multipliers nothing can be singled out: the last plan, then the safe command, as before
    ctrl.backend = type("Broken", (), {"solve": lambda self, *a: Solution(None, "NumericalError", 50)})()
    held = ctrl.plan(state_for(ctrl, [25, 25, 25, 23], [30, 30, 27, 24], cmd, 30.0, t=1.0))
    assert held.valve_duty[1] == pytest.approx(0.7) and "following the plan of 1 s ago" in ctrl.pending_faults[-1]


def test_single_patch_plan_of_the_shared_loop_controller_equals_the_single_patch_qp():
    text = ONE_PATCH.replace("kind: bangbang, period_s: 1.0",
                             "kind: mpc, period_s: 1.0, horizon_s: 400, blocks: 8, throttle_weight: 10, "
                             "move_weight: 0.001").replace("max_c: 40}", "max_c: 40, rate_c_s: 10}")
    ctrl = controller(text)
    last = LoopCommand(24.0, True, 100.0, np.ones(1))
    state = state_for(ctrl, [23.0], [30.0], last, 24.0)
    cmd = ctrl.plan(state)
    plan = ctrl.fallback.plan
    # The same problem with the valve fully open (drive = supply - patch), the Peltier
    # trajectory the only variable, assembled here as one dense QP.
    amb, o, nb = 22.0, ctrl.context.options, ctrl.nb
    lengths = ctrl.lengths.astype(float)
    supply_free = ctrl.tank_decay * 24.0
    M = ctrl.condensed[True][0]  # patch response per unit drive held over each block
    free = ctrl.predictor.free(True, ctrl.horizon)[0]
    # drive per block = supply_free + Mt T - 23 (the patch now); patch = free + M drive
    K = M @ ctrl.tank_rows
    e = free + M @ (supply_free - 23.0) - (30.0 - amb)
    D = np.eye(nb) - np.eye(nb, k=-1)
    P = 2 * K.T @ K + 2 * o["move_weight"] * D.T @ D
    q = 2 * K.T @ e - 2 * o["move_weight"] * 24.0 * np.eye(nb)[0]
    gaps = np.concatenate([[1.0], lengths[:-1]]) * 10.0
    first = np.zeros(nb)
    first[0] = 24.0
    G = np.vstack([np.eye(nb), -np.eye(nb), D, -D, -ctrl.tank_rows])
    h = np.concatenate([np.full(nb, 40.0), np.full(nb, -10.0), gaps + first, gaps - first, supply_free - 23.0])
    ref = QpsolversBackend("piqp", {}).solve(sp.csc_matrix(np.triu(P)), q, sp.csc_matrix(G), h)
    assert ref.z is not None
    assert np.allclose(plan.setpoints, ref.z, atol=0.15), (plan.setpoints, ref.z)
    assert ref.z.max() - ref.z.min() > 3.0  # a real trajectory, not a bound
    assert cmd.valve_duty[0] == pytest.approx(1.0, abs=0.02)


def mpc_one_patch(options: str = "") -> MultiPatchMPC:
    return controller(ONE_PATCH.replace("kind: bangbang, period_s: 1.0", f"kind: mpc, period_s: 1.0{options}")
                      .replace("max_c: 40}", "max_c: 40, rate_c_s: 0.5}"))


def test_a_closed_branch_that_needs_cooling_pulls_the_supply_across_at_once():
    """Cooling from a step down, the tank still hotter than the cover: the valve stays shut
    (its water would heat the patch) and the patch gains nothing until the supply has
    crossed, so the plan sends the Peltier down at its rate limit. (With the pull as weak
    as the throttle it sat a degree below the cover, and the tank took minutes to cross.)"""
    last = LoopCommand(40.0, True, 0.0, np.zeros(1))

    def first_blocks(options: str = "") -> tuple[float, np.ndarray]:
        ctrl = mpc_one_patch(options)
        cmd = ctrl.plan(state_for(ctrl, [27.0], [21.5], last, peltier_c=40.0))
        assert not ctrl.heating and cmd.valve_duty[0] == 0.0
        return cmd.peltier_setpoint_c, ctrl.fallback.plan.setpoints[:3]

    setpoint, blocks = first_blocks()
    assert setpoint == pytest.approx(40.0 - 0.5, abs=0.05) and blocks.max() < 40.0 and blocks[-1] < 30.0
    _, weak = first_blocks(", crossing_weight: 0")
    assert weak.mean() > blocks.mean() + 3.0


def test_the_heat_a_pipe_still_holds_after_its_valve_closed_is_predicted():
    """A patch 0.2 degC under its target whose valve has just closed on 38 degC water: that
    water goes on heating the cover (it would carry it past the target), so the valve stays
    shut; without it the patch coasts down, and the plan opens the valve."""
    def duty(pipe_c: float) -> float:
        ctrl = mpc_one_patch()
        state = state_for(ctrl, [26.8], [27.0], LoopCommand(36.0, True, 100.0, np.zeros(1)), peltier_c=36.0)
        return float(ctrl.plan(dataclasses.replace(state, pipe_c=np.array([pipe_c]))).valve_duty[0])

    assert duty(38.0) < 0.01
    assert duty(26.8) > 0.2


def test_the_default_solver_is_clarabel_for_a_small_loop_and_arrow_for_a_large_one():
    """``solver: auto`` (the default): clarabel in place below 32 branches, where it is the
    quicker; arrow from 32 on, where its cost grows linearly in branches."""
    from skinframe.lab.bench.mpc import one_valve_each
    from skinframe_plugins.mpc.arrow import ArrowIPM
    from skinframe_plugins.mpc.qp import AUTO_ARROW_FROM_BRANCHES, InPlaceClarabel, SparseLoopSolver

    def backend(n: int) -> object:
        text = one_valve_each(n).replace(" solver: arrow", "")
        ctrl = controller(text)
        assert ctrl.context.options["solver"] == "auto"
        return ctrl.backend

    small = backend(AUTO_ARROW_FROM_BRANCHES - 1)
    assert isinstance(small, SparseLoopSolver) and isinstance(small.backend, InPlaceClarabel)
    assert isinstance(backend(AUTO_ARROW_FROM_BRANCHES), ArrowIPM)
    assert isinstance(controller(one_valve_each(3, solver="arrow")).backend, ArrowIPM)  # named: as named
    fresh = controller(one_valve_each(3, solver="auto").replace("solver: auto", "solver: auto, in_place: false"))
    assert fresh.backend.backend.solver == "clarabel"  # in_place off: a new clarabel problem each period
    paper = controller(ONE_PATCH.replace("kind: bangbang, period_s: 1.0",
                                         "kind: paper-mpc, period_s: 1.0, solver: auto"))
    assert paper.backend.solver == "clarabel"  # paper-mpc's problem has no branches to structure: auto is clarabel


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["arrow", "clarabel"])
def test_the_loop_solvers_match_the_qpsolvers_oracle_over_a_run(solver):
    """arrow (the default) and the in-place clarabel solver, each closing the loop, plan
    what piqp through qpsolvers (a new problem every period) plans."""
    def setpoints(extra: str) -> list[float]:
        text = THREE_BRANCHES.replace("horizon_s: 300, blocks: 8", f"horizon_s: 300, blocks: 8{extra}")
        skin = Skin(parse_layout(text))
        out: list[float] = []
        skin.run(120.0, on_tick=lambda info: out.append(skin.loops[0].proposed.peltier_setpoint_c))
        return out

    planned = setpoints(f", solver: {solver}")
    oracle = setpoints(", solver: piqp")
    assert np.allclose(planned, oracle, atol=0.02)
    assert max(planned) > 30.0  # it did plan a heating trajectory


@pytest.mark.slow
def test_closed_loop_tracking_of_one_patch():
    text = ONE_PATCH.replace("kind: bangbang, period_s: 1.0", "kind: mpc, period_s: 1.0")
    skin = Skin(with_observer(parse_layout(text), None))  # nothing touches it: no observer needed
    surface: list[float] = []
    skin.run(800.0, on_tick=lambda info: surface.append(info.states["arm"].surface_c[0]))  # settled by about 320 s
    y = np.array(surface)
    assert y.max() < 30.3  # overshoot under 0.3 degC
    assert np.all(np.abs(y[-3000:] - 30.0) < 0.2)  # within 0.2 degC over the last 5 minutes


@pytest.mark.slow
def test_paper_mpc_tracks_one_patch():
    text = ONE_PATCH.replace("kind: bangbang, period_s: 1.0", "kind: paper-mpc, period_s: 1.0")
    skin = Skin(with_observer(parse_layout(text), None))
    surface: list[float] = []
    skin.run(600.0, on_tick=lambda info: surface.append(info.states["arm"].surface_c[0]))  # settled by about 300 s
    assert abs(np.mean(surface[-3000:]) - 30.0) < 0.5


TWO_BRANCHES_TOUCHED = """\
skin: touched
devices: {b: {kind: sim, seed: 5, initial_c: 25.5}}
loops:
  l:
    actuator: b
    peltier: {min_c: 10, max_c: 40, rate_c_s: 0.5}
    pump: {flow_ml_min: 600}
    controller: {kind: mpc, period_s: 1.0}
    sensors: {tank: b/ch0}
    branches:
      - {valve: 0, patches: [{name: a, sensors: {pipe: b/ch1, surface: b/ch11}, target_c: 26}]}
      - {valve: 1, patches: [{name: c, sensors: {pipe: b/ch2, surface: b/ch12}, target_c: 25}]}
scenario:
  touches:
    - {patch: a, onset_s: 200, duration_s: 10, kind: grasp}
    - {patch: c, onset_s: 300, duration_s: 10, kind: grasp}
"""


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["auto", "arrow"])  # auto: clarabel at two branches
def test_after_a_grasp_the_touched_patch_recovers_and_the_others_hold(solver):
    # a grasp warms a cover past its target: a tracking error to correct, not an infeasible problem
    text = TWO_BRANCHES_TOUCHED.replace("period_s: 1.0}", f"period_s: 1.0, solver: {solver}}}")
    skin = Skin(with_observer(parse_layout(text), None))  # mpc does not read the heat flows
    events: list = []
    skin.subscribe(events.append)
    device, rows = skin.devices["b"], []
    summary = skin.run(450.0, on_tick=lambda info: rows.append([info.t, *device.true_temperatures()["cover"]])
                       if info.index % 10 == 0 else None)
    assert wait_until(lambda: len(events) == summary.events)  # every published event delivered
    assert not [e.reason for e in events if isinstance(e, FaultEvent)] and not summary.trips
    trace = np.array(rows)
    t, error = trace[:, 0], trace[:, 1:] - np.array([26.0, 25.0])
    for onset, touched in ((200.0, 0), (300.0, 1)):
        other = 1 - touched
        after = t >= onset + 10.0
        assert error[after & (t < onset + 40), touched].max() > 0.2  # the grasp did move it
        late = np.flatnonzero(after & (np.abs(error[:, touched]) > 0.2))
        assert t[late[-1]] - (onset + 10.0) < 60.0  # back within 0.2 degC within a minute (about 45 s)
        during = (t >= onset) & (t < onset + 100.0)
        assert np.abs(error[during, other]).max() < 0.2  # the untouched patch never left +-0.2 degC
