"""The ``bangbang`` controller: the prototype's scheme, generalised to many patches.

The pump runs while some branch needs heat (heating) or cold (cooling) and stops when
every patch has reached its target; a branch's valve opens when its patches are further
than ``hysteresis_c`` from target in the loop's direction and closes when they reach it.
The Peltier setpoint comes from a PI loop on the weighted mean error, with the mean
target as feed-forward, clamped to the loop's Peltier limits (integration stops while
clamped, so the integrator does not wind up).
"""

from __future__ import annotations

import numpy as np

from skinframe import hookimpl
from skinframe.plugin.interfaces import Controller, ControllerContext
from skinframe.plugin.registry import KindRegistry
from skinframe.plugin.schema import Field
from skinframe.records import LoopCommand, LoopState

SCHEMA = {
    "kp": Field(float, 3.0, min=0, max=100, doc="Peltier setpoint degC per degC of mean error"),
    "ki_per_s": Field(float, 0.005, min=0, max=10, doc="integral gain, per second"),
    "hysteresis_c": Field(float, 0.2, min=0, max=5, doc="a valve reopens this far from target"),
}


class BangBang(Controller):
    """Pump and valves bang-bang to each branch's target; PI on the Peltier setpoint."""

    def __init__(self, context: ControllerContext) -> None:
        super().__init__(context)
        loop = context.loop
        self.branch_of = np.array([p.branch for p in loop.patches])
        self.weights = np.array([p.weight for p in loop.patches])
        self.n_branches = len(loop.branches)
        self.reset()

    def reset(self) -> None:
        self.valve_open = np.zeros(self.n_branches, dtype=bool)
        self.integral = 0.0
        self.heating = True

    def plan(self, state: LoopState) -> LoopCommand:
        o, loop = self.context.options, self.context.loop
        ok = state.valid & np.isfinite(state.controlled_c)
        if not ok.any():
            return LoopCommand.safe(self.n_branches)
        error = np.where(ok, state.target_c - state.controlled_c, 0.0)
        w = np.where(ok, self.weights, 0.0)
        mean_error = float(w @ error / w.sum())
        h = o["hysteresis_c"]
        if abs(mean_error) > h:
            self.heating = mean_error > 0
        sign = 1.0 if self.heating else -1.0
        branch_w = np.bincount(self.branch_of, w, self.n_branches)
        branch_error = sign * np.bincount(self.branch_of, w * error, self.n_branches) / np.maximum(branch_w, 1e-12)
        self.valve_open = np.where(branch_error > h, True, np.where(branch_error <= 0, False, self.valve_open))
        self.valve_open &= branch_w > 0
        mean_target = float(w @ state.target_c / w.sum())
        unclamped = mean_target + o["kp"] * mean_error + o["ki_per_s"] * self.integral
        setpoint = min(max(unclamped, loop.peltier.min_c), loop.peltier.max_c)
        if setpoint == unclamped or (unclamped > setpoint) != (mean_error > 0):
            self.integral += mean_error * self.context.period_s
        pump = loop.pump.run_duty_pct if self.valve_open.any() else 0.0
        return LoopCommand(setpoint, True, pump, self.valve_open.astype(float))


@hookimpl
def skinframe_register_kinds(registry: KindRegistry) -> None:
    registry.add_controller("bangbang", BangBang, SCHEMA)
