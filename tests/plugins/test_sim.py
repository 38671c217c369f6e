"""The simulated device: energy balance, analytic steady states, determinism, step-test
identification, and the board behaviour it shares with the reference board."""

from __future__ import annotations

import numpy as np
import pytest

from skinframe.config.reader import load_layout, parse_layout
from skinframe.engine.clocks import SimulatedClock
from skinframe.engine.skin import Skin
from skinframe.lab.bench.replay import with_observer
from skinframe.records import BoardCommand, ChannelStatus
from skinframe.spec import FaultInjection
from skinframe.thermal import flow_capacity_w_k
from skinframe_plugins.sim.presets import PRESETS
from tests.helpers.common import CONFIGS, ONE_PATCH, dedent


def device(text: str = ONE_PATCH, name: str = "board1"):
    skin = Skin(parse_layout(dedent(text)))
    return skin.devices[name]


def drive(dev, until_s: float, command: BoardCommand, start_s: float = 0.0, tick_s: float = 0.1) -> float:
    """Send ``command`` with heartbeats every tick from ``start_s`` to ``until_s``; returns the end time."""
    t = start_s
    for k in range(int(round((until_s - start_s) / tick_s)) + 1):
        t = start_s + k * tick_s
        dev.read(t)
        dev.write(command, t)
        dev.heartbeat(t, True)
    return t


HEAT = BoardCommand(35.0, True, 100.0, 0b1)


@pytest.mark.slow
def test_energy_balances_over_twenty_minutes_with_contacts():
    layout = with_observer(load_layout(CONFIGS / "forearm.yaml"), None)  # the plant's balance: no observer needed
    touches = dedent("""
        touches:
          - {patch: arm.upper.front, onset_s: 300, duration_s: 60, kind: grasp}
          - {patch: arm.lower.side, onset_s: 700, duration_s: 120, kind: grasp, skin_c: 35}
          - {patch: arm.wrist.top, onset_s: 1000, duration_s: 30, kind: touch}
    """)
    from skinframe.config.scenario import read_scenario
    from skinframe.config.validate import Validator
    from skinframe.config.yamlsrc import load_located
    v = Validator("<t>")
    extra = read_scenario(load_located(touches, "<t>"), v, "", layout, "<t>")
    assert not v.issues
    skin = Skin(layout, scenario=extra)
    skin.run(1200.0, clock=SimulatedClock(layout.tick_s))
    balance = skin.devices["board1"].net.energy_balance()
    assert balance.contact_in_j > 100.0  # the grasps really put heat in
    assert abs(balance.peltier_in_j) > 1e4
    assert balance.relative_error < 0.01
    assert balance.relative_error < 1e-9  # the accounting is exact, not merely within 1 %


@pytest.mark.slow
def test_paper_steady_state_matches_the_analytic_network():
    dev = device(ONE_PATCH.replace("{kind: sim, seed: 3}", "{kind: sim, seed: 3, preset: paper, noise_c: 0}"))
    drive(dev, 8000.0, BoardCommand(40.0, True, 100.0, 1), tick_s=0.4)
    p, ta, tp = PRESETS["paper"], 22.0, 40.0
    # Plate at 40 (steady): tank and pipe balances with the cover a dead end (T_c = T_w).
    g_pt, g_ta, g_w, g_aw = 1 / p.r_plate_tank_k_w, 1 / p.r_tank_amb_k_w, 1 / p.r_w_k_w, 1 / p.r_pipe_amb_k_w
    a = np.array([[g_pt + g_ta + g_w, -g_w], [-g_w, g_w + g_aw]])
    b = np.array([g_pt * tp + g_ta * ta, g_aw * ta])
    tank, pipe = np.linalg.solve(a, b)
    true = dev.true_temperatures()
    assert true["plate"][0] == pytest.approx(tp, abs=1e-6)
    assert true["tank"][0] == pytest.approx(tank, abs=1e-3)
    assert true["pipe"][0] == pytest.approx(pipe, abs=1e-3)
    assert true["cover"][0] == pytest.approx(pipe, abs=1e-3)


def test_default_steady_state_matches_the_analytic_loop():
    dev = device(ONE_PATCH.replace("{kind: sim, seed: 3}", "{kind: sim, seed: 3, noise_c: 0}"))
    drive(dev, 6000.0, BoardCommand(35.0, True, 100.0, 1), tick_s=0.4)
    p, ta, tp = PRESETS["default"], 22.0, 35.0
    m = flow_capacity_w_k(300.0)
    n = p.tube_segments
    g_seg = 1 / (p.tube_r_amb_k_w * n)
    g_c = 1 / p.r_pipe_cover_k_w
    g_ca = 1 / p.r_cover_amb_k_w
    g_cover_path = 1 / (1 / g_c + 1 / g_ca)  # pipe -> cover -> ambient in series

    def through(t_in: float, g_loss: float) -> float:  # a well-mixed node in plug flow
        return (m * t_in + g_loss * ta) / (m + g_loss)

    def around(t_tank: float) -> float:  # temperature returning to the tank
        t = t_tank
        for _ in range(n):
            t = through(t, g_seg)
        t = through(t, 1 / p.r_pipe_amb_k_w + g_cover_path)
        for _ in range(n):
            t = through(t, g_seg)
        return t

    # around() is affine in the tank temperature; solve the tank's balance for it.
    r0, r1 = around(0.0), around(1.0) - around(0.0)
    g_pt, g_ta = 1 / p.r_plate_tank_k_w, 1 / p.r_tank_amb_k_w
    tank = (g_pt * tp + g_ta * ta + m * r0) / (g_pt + g_ta + m - m * r1)
    true = dev.true_temperatures()
    assert true["tank"][0] == pytest.approx(tank, abs=2e-3)
    t_in = tank
    for _ in range(n):
        t_in = through(t_in, g_seg)
    pipe = through(t_in, 1 / p.r_pipe_amb_k_w + g_cover_path)
    assert true["pipe"][0] == pytest.approx(pipe, abs=2e-3)
    assert true["cover"][0] == pytest.approx(ta + (pipe - ta) * g_cover_path / g_ca, abs=2e-3)


def _telemetry(seed: int) -> np.ndarray:
    layout = load_layout(CONFIGS / "forearm.yaml")
    from skinframe.cli.run import with_seed
    skin = Skin(layout)
    skin = Skin(with_seed(layout, seed, skin.plugins), skin.plugins)
    rows = []
    skin.run(150.0, clock=SimulatedClock(layout.tick_s),
             on_tick=lambda info: rows.append(np.concatenate([s.controlled_c for s in info.states.values()])))
    return np.array(rows)


@pytest.mark.slow
def test_deterministic_for_a_seed():
    a, b, c = _telemetry(11), _telemetry(11), _telemetry(12)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_step_test_identifies_table1_range():
    from skinframe.lab.bench.sim import step_test
    cover, _ = step_test("default", duration_s=2500.0)
    assert 300.0 <= cover.tau_s <= 700.0
    assert 20.0 <= cover.dead_time_s <= 60.0
    assert cover.ok and cover.nrmse < 0.01


def test_paper_preset_uses_table1():
    p = PRESETS["paper"]
    assert (p.c_tank_j_k, p.c_pipe_j_k, p.c_cover_j_k) == (1152.57, 197.41, 0.40)
    assert (p.r_plate_tank_k_w, p.r_w_k_w, p.r_w_cool_k_w, p.r_pipe_cover_k_w, p.r_pipe_cover_cool_k_w,
            p.r_pipe_amb_k_w) == (0.09, 6.00, 5.56, 120.12, 30.03, 2.1)


@pytest.mark.slow
def test_closed_valve_takes_its_branch_out_of_the_flow():
    layout = dedent("""
        skin: two
        devices: {b: {kind: sim, noise_c: 0}}
        loops:
          l:
            actuator: b
            peltier: {min_c: 10, max_c: 40}
            pump: {flow_ml_min: 300}
            controller: {kind: bangbang}
            patches:
              - {name: open, valve: 0, sensors: {pipe: b/ch1}, target_c: 30}
              - {name: shut, valve: 1, sensors: {pipe: b/ch2}, target_c: 30}
    """)
    dev = device(layout, "b")
    drive(dev, 600.0, BoardCommand(38.0, True, 100.0, 0b01))
    pipes = dev.true_temperatures()["pipe"]
    assert pipes[0] > 30.0
    assert pipes[1] < 22.5  # no flow reached it; only conduction to ambient


def test_transport_dead_time_delays_the_inlet():
    text = ONE_PATCH.replace("sensors: {pipe: board1/ch1, surface: board1/ch2}",
                             "sensors: {pipe: board1/ch1, surface: board1/ch2, inlet: board1/ch3}")
    dev = device(text.replace("{kind: sim, seed: 3}", "{kind: sim, seed: 3, noise_c: 0, quantum_c: 0}"))
    drive(dev, 100.0, BoardCommand(22.0, True, 100.0, 1))
    tank0 = dev.read(100.0).values[0]
    drive(dev, 200.0, BoardCommand(40.0, True, 100.0, 1), start_s=100.1)
    frame = dev.read(200.0)
    assert frame.values[0] - tank0 > 1.0  # the tank warmed
    assert frame.values[3] < frame.values[0]  # the inlet lags it by the supply tube


def test_heartbeat_loss_puts_the_board_in_its_safe_state_and_clear_fault_leaves_it():
    dev = device()
    drive(dev, 5.0, HEAT)
    assert dev.applied == HEAT
    dev.read(5.4)
    assert dev.applied == HEAT and dev.status().fault_flags == 0
    dev.read(5.6)  # 0.6 s after the last heartbeat
    assert dev.applied == BoardCommand.safe()
    assert dev.status().fault_flags & 0x01
    assert dev.status().pump_duty_pct == 0.0 and dev.status().flow_ml_min == 0.0
    dev.heartbeat(6.0, True)
    dev.write(HEAT, 6.0)
    assert dev.applied == BoardCommand.safe()  # heartbeats alone do not leave the safe state
    dev.write(BoardCommand(35.0, True, 100.0, 1, clear_fault=True), 6.1)
    assert dev.applied.pump_duty_pct == 100.0 and dev.status().fault_flags == 0


def test_a_longer_watchdog_holds_the_outputs_until_its_own_deadline():
    dev = device(ONE_PATCH.replace("seed: 3}", "seed: 3, watchdog_s: 1.5}"))
    drive(dev, 5.0, HEAT)
    dev.read(6.4)
    assert dev.applied == HEAT and dev.status().fault_flags == 0
    dev.read(6.6)
    assert dev.applied == BoardCommand.safe() and dev.watchdog_fired_s == pytest.approx(6.5)


def test_out_of_range_command_is_ignored_and_flagged():
    dev = device()
    drive(dev, 1.0, HEAT)
    dev.write(BoardCommand(75.0, True, 100.0, 1), 1.1)
    assert dev.applied == HEAT and dev.status().fault_flags & 0x10
    dev.write(BoardCommand(30.0, True, 120.0, 1), 1.2)
    assert dev.applied == HEAT


def test_sensor_noise_quantisation_and_faults():
    text = ONE_PATCH.replace("{kind: sim, seed: 3}", "{kind: sim, seed: 3, noise_c: 0.05, quantum_c: 0.01}")
    dev = device(text)
    dev.inject_fault(FaultInjection("board1", 1, "open", 10.0, 5.0))
    dev.inject_fault(FaultInjection("board1", 2, "dropout", 20.0, None))
    values = []
    for k in range(100):
        frame = dev.read(k * 0.1)
        values.append(frame.values[2])
    assert 0.03 < np.std(values) < 0.07
    assert np.allclose(np.round(np.array(values) / 0.01) * 0.01, values)
    frame = dev.read(12.0)
    assert frame.status[1] == ChannelStatus.OPEN_CIRCUIT and np.isnan(frame.values[1])
    assert dev.read(16.0).status[1] == ChannelStatus.OK
    dev.read(20.0)
    stamp = dev.read(19.9).stamp[2]
    frame = dev.read(25.0)
    assert frame.stamp[2] == stamp  # no new samples from a dropped-out channel
    assert frame.stamp[1] == pytest.approx(25.0)


def test_stuck_channel_keeps_its_value():
    dev = device()
    dev.inject_fault(FaultInjection("board1", 2, "stuck", 1.0, None))
    dev.read(0.9)
    stuck = dev.read(1.0).values[2]
    drive(dev, 200.0, HEAT, start_s=1.1)
    frame = dev.read(200.0)
    assert frame.values[2] == stuck and frame.status[2] == ChannelStatus.OK
    assert dev.true_temperatures()["cover"][0] > stuck + 0.5


def test_touch_heats_the_cover():
    text = ONE_PATCH + dedent("""
        scenario:
          touches: [{patch: arm.front, onset_s: 10, duration_s: 30, kind: grasp, skin_c: 34}]
    """)
    layout = parse_layout(dedent(text))
    skin = Skin(layout)
    dev = skin.devices["board1"]
    dev.apply_scenario(layout.scenario)
    drive(dev, 9.0, BoardCommand.safe())
    before = dev.true_temperatures()["cover"][0]
    drive(dev, 40.0, BoardCommand.safe(), start_s=9.1)
    assert dev.true_temperatures()["cover"][0] > before + 0.5
    assert dev.net.contact_in_j > 0


def test_touches_after_quiet_stretches_each_heat_the_cover_and_only_while_they_last():
    """The device skips its touch table between touches: a later touch, after minutes of none,
    must still be felt, and nothing between them."""
    text = ONE_PATCH + dedent("""
        scenario:
          touches: [{patch: arm.front, onset_s: 10, duration_s: 10, kind: grasp, skin_c: 34},
                    {patch: arm.front, onset_s: 200, duration_s: 10, kind: grasp, skin_c: 34}]
    """)
    layout = parse_layout(dedent(text))
    dev = Skin(layout).devices["board1"]
    dev.apply_scenario(layout.scenario)
    energy = []
    for until in (9.0, 25.0, 195.0, 215.0, 300.0):
        drive(dev, until, BoardCommand.safe(), start_s=0.0 if not energy else energy[-1][0] + 0.1)
        energy.append((until, float(dev.net.contact_in_j)))
    assert energy[0][1] == 0.0
    assert energy[1][1] > 1.0  # the first touch
    assert energy[2][1] == energy[1][1]  # nothing between
    assert energy[3][1] > energy[2][1] + 1.0  # the second, three minutes later
    assert energy[4][1] == energy[3][1]
