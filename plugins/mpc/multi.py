"""The ``mpc`` controller: one shared water loop, every patch at once.

It plans the Peltier setpoint trajectory and the drive of every branch over the horizon
(see :mod:`.qp`), tracking each patch's target with its weight under its own heat or
cool model and dead time. The first planned setpoint and valve duties are applied; the
duty is the planned drive over the supply-to-ambient difference. A solve that fails
never raises into the tick: the previous plan is followed while it is recent, then the
loop gets a safe command; each failure is reported as a fault event.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from skinframe.interfaces import Controller, ControllerContext
from skinframe.schema import Field
from skinframe.types import LoopCommand, LoopState

from .model import DiscreteFOPDT, block_matrix, discretise, forced_matrix, horizon_and_blocks
from .predictor import PatchPredictor
from .qp import LoopQP, make_backend

SOLVER_SCHEMA = {
    "horizon_s": Field(float, 600.0, min=1, max=7200, doc="prediction horizon"),
    "blocks": Field(int, 10, min=1, max=500, doc="move blocks over the horizon (short ones first)"),
    "disturbance_gain": Field(float, 0.3, min=0.001, max=1, doc="filter gain of the offset estimate, per period"),
    "solver": Field(str, "clarabel", doc="clarabel, or any qpsolvers backend by name (piqp, ...)"),
    "in_place": Field(bool, True, doc="clarabel: one persistent solver updated in place"),
    "max_iter": Field(int, 50, min=1, max=1000, doc="solver iteration limit"),
    "iterative_refinement": Field(bool, True, doc="clarabel's iterative refinement (off is faster)"),
    "fallback_s": Field(float, 10.0, min=0, max=3600, doc="follow the last good plan this long after a failed solve"),
}

SCHEMA = {
    **SOLVER_SCHEMA,
    "move_weight": Field(float, 0.2, min=0, max=1e6, doc="cost of Peltier setpoint changes, per degC^2"),
    "throttle_weight": Field(float, 1e-4, min=0, max=1e6,
                             doc="cost of water hotter (colder) than a branch needs, per degC^2 and period"),
    "ambient_c": Field(float, 22.0, min=-10, max=45, doc="ambient temperature the drives are measured from"),
    "mode_hysteresis_c": Field(float, 0.1, min=0, max=5, doc="error needed to switch heat/cool model sets"),
}


@dataclass
class Plan:
    """A solved plan: when, and per block its setpoint and branch duties."""

    t: float
    setpoints: np.ndarray
    duties: np.ndarray


def backend_settings(options: dict[str, Any] | Any) -> dict[str, Any]:
    """clarabel settings from the controller options."""
    return {"max_iter": options["max_iter"], "iterative_refinement_enable": options["iterative_refinement"]}


class PlanFallback:
    """Keeps the last good plan and what to do when a solve fails."""

    def __init__(self, controller: Controller, period_s: float, lengths: np.ndarray, fallback_s: float) -> None:
        self.controller = controller
        self.period_s = period_s
        self.starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]) * period_s
        self.fallback_s = fallback_s
        self.plan: Plan | None = None
        self.failures = 0

    def succeeded(self, plan: Plan) -> None:
        self.plan = plan
        self.failures = 0

    def failed(self, t: float, why: str, branches: int, pump_pct: float) -> LoopCommand:
        """The command after a failed solve: the last plan shifted, or the safe command."""
        self.failures += 1
        plan = self.plan
        if plan is not None and t - plan.t <= self.fallback_s:
            k = int(np.searchsorted(self.starts, t - plan.t, side="right") - 1)
            self.controller.report_fault(f"{why}; following the plan of {t - plan.t:.0f} s ago")
            duty = plan.duties[:, k]
            return LoopCommand(float(plan.setpoints[k]), True, pump_pct if duty.max() > 0.02 else 0.0, duty)
        self.controller.report_fault(f"{why}; no recent plan: safe command")
        return LoopCommand.safe(branches)


def patch_models(context: ControllerContext, ts: float,
                 method: str = "zoh") -> tuple[list[DiscreteFOPDT], list[DiscreteFOPDT]]:
    """Heat and cool discrete models of every patch of the loop."""
    heat: list[DiscreteFOPDT] = []
    cool: list[DiscreteFOPDT] = []
    for p in context.loop.patches:
        for mode, out in ((p.model.heat, heat), (p.model.cool, cool)):
            out.append(discretise(mode.tau_s, mode.dead_time_s, mode.gain, ts, method))
    return heat, cool


class MultiPatchMPC(Controller):
    """Peltier trajectory and branch drives for every patch of a shared loop (see module doc)."""

    def __init__(self, context: ControllerContext) -> None:
        super().__init__(context)
        o, loop = context.options, context.loop
        self.ts = ts = context.period_s
        self.horizon, self.lengths = horizon_and_blocks(o["horizon_s"], o["blocks"], ts)
        self.nb = len(self.lengths)
        self.n_branches = len(loop.branches)
        self.branch_of = np.array([p.branch for p in loop.patches])
        self.weights = np.array([p.weight for p in loop.patches])
        heat, cool = patch_models(context, ts)
        self.predictor = PatchPredictor(heat, cool, self.branch_of, self.n_branches, o["disturbance_gain"])
        blocking = block_matrix(self.lengths)
        self.model_keys: dict[bool, np.ndarray] = {}
        self.condensed: dict[bool, np.ndarray] = {}  # per set: (unique models, H, nb)
        self.gram: dict[bool, np.ndarray] = {}  # per set: (unique models, nb, nb)
        for key, models in ((True, heat), (False, cool)):
            unique: dict[DiscreteFOPDT, int] = {}
            idx = np.array([unique.setdefault(m, len(unique)) for m in models])
            mats = np.stack([forced_matrix(m, self.horizon) @ blocking for m in unique])
            self.model_keys[key], self.condensed[key] = idx, mats
            self.gram[key] = np.einsum("khi,khj->kij", mats, mats)
        self.qp = LoopQP(self.lengths, self.n_branches, ts)
        self.backend = make_backend(o["solver"], o["in_place"], backend_settings(o))
        self.fallback = PlanFallback(self, ts, self.lengths, o["fallback_s"])
        self.heating = True
        self.heat_set = True
        self.last_solution: Any = None

    def reset(self) -> None:
        self.predictor.started = False
        self.fallback.plan = None

    # --- one period -----------------------------------------------------------------

    def _applied_drive(self, state: LoopState, ambient: float) -> np.ndarray:
        cmd = state.last_command
        if cmd.peltier_enable and math.isfinite(cmd.peltier_setpoint_c):
            supply = cmd.peltier_setpoint_c
        else:
            supply = state.peltier_c if math.isfinite(state.peltier_c) else ambient
        flowing = 1.0 if cmd.pump_duty_pct > 0 else 0.0
        return np.asarray(cmd.valve_duty, dtype=float) * flowing * (supply - ambient)

    def plan(self, state: LoopState) -> LoopCommand:
        o, loop = self.context.options, self.context.loop
        amb = o["ambient_c"]
        valid = state.valid & np.isfinite(state.controlled_c)
        if not valid.any():
            return LoopCommand.safe(self.n_branches)
        w = np.where(valid, self.weights, 0.0)
        y = np.where(valid, state.controlled_c - amb, 0.0)
        r = state.target_c - amb
        mean_error = float(w @ (r - y) / w.sum())
        if abs(mean_error) > o["mode_hysteresis_c"]:
            self.heat_set = mean_error > 0
        self.predictor.update(y, valid, self._applied_drive(state, amb), self.heat_set)
        previous = state.last_command.peltier_setpoint_c if state.last_command.peltier_enable else state.peltier_c
        if not math.isfinite(previous):
            previous = amb
        previous = min(max(previous, loop.peltier.min_c), loop.peltier.max_c)
        mean_target = float(w @ r / w.sum())
        if abs(mean_target) > o["mode_hysteresis_c"]:
            # Switch mode only once the rate-limited Peltier can reach the other side of
            # ambient; until then the plan brings it there with the valves closing.
            step = loop.peltier.rate_c_s * self.ts
            wanted = mean_target > 0
            if wanted or previous - amb <= step:
                if not wanted or amb - previous <= step:
                    self.heating = wanted
        P, q = self._objective(state.t, w, r, previous, amb)
        A, b = self.qp.constraints(self.heating, amb, loop.peltier.min_c, loop.peltier.max_c, loop.peltier.rate_c_s,
                                   previous)
        pump = loop.pump.run_duty_pct
        try:
            solution = self.backend.solve(P, q, A, b)
        except Exception as exc:  # a backend error is a failed solve, never an exception in the tick
            return self.fallback.failed(state.t, f"QP solve raised {type(exc).__name__}: {exc}", self.n_branches, pump)
        self.last_solution = solution
        if solution.z is None:
            return self.fallback.failed(state.t, f"QP solve failed ({solution.status})", self.n_branches, pump)
        plan = self._decode(state.t, solution.z, amb)
        self.fallback.succeeded(plan)
        duty = plan.duties[:, 0]
        return LoopCommand(float(plan.setpoints[0]), True, pump if duty.max() > 0.02 else 0.0, duty)

    def _objective(self, t: float, w: np.ndarray, r: np.ndarray, previous: float, amb: float):
        o = self.context.options
        key = self.heat_set
        free = self.predictor.free(key, self.horizon)  # (patches, H)
        error = (free - r[:, None]) * w[:, None]
        models = self.model_keys[key]
        n_models = self.condensed[key].shape[0]
        # Aggregate per (branch, model) before projecting: cost grows with branches x models.
        agg = np.zeros((self.n_branches, n_models, self.horizon))
        np.add.at(agg, (self.branch_of, models), error)
        linear = 2.0 * np.einsum("bkh,khn->bn", agg, self.condensed[key])
        wsum = np.zeros((self.n_branches, n_models))
        np.add.at(wsum, (self.branch_of, models), w)
        blocks = np.einsum("bk,kij->bij", wsum, self.gram[key])
        P = self.qp.hessian(blocks, o["move_weight"], o["throttle_weight"])
        q = self.qp.gradient(linear, o["move_weight"], o["throttle_weight"], amb, previous)
        return P, q

    def _decode(self, t: float, z: np.ndarray, amb: float) -> Plan:
        nb = self.nb
        setpoints = z[:nb]
        drives = z[nb:].reshape(self.n_branches, nb)
        supply = setpoints - amb
        sign = 1.0 if self.heating else -1.0
        with np.errstate(divide="ignore", invalid="ignore"):
            duty = np.where(sign * supply > 0.05, drives / supply, np.where(sign * drives > 0.05, 1.0, 0.0))
        return Plan(t, setpoints.copy(), np.clip(np.nan_to_num(duty), 0.0, 1.0))
