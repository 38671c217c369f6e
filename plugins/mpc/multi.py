"""The ``mpc`` controller: one shared water loop, every patch at once.

It plans the Peltier setpoint trajectory and the drive of every branch over the horizon
(see :mod:`.qp`), tracking each patch's target with its weight. A branch's drive is its
valve duty times the difference between the supply and its patches. The supply is the
tank, which follows the Peltier setpoint with its lag (``C_co R_co`` of the patch model).
Each patch answers its branch's drive with the first-order model its FOPDT implies at
full flow (:func:`.model.cover_drive_model`): opening a valve heats with the FOPDT's
time constant, closing it leaves the patch to coast on its losses, as the plant does.
The first planned setpoint and valve duties are applied.

The heat or cool sign is fixed for the horizon: heating while the patches are below
their targets, or near them and above ambient; cooling otherwise. A branch on the wrong
side of the supply for the mode keeps its valve closed and pulls the supply past its
patches. The problem is feasible whatever the plant does (:mod:`.qp`: only the actuator's
own limits are hard). A solve that still fails (numerically) never raises into the tick:
the branches whose constraints strained it keep their valve duty and the rest of the loop
is planned without them; if that fails too, the previous plan is followed while it is
recent, then the loop gets a safe command. Each failure is reported as a fault event.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from skinframe.plugin.interfaces import Controller, ControllerContext
from skinframe.records import LoopCommand, LoopState
from skinframe.thermal import ModeParams

from .model import DiscreteFOPDT, block_matrix, cover_drive_model, forced_matrix, horizon_and_blocks, tank_model
from .predictor import PatchPredictor
from .qp import LoopProblem, LoopQP, Solution, make_loop_solver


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


def models_per_mode(context: ControllerContext,
                    make: Callable[[ModeParams], DiscreteFOPDT]) -> tuple[list[DiscreteFOPDT], list[DiscreteFOPDT]]:
    """``make`` applied to every patch's heat and to its cool parameters: (heat list, cool list)."""
    patches = context.loop.patches
    return [make(p.model.heat) for p in patches], [make(p.model.cool) for p in patches]


def pipe_time_constant_s(mode: ModeParams) -> float:
    """How fast standing water in the pipe settles towards its cover (and ambient)."""
    return mode.c_w_j_k / (1.0 / mode.r_c_k_w + 1.0 / mode.r_aw_k_w)


def fast_node_is_pipe(mode: ModeParams) -> bool:
    """Whether a patch's fast node is its pipe's water (thin pipe), not its cover (thin cover)."""
    return pipe_time_constant_s(mode) <= mode.c_c_j_k * mode.r_c_k_w


def drive_model(mode: ModeParams, ts: float) -> DiscreteFOPDT:
    """A patch driven by duty x (supply - patch) (see cover_drive_model), from its parameters."""
    # the fast node: the pipe's water (thin pipe) or the cover (thin cover), whichever is quicker
    fast_s = min(pipe_time_constant_s(mode), mode.c_c_j_k * mode.r_c_k_w)
    return cover_drive_model(mode.tau_s, mode.dead_time_s, mode.gain, mode.c_co_j_k * mode.r_co_k_w, fast_s, ts)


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
        heat, cool = models_per_mode(context, lambda mode: drive_model(mode, ts))
        self.predictor = PatchPredictor(heat, cool, self.branch_of, self.n_branches, o["disturbance_gain"])
        # Where the fast node is the pipe's water and the patch, alone on its branch, is
        # controlled on its cover, the node's state is measured: the pipe less the cover, the
        # drive model's own units. (In series the drive is the branch's mean: each pipe differs.)
        alone = np.bincount(self.branch_of, minlength=self.n_branches)[self.branch_of] == 1
        self.pipe_measures_fast = alone & np.array([p.surface is not None and fast_node_is_pipe(p.model.heat)
                                                    for p in loop.patches], dtype=bool)
        blocking = block_matrix(self.lengths)
        tank_tau = float(np.mean([p.model.heat.c_co_j_k * p.model.heat.r_co_k_w for p in loop.patches]))
        self.tank = tank_model(tank_tau, ts)
        steps = forced_matrix(self.tank, self.horizon) @ blocking  # (H, nb): supply per block setpoint
        self.block_of_step = np.repeat(np.arange(self.nb), self.lengths)
        counts = self.lengths.astype(float)[:, None]
        tank_rows = np.zeros((self.nb, self.nb))
        np.add.at(tank_rows, self.block_of_step, steps)
        self.tank_rows = np.tril(tank_rows / counts)
        self.tank_decay = np.bincount(self.block_of_step, self.tank.a ** np.arange(1, self.horizon + 1)) / counts[:, 0]
        self.model_keys: dict[bool, np.ndarray] = {}
        self.condensed: dict[bool, np.ndarray] = {}  # per set: (unique models, H, nb)
        self.gram: dict[bool, np.ndarray] = {}  # per set: (unique models, nb, nb)
        for key, models in ((True, heat), (False, cool)):
            unique: dict[DiscreteFOPDT, int] = {}
            idx = np.array([unique.setdefault(m, len(unique)) for m in models])
            mats = np.stack([forced_matrix(m, self.horizon) @ blocking for m in unique])
            self.model_keys[key], self.condensed[key] = idx, mats
            self.gram[key] = np.einsum("khi,khj->kij", mats, mats)
        self.qp = LoopQP(self.lengths, self.n_branches, ts, self.tank_rows)
        self.backend = make_loop_solver(self.qp, o["solver"], o["in_place"], backend_settings(o))
        self.fallback = PlanFallback(self, ts, self.lengths, o["fallback_s"])
        self.heating = True
        self.heat_set = True
        self.last_solution: Any = None

    def reset(self) -> None:
        self.predictor.started = False
        self.fallback.plan = None
        self.backend.reset()

    # --- one period -----------------------------------------------------------------

    def _supply(self, state: LoopState, ambient: float) -> float:
        """The supply temperature now: the tank sensor, else the Peltier plate, else ambient."""
        for value in (state.tank_c, state.peltier_c):
            if math.isfinite(value):
                return float(value)
        return ambient

    def prepare(self) -> None:
        self.backend.prepare()

    def plan(self, state: LoopState) -> LoopCommand:
        o, loop = self.context.options, self.context.loop
        amb = o["ambient_c"]
        valid = state.valid & np.isfinite(state.controlled_c)
        if not valid.any():
            return LoopCommand.safe(self.n_branches)
        w = np.where(valid, self.weights, 0.0)
        y = np.where(valid, state.controlled_c, 0.0)
        r = state.target_c
        wb = np.bincount(self.branch_of, w, self.n_branches)
        reference = np.bincount(self.branch_of, w * y, self.n_branches) / np.maximum(wb, 1e-12)
        supply = self._supply(state, amb)
        cmd = state.last_command
        flowing = 1.0 if cmd.pump_duty_pct > 0 else 0.0
        applied = np.asarray(cmd.valve_duty, dtype=float) * flowing * (supply - reference)
        mean_error = float(w @ (r - y) / w.sum())
        h = o["mode_hysteresis_c"]
        if abs(mean_error) > h:
            self.heat_set = self.heating = mean_error > 0
        else:  # near the targets: hold them against the losses
            self.heating = float(w @ r / w.sum()) > amb
        fast = np.where(self.pipe_measures_fast & valid, state.pipe_c - state.surface_c, np.nan)
        self.predictor.update(y - amb, valid, applied, self.heat_set, fast_measured=fast)
        sign = 1.0 if self.heating else -1.0
        active = (wb > 0) & (sign * (supply - reference) >= 0)
        previous = cmd.peltier_setpoint_c if cmd.peltier_enable else state.peltier_c
        if not math.isfinite(previous):
            previous = supply
        previous = min(max(previous, loop.peltier.min_c), loop.peltier.max_c)
        tank_free = self.tank_decay * supply
        # Every branch with patches feels the throttle: an inactive one (closed this period)
        # pulls the supply past its patches, so that it can take part again. While no branch
        # can take part, those whose patches need the mode's direction gain nothing from their
        # tracking costs until the supply has crossed (their valves stay shut), so their pull
        # is strong: the supply crosses at once. (With a branch active, its own tracking
        # already drives the supply the mode's way.)
        pull = np.where(active, reference, reference + sign * o["crossing_c"])
        branch_error = np.bincount(self.branch_of, w * (r - y), self.n_branches) / np.maximum(wb, 1e-12)
        waiting = ~active & (wb > 0) & (sign * branch_error > h) & ~active.any()
        throttle = np.where(waiting, o["crossing_weight"] * wb, o["throttle_weight"])
        problem = self._problem(w, r - amb, previous, np.where(wb > 0, throttle, 0.0), pull, active,
                                tank_free, reference)
        pump = loop.pump.run_duty_pct
        solution, why = self._solve(problem)
        held = np.zeros(self.n_branches, dtype=bool)
        if solution.z is None:
            # Degrade per branch: the branches that strained the failed solve keep their valve
            # duty, and the rest of the loop is planned without them.
            held = self._straining(solution) & (wb > 0)
            if held.any() and not held.all():
                solution, _ = self._solve(dataclasses.replace(problem, active=active & ~held))
        if solution.z is None:
            return self.fallback.failed(state.t, why, self.n_branches, pump)
        plan = self._decode(state.t, solution.z, reference)
        if held.any():
            last_duty = np.asarray(cmd.valve_duty, dtype=float) * flowing
            plan.duties[held, :] = last_duty[held, None]
            names = ", ".join(f"'{loop.branches[i].name}'" for i in np.flatnonzero(held))
            which = f"branch {names} held at its valve duty" if held.sum() == 1 else \
                f"branches {names} held at their valve duties"
            self.report_fault(f"{why}; {which}, the rest of the loop controlled")
        self.fallback.succeeded(plan)
        duty = plan.duties[:, 0]
        return LoopCommand(float(plan.setpoints[0]), True, pump if duty.max() > 0.02 else 0.0, duty)

    def _solve(self, problem: LoopProblem) -> tuple[Solution, str]:
        """The backend's solution, and what to say if it failed (a backend error is a failed
        solve, never an exception in the tick)."""
        try:
            solution = self.backend.solve(problem)
        except Exception as exc:
            return Solution(None, type(exc).__name__, 0), f"QP solve raised {type(exc).__name__}: {exc}"
        self.last_solution = solution
        return solution, f"QP solve failed ({solution.status})"

    def _straining(self, solution: Solution) -> np.ndarray:
        """The branches whose rows carry the failed solve's largest multipliers (within a
        factor of 10 of the largest); none when the backend gave no multipliers."""
        if solution.duals is None or len(solution.duals) < self.qp.m:
            return np.zeros(self.n_branches, dtype=bool)
        strain = self.qp.branch_strain(solution.duals)
        top = float(strain.max())
        if not top > 0:
            return np.zeros(self.n_branches, dtype=bool)
        return strain >= (0.1 * top if math.isfinite(top) else np.inf)

    def _problem(self, w: np.ndarray, r: np.ndarray, previous: float, throttle: np.ndarray, pull: np.ndarray,
                 active: np.ndarray, tank_free: np.ndarray, reference: np.ndarray) -> LoopProblem:
        o, peltier = self.context.options, self.context.loop.peltier
        key = self.heat_set
        free = self.predictor.free(key, self.horizon)  # (patches, H), deviations from ambient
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
        soft = o["soft_weight"] * np.maximum(wsum.sum(axis=1), 1e-3)  # per branch, by its patches' weight
        return LoopProblem(blocks, linear, throttle, pull, o["move_weight"], soft, self.heating, active, tank_free,
                           reference, peltier.min_c, peltier.max_c, peltier.rate_c_s, previous)

    def _decode(self, t: float, z: np.ndarray, reference: np.ndarray) -> Plan:
        nb, peltier = self.nb, self.context.loop.peltier
        supply = z[nb: 2 * nb]
        setpoints = np.clip(z[:nb], peltier.min_c, peltier.max_c)  # an interior point may sit a hair outside
        drives = z[self.qp.drives].reshape(self.n_branches, nb)
        gap = supply[None, :] - reference[:, None]
        sign = 1.0 if self.heating else -1.0
        with np.errstate(divide="ignore", invalid="ignore"):
            duty = np.where(sign * gap > 0.05, drives / gap, np.where(sign * drives > 0.05, 1.0, 0.0))
        return Plan(t, setpoints, np.clip(np.nan_to_num(duty), 0.0, 1.0))
