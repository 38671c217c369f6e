"""The ``paper-mpc`` controller: the prototype's single-patch MPC, faithfully.

Model (eq. 5-7): ``T_c(k) = a T_c(k-1) + (1-a) K T_p(k-1-L_d/t_s)`` with
``a = R_com C_com / (R_com C_com + t_s)``, the heat or cool parameter set chosen by the
sign of the needed change; the offset ``q_a`` of eq. 5 is estimated online as an output
disturbance. Cost (eq. 6): ``sum W1 (T_c_hat - T_cmd)^2 + W2 T_p^2`` over the horizon,
``T_min <= T_p <= T_max``, solved with qpsolvers' clarabel backend every period. The pump
is bang-bang: it stops when the cover reaches its command and restarts when it has
drifted ``hysteresis_c`` away. With several patches on the loop it controls their
weighted mean (the prototype had one).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from skinframe.plugin.interfaces import Controller, ControllerContext
from skinframe.records import LoopCommand, LoopState

from .model import block_matrix, discretise, forced_matrix, horizon_and_blocks
from .multi import Plan, PlanFallback, backend_settings, models_per_mode
from .predictor import PatchPredictor
from .qp import Solution, make_backend


class PaperMPC(Controller):
    """The prototype's MPC (see module doc)."""

    def __init__(self, context: ControllerContext) -> None:
        super().__init__(context)
        o, loop = context.options, context.loop
        self.ts = ts = context.period_s
        self.horizon, self.lengths = horizon_and_blocks(o["horizon_s"], o["blocks"], ts)
        self.weights = np.array([p.weight for p in loop.patches])
        heat, cool = models_per_mode(
            context, lambda mode: discretise(mode.tau_s, mode.dead_time_s, mode.gain, ts, method="paper"))
        self.predictor = PatchPredictor(heat, cool, np.zeros(len(loop.patches), dtype=int), 1, o["disturbance_gain"])
        blocking = block_matrix(self.lengths)
        self.condensed = {True: [forced_matrix(m, self.horizon) @ blocking for m in heat],
                          False: [forced_matrix(m, self.horizon) @ blocking for m in cool]}
        self.backend = make_backend(o["solver"], False, backend_settings(o))
        self.fallback = PlanFallback(self, ts, self.lengths, o["fallback_s"])
        self.heat_set = True
        self.pump_on = True

    def reset(self) -> None:
        self.predictor.started = False
        self.fallback.plan = None
        self.pump_on = True

    def prepare(self) -> None:
        self.backend.prepare()

    def plan(self, state: LoopState) -> LoopCommand:
        o, loop = self.context.options, self.context.loop
        branches = len(loop.branches)
        valid = state.valid & np.isfinite(state.controlled_c)
        if not valid.any():
            return LoopCommand.safe(branches)
        w = np.where(valid, self.weights, 0.0)
        y = np.where(valid, state.controlled_c, 0.0)
        r = state.target_c
        error = float(w @ (r - y) / w.sum())
        if abs(error) > o["hysteresis_c"]:
            self.heat_set = error > 0
        cmd = state.last_command
        pumping = cmd.pump_duty_pct > 0 and cmd.peltier_enable and math.isfinite(cmd.peltier_setpoint_c)
        # While the pump is off the patch is not driven: record the input that holds the model.
        if pumping or not self.predictor.started:
            applied = np.array([cmd.peltier_setpoint_c if pumping else state.peltier_c])
        else:
            applied = self.predictor.holding_input(self.heat_set)
        held = state.peltier_c if math.isfinite(state.peltier_c) else float(w @ y / w.sum())
        self.predictor.update(y, valid, applied, self.heat_set, initial_input=held)
        # bang-bang pump: stop at the command, restart after drifting hysteresis_c away
        reached = error <= 0 if self.heat_set else error >= 0
        if self.pump_on and reached:
            self.pump_on = False
        elif not self.pump_on and abs(error) > o["hysteresis_c"]:
            self.pump_on = True
        free = self.predictor.free(self.heat_set, self.horizon)
        mats = self.condensed[self.heat_set]
        lengths = self.lengths.astype(float)
        P = 2 * o["w2"] * np.diag(lengths)
        q = np.zeros(len(lengths))
        for j in np.flatnonzero(valid):
            P += 2 * o["w1"] * w[j] * mats[j].T @ mats[j]
            q += 2 * o["w1"] * w[j] * mats[j].T @ (free[j] - r[j])
        n = len(lengths)
        G = sp.csc_matrix(np.vstack([np.eye(n), -np.eye(n)]))
        h = np.concatenate([np.full(n, loop.peltier.max_c), np.full(n, -loop.peltier.min_c)])
        try:
            solution: Solution = self.backend.solve(sp.csc_matrix(np.triu(P)), q, G, h)
        except Exception as exc:
            return self.fallback.failed(state.t, f"QP solve raised {type(exc).__name__}: {exc}", branches,
                                        loop.pump.run_duty_pct)
        if solution.z is None:
            return self.fallback.failed(state.t, f"QP solve failed ({solution.status})", branches,
                                        loop.pump.run_duty_pct)
        open_ = np.ones((branches, n))
        self.fallback.succeeded(Plan(state.t, solution.z.copy(), open_))
        pump = loop.pump.run_duty_pct if self.pump_on else 0.0
        return LoopCommand(float(solution.z[0]), True, pump, np.ones(branches))
