"""Valve modulation, FOPDT identification, telemetry files."""

from __future__ import annotations

import numpy as np
import pytest

from skinframe.config import parse_layout
from skinframe.identify import fit_fopdt, fopdt_response
from skinframe.session import Skin
from skinframe.telemetry import TelemetryRecorder
from skinframe.valves import ValveModulator

from conftest import ONE_PATCH


def test_valve_duty_becomes_on_off_timing():
    mod = ValveModulator(np.array([0, 3]), period_s=10.0)
    masks = [mod.mask(np.array([0.3, 1.0]), k * 0.1) for k in range(1000)]
    open0 = np.mean([m & 1 for m in masks])
    assert open0 == pytest.approx(0.3, abs=0.01)
    assert all(m & 0b1000 for m in masks)  # duty 1: always open, no switching
    assert mod.mask(np.array([0.0, 0.0]), 3.0) == 0
    wide = ValveModulator(np.array([5, 70, 500]))
    assert wide.mask(np.ones(3), 0.0) == (1 << 5) | (1 << 70) | (1 << 500)


def test_fopdt_fit_recovers_known_parameters():
    t = np.arange(0, 3000, 1.0)
    y = fopdt_response(t, 22.0, 5.0, 10.0, 0.8, 450.0, 42.0) + np.random.default_rng(0).normal(0, 0.01, t.size)
    fit = fit_fopdt(t, y, 5.0, 10.0)
    assert fit.gain == pytest.approx(0.8, rel=0.01)
    assert fit.tau_s == pytest.approx(450.0, rel=0.03)
    assert fit.dead_time_s == pytest.approx(42.0, abs=3.0)


def test_telemetry_loads_in_one_line(tmp_path):
    skin = Skin(parse_layout(ONE_PATCH))
    path = tmp_path / "run.csv"
    summary = skin.run(30.0, recorder=TelemetryRecorder(path, skin.loops))
    data = np.genfromtxt(path, delimiter=",", names=True, deletechars="")
    assert len(data) == summary.ticks == 301
    assert data["t_s"][-1] == pytest.approx(30.0)
    assert data["arm.front.target_c"][0] == 30.0
    assert np.all(data["arm.pump_duty_pct"][:50] == 100.0)  # below target: pump on
    assert data["arm.front.surface_c"][-1] > data["arm.front.surface_c"][0]


def test_bangbang_opens_valves_of_branches_short_of_target_only():
    from skinframe.types import LoopCommand, LoopState
    text = ONE_PATCH.replace(
        "      - name: arm.front\n        valve: 0\n        sensors: {pipe: board1/ch1, surface: board1/ch2}\n        target_c: 30\n",
        "      - {name: a, valve: 0, sensors: {pipe: board1/ch1, surface: board1/ch2}, target_c: 30}\n"
        "      - {name: b, valve: 1, sensors: {pipe: board1/ch3, surface: board1/ch4}, target_c: 30}\n")
    ctrl = Skin(parse_layout(text)).loops[0].controller

    def state(a: float, b: float, ta: float = 30.0, tb: float = 30.0) -> LoopState:
        m = np.array([a, b])
        return LoopState(t=0.0, tank_c=25.0, peltier_c=25.0, pump_duty_pct=0.0, flow_ml_min=0.0, fault_flags=0,
                         pipe_c=m, surface_c=m, inlet_c=np.full(2, np.nan), target_c=np.array([ta, tb]),
                         controlled_c=m, valid=np.ones(2, bool), heat_flow_w=np.zeros(2),
                         contact=np.zeros(2, bool), last_command=LoopCommand.safe(2))

    heat = ctrl.plan(state(25.0, 30.5))  # a is short of its target, b is past it
    assert heat.valve_duty.tolist() == [1.0, 0.0] and heat.pump_duty_pct == 100.0
    assert heat.peltier_enable and heat.peltier_setpoint_c > 30.0
    done = ctrl.plan(state(30.05, 30.1))  # both reached their targets: valves close, the pump stops
    assert done.valve_duty.tolist() == [0.0, 0.0] and done.pump_duty_pct == 0.0
    cool = ctrl.plan(state(25.0, 25.0, 20.0, 24.95))  # cooling: a is above its target, b is at it
    assert cool.valve_duty.tolist() == [1.0, 0.0] and cool.peltier_setpoint_c < 25.0


def test_status_line_shows_time_temperatures_targets_and_events(capsys):
    from skinframe.bus import FaultEvent
    from skinframe.cli import StatusLine
    from skinframe.scheduler import TickInfo
    skin = Skin(parse_layout(ONE_PATCH))
    skin.run(1.0)
    line = StatusLine(skin, enabled=True)
    line.event(FaultEvent(1.0, "safety", "pipe sensor board1/ch1 of patch 'arm.front': open circuit", "arm",
                          ("arm.front",), True, seq=7))
    line.tick(TickInfo(10, 1.0))
    err = capsys.readouterr().err
    assert "#7 fault loop arm: pipe sensor board1/ch1 of patch 'arm.front': open circuit (safety)" in err
    assert "t      1.0 s" in err and "arm.front 22.0" in err and "/30" in err and "events 1" in err
