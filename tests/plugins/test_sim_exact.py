"""The simulator's exact discretisation: the reduced step is the matrix exponential of the
whole network, steps compose, and the plate's lag and slew come out in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla

from skinframe.config.reader import parse_layout
from skinframe.engine.skin import Skin
from skinframe.records import BoardCommand
from skinframe_plugins.sim import exact
from skinframe_plugins.sim.network import STEP_QUANTUM_S, LoopNetwork
from skinframe_plugins.sim.presets import PRESETS

BRANCHES = [[0, 1, 2], [3, 4, 5], [6], [7], [8, 9, 10]]  # equal lengths: two groups of alike units


def network(preset: str) -> LoopNetwork:
    net = LoopNetwork(PRESETS[preset], BRANCHES, 900.0, 25.0)
    rng = np.random.default_rng(4)
    net.T[:] = 18.0 + 14.0 * rng.random(net.size)
    net.plate_c = 30.0
    net._stored0 = net.stored_j()  # the energy balance counts from this state
    return net


CASES = [  # open branches, touched patches, plate mode
    ((0, 1, 2, 3, 4), [], "lag"),
    ((0, 2), [1, 6], "rise"),
    ((), [4], "idle"),
    ((1, 3, 4), [0, 9], "fall"),
    ((0, 1), [], "lag"),
]


@pytest.mark.parametrize("preset", ["default", "paper"])
@pytest.mark.parametrize("flowing,touched,mode", CASES)
def test_the_reduced_step_is_the_matrix_exponential_of_the_whole_network(preset, flowing, touched, mode):
    net = network(preset)
    idx = np.array(touched, dtype=int)
    g = 0.1 + 0.05 * np.arange(len(idx))
    layout, _ = net._layout(flowing, idx)
    m = net._augmented(mode, True, net.flow_scale(70.0), flowing, idx, g, 34.0 * g)
    z = np.concatenate([net.T, [net.plate_c, 33.0, 0.0, 0.0], np.zeros(len(idx)), [1.0]])
    whole = sla.expm(0.1 * m.toarray()) @ z
    reduced = exact.advance(z, layout, exact.step_matrices(m, layout, 0.1))
    assert np.abs(reduced - whole).max() < 1e-11
    if len(flowing) == 5:
        assert layout.size < len(z)  # alike branches were summed, not carried one by one


def test_a_step_built_from_powers_of_two_equals_one_built_at_its_length():
    net = network("default")
    layout, _ = net._layout((0, 1, 3), np.zeros(0, dtype=int))
    m = net._augmented("lag", True, net.flow_scale(100.0), (0, 1, 3), np.zeros(0, dtype=int), np.zeros(0), np.zeros(0))
    steps = exact.Steps(STEP_QUANTUM_S)

    def build(h: float) -> exact.StepMatrices:
        return exact.step_matrices(m, layout, h)

    steps.get("s", 7, build)  # the first length is built as it is; the next ones from powers
    composed = steps.get("s", 100, build)
    direct = build(100 * STEP_QUANTUM_S)
    assert np.abs(composed.reduced - direct.reduced).max() < 1e-12
    assert steps.builds == 2  # one exponential for the first length, one for the quantum


@pytest.mark.parametrize("preset", ["default", "paper"])
def test_the_result_does_not_depend_on_how_a_stretch_is_cut_into_steps(preset):
    one, many = network(preset), network(preset)
    one.plate_c = many.plate_c = 45.0  # well above the tank: heating throughout
    for net, dt in ((one, 0.5), (many, 0.05)):
        for _ in range(int(round(6.0 / dt))):
            net.step(dt, 45.0, True, 80.0, (0, 2, 4), None, None)
    assert one.t == pytest.approx(6.0) and many.t == pytest.approx(6.0)
    assert np.abs(one.T - many.T).max() < 1e-9
    assert one.energy_balance().relative_error < 1e-9 and many.energy_balance().relative_error < 1e-9


def test_the_plate_slews_then_follows_its_lag_in_closed_form():
    net = LoopNetwork(PRESETS["default"], [[0]], 300.0)
    p = net.p
    start = net.plate_c
    band = p.peltier_rate_c_s * p.peltier_tau_s
    target = start + band + 8.0 * p.peltier_rate_c_s  # 8 s of slewing, then the lag
    plate = []
    for _ in range(30):  # one step of 1 s crosses from slewing into the lag at 8 s
        net.step(1.0, target, True, 100.0, (0,), None, None)
        plate.append(net.plate_c)
    assert plate[3] == pytest.approx(start + 4.0 * p.peltier_rate_c_s, abs=1e-9)
    assert plate[7] == pytest.approx(target - band, abs=1e-9)
    assert plate[27] == pytest.approx(target - band * math.exp(-20.0 / p.peltier_tau_s), abs=1e-9)


def test_an_interval_off_the_quantum_carries_its_rest_to_the_next_step():
    net = network("default")
    for until in (0.0995, 0.1990, 0.3004):  # a real-time run's uneven reads
        net.step(until - net.t, 30.0, True, 100.0, (0,), None, None)
        assert until - STEP_QUANTUM_S < net.t <= until + 1e-12  # behind by less than a quantum, never ahead
    assert net.t == pytest.approx(0.300, abs=1e-12)


FOUR_BRANCHES = """\
skin: exact
tick_s: 0.1
devices:
  board1: {kind: sim, seed: 5, tube_segments: 3, c_cover_j_k: 60, r_pipe_cover_k_w: 4, c_tank_j_k: 700, STEP}
loops:
  arm:
    actuator: board1
    peltier: {min_c: 5, max_c: 50}
    pump: {flow_ml_min: 500}
    controller: {kind: bangbang}
    observer: none
    branches:
      - {valve: 0, patches: [{name: a1, sensors: {pipe: board1/ch1}, target_c: 30},
                             {name: a2, sensors: {pipe: board1/ch2}, target_c: 30}]}
      - {valve: 1, patches: [{name: b1, sensors: {pipe: board1/ch3}, target_c: 30},
                             {name: b2, sensors: {pipe: board1/ch4}, target_c: 30}]}
      - {valve: 2, patches: [{name: c1, sensors: {pipe: board1/ch5}, target_c: 30}]}
      - {valve: 3, patches: [{name: d1, sensors: {pipe: board1/ch6}, target_c: 30}]}
scenario:
  touches:
    - {patch: a2, onset_s: 31.37, duration_s: 40, kind: grasp, skin_c: 35}
    - {patch: c1, onset_s: 52.05, duration_s: 3.3, kind: touch, ramp_s: 1.2}
    - {patch: d1, onset_s: 80, duration_s: 20, kind: grasp, skin_c: 20}
"""


def drive_unevenly(step_s: str, seed: int) -> object:
    """A parameter set unlike the presets', touches, and what a real-time host does: reads at
    uneven intervals, the setpoint, pump and valves changing every few seconds."""
    layout = parse_layout(FOUR_BRANCHES.replace("STEP", f"internal_step_s: {step_s}"), "<exact>")
    dev = Skin(layout).devices["board1"]
    dev.apply_scenario(layout.scenario)
    rng = np.random.default_rng(seed)
    t, command = 0.0, BoardCommand(40.0, True, 100.0, 0b1111)
    while t < 120.0:
        t += float(rng.uniform(0.05, 0.16))
        if rng.random() < 0.03:
            command = BoardCommand(float(rng.uniform(5, 50)), bool(rng.random() < 0.9), float(rng.uniform(20, 100)),
                                   int(rng.integers(0, 16)))
        dev.read(t)
        dev.write(command, t)
        dev.heartbeat(t, True)
    return dev


@pytest.mark.parametrize("seed", [1, 2])
def test_uneven_reads_switches_and_touches_keep_the_energy_balance_and_do_not_depend_on_the_step(seed):
    coarse, fine = drive_unevenly("1.0", seed), drive_unevenly("0.01", seed)
    for dev in (coarse, fine):
        balance = dev.net.energy_balance()
        assert balance.contact_in_j > 1.0 and abs(balance.peltier_in_j) > 100.0  # heat really moved
        assert balance.relative_error < 1e-9
    # the same inputs at the same times: what differs is only where a ramping contact's
    # conductance is sampled (every 20 ms against every 10 ms) and the millisecond the plate
    # stops slewing is rounded to; the default preset's heating and cooling resistances are equal
    difference = np.abs(coarse.net.T - fine.net.T).max()
    assert difference < 2e-3  # a fifth of the sensors' resolution
    assert coarse.net.contact_energy_j == pytest.approx(fine.net.contact_energy_j, rel=1e-3)


def test_a_touch_elsewhere_on_the_same_branch_is_not_served_the_first_touchs_matrices():
    net = network("default")
    g = np.zeros(net.n_patches)
    for patch in (0, 2):  # the same conductance on the first, then on the last patch of branch 0
        touch_g = g.copy()
        touch_g[patch] = 0.2
        before, plate = net.T.copy(), net.plate_c
        heating = plate >= before[net.tank]
        idx = np.array([patch])
        m = net._augmented("lag", heating, net.flow_scale(100.0), (0, 1), idx, touch_g[idx], 34.0 * touch_g[idx])
        z = np.concatenate([before, [plate, plate, 0.0, 0.0, 0.0, 1.0]])
        expected = (sla.expm(0.1 * m.toarray()) @ z)[:net.size]
        net.step(0.1, plate, True, 100.0, (0, 1), touch_g, 34.0 * touch_g)
        assert np.abs(net.T - expected).max() < 1e-11
