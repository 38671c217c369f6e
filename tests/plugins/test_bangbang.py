"""The bangbang controller's valve, pump and Peltier logic."""

from __future__ import annotations

import numpy as np

from skinframe.config.reader import parse_layout
from skinframe.engine.skin import Skin
from tests.helpers.common import ONE_PATCH


def test_bangbang_opens_valves_of_branches_short_of_target_only():
    from skinframe.records import LoopCommand, LoopState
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
