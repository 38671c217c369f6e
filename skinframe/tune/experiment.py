"""The identification experiment of one loop, run as its controller under the safety guard.

Phases, in order (each ends early where it can):

1. ``rest``: pump on, every valve open, the Peltier held at the tank's temperature, until
   every tuned patch and the tank drift less than the set rate (or the timeout aborts);
2. ``heat``: the setpoint steps up by a fraction of the Peltier's range, until the rest of
   every tuned patch's response is predictable (:class:`~.settle.StepWatch`);
3. ``cool``: the setpoint steps down below the starting point, likewise;
4. ``pump-off``: Peltier and pump off for :attr:`TunePlan.pump_off_s`, every valve open:
   each pipe then exchanges heat with its cover and ambient alone, which is what tells
   the observer's network apart (:mod:`.network`): with the pump on, the water holds the
   pipe.

Every valve stays open, so every patch of the loop answers the same steps: a loop takes
about as long as its slowest patch. Steps are sized so that the prior model keeps every
cover at least :data:`MARGIN_C` inside the safety limits; the guard still checks every
command, and a trip or a clamp aborts the experiment.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass

import numpy as np

from skinframe.plugin.interfaces import Controller, ControllerContext
from skinframe.records import LoopCommand, LoopState
from skinframe.spec import Layout, LoopSpec, frozen_map
from skinframe.thermal import LumpedNetwork, conductance_w_k

from .settle import StepWatch, at_rest

MARGIN_C = 1.0
"""How far inside the cover limits the prior model must keep a step's end."""
MODES = ("heat", "cool", "both")
PUMP_OFF_S = (120.0, 900.0)
"""The default pump-off phase's bounds (s)."""


@dataclass(frozen=True)
class TunePlan:
    """What the experiment does: which steps, how big, how long at most (from the command line)."""

    mode: str = "both"
    step_fraction: float = 0.25
    rest_rate_c_min: float = 0.05
    rest_window_s: float = 60.0
    rest_timeout_s: float = 3600.0
    max_step_s: float | None = None
    noise_c: float = 0.01
    early_stop: bool = True
    """False holds each step for ``max_step_s`` (a reference test to compare a tune with)."""
    pump_off_s: float | None = None
    """How long the pump-off phase lasts (0: none; None: the time constant the observer's
    network gives it, else the prior model's slowest, within :data:`PUMP_OFF_S`)."""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode {self.mode!r}: expected one of {', '.join(MODES)}")
        if self.pump_off_s is not None and not 0 <= self.pump_off_s <= 7200:
            raise ValueError(f"pump-off phase of {self.pump_off_s} s: expected 0 to 7200 s")
        if not 0.02 <= self.step_fraction <= 0.6:
            raise ValueError(f"step fraction {self.step_fraction}: expected 0.02 to 0.6 of the Peltier's range")


@dataclass
class Phase:
    """One phase as it ran: its name, start and end (run time) and the setpoint it held."""

    name: str
    start_s: float
    setpoint_c: float
    end_s: float | None = None
    note: str = ""


def pump_off_time_constant_s(net: LumpedNetwork) -> float:
    """The longer of the cover's time constant with its pipe held and the pipe's with its
    cover held, the pump off: how long the pump-off phase needs to show both."""
    g_pc = 1.0 / net.r_pipe_cover_k_w
    cover = net.c_cover_j_k / (g_pc + conductance_w_k(net.r_cover_amb_k_w))
    pipe = net.c_pipe_j_k / (g_pc + conductance_w_k(net.r_pipe_amb_k_w))
    return max(cover, pipe)


def select_patches(loop: LoopSpec, pattern: str | None) -> tuple[int, ...]:
    """Loop indices of the patches whose names match the glob ``pattern`` (all without one)."""
    if pattern is None:
        return tuple(range(len(loop.patches)))
    return tuple(i for i, p in enumerate(loop.patches) if fnmatch.fnmatchcase(p.name, pattern))


class StepTest(Controller):
    """The experiment as a loop's controller: the engine ticks it, the guard checks it.

    :attr:`done` turns true when the last phase has ended; :attr:`aborted` says why an
    experiment could not go on (no rest, no room for a step).
    """

    CHECK_S = 10.0

    def __init__(self, loop: LoopSpec, layout: Layout, plan: TunePlan, tuned: tuple[int, ...],
                 period_s: float, network: LumpedNetwork | None = None) -> None:
        super().__init__(ControllerContext(loop, frozen_map({}), period_s, layout))
        self.loop = loop
        self.layout = layout
        self.settings = plan
        self.tuned = np.array(tuned, dtype=int)
        self.phases: list[Phase] = []
        self.done = False
        self.aborted: str | None = None
        self.watches: list[StepWatch] = []
        self._t: list[float] = []
        self._y: list[np.ndarray] = []
        self._tank: list[float] = []
        self._next_check = 0.0
        self.u0 = float("nan")
        self.rest_c = np.zeros(0)
        self.rest_slopes: list[float] = []
        self._pipe: list[np.ndarray] = []
        self.steps: dict[str, float] = {}
        models = [loop.patches[i].model for i in tuned]
        self.prior_gain = max(max(m.heat.gain, m.cool.gain) for m in models)
        self.prior_tau = max(max(m.heat.tau_s + m.heat.dead_time_s, m.cool.tau_s + m.cool.dead_time_s)
                             for m in models)
        self.max_step_s = plan.max_step_s or max(8.0 * self.prior_tau, 3600.0)
        prior = pump_off_time_constant_s(network) if network is not None else self.prior_tau
        self.pump_off_s = plan.pump_off_s if plan.pump_off_s is not None else float(np.clip(prior, *PUMP_OFF_S))

    # --- what the engine calls -----------------------------------------------------------

    def plan(self, state: LoopState) -> LoopCommand:
        t = state.t
        self._t.append(t)
        self._y.append(state.controlled_c[self.tuned].copy())
        self._tank.append(state.tank_c)
        self._pipe.append(state.pipe_c[self.tuned].copy())
        if not self.phases:
            start = state.tank_c if np.isfinite(state.tank_c) else state.peltier_c
            if not np.isfinite(start):
                start = float(np.nanmean(state.pipe_c))
            self.u0 = float(np.clip(start, self.loop.peltier.min_c, self.loop.peltier.max_c))
            self.phases.append(Phase("rest", t, self.u0))
        if not self.done and t >= self._next_check:
            self._next_check = t + self.CHECK_S
            self._advance(t)
        return self._command()

    def reset(self) -> None:
        """A tune cannot resume after a reset: the experiment ends as aborted."""
        self.aborted = self.aborted or "the loop was reset during the experiment"
        self.done = True

    # --- phases --------------------------------------------------------------------------

    @property
    def phase(self) -> Phase:
        return self.phases[-1]

    def record(self) -> tuple[np.ndarray, np.ndarray]:
        """The controller's own record: times and the tuned patches' controlled temperatures."""
        return np.array(self._t), np.array(self._y).reshape(len(self._t), len(self.tuned))

    def _advance(self, t: float) -> None:
        ts, ys = self.record()
        ph = self.phase
        if ph.name == "rest":
            self._advance_rest(t, ts, ys)
        elif ph.name in ("heat", "cool"):
            for w, col in zip(self.watches, ys.T):
                w.update(ts, col, t)
            if self.settings.early_stop and all(w.settled for w in self.watches):
                self._next_phase(t, "settled")
            elif t - ph.start_s >= self.max_step_s:
                self._next_phase(t, f"stopped at the {self.max_step_s:.0f} s limit before it settled")
        elif ph.name == "pump-off" and t - ph.start_s >= self.pump_off_s:
            self._next_phase(t, "held")

    def _advance_rest(self, t: float, ts: np.ndarray, ys: np.ndarray) -> None:
        rate = self.settings.rest_rate_c_min / 60.0
        tank = np.array(self._tank)
        columns = list(ys.T) + ([tank] if np.isfinite(tank).any() else [])  # a loop without a tank sensor
        rested = [at_rest(ts, col, t, self.settings.rest_window_s, rate) for col in columns]
        self.rest_slopes = [s for _, s in rested]
        if all(ok for ok, _ in rested):
            self.rest_c = np.concatenate([ys[ts >= t - 30.0].mean(axis=0), self._rest_pipes(t)])
            self._next_phase(t, "at rest")
        elif t - self.phase.start_s >= self.settings.rest_timeout_s:
            worst = int(np.nanargmax(np.abs(self.rest_slopes))) if np.any(np.isfinite(self.rest_slopes)) else 0
            what = "the tank" if worst == len(self.tuned) else f"patch '{self.loop.patches[self.tuned[worst]].name}'"
            self.aborted = (f"no rest within {self.settings.rest_timeout_s:.0f} s: {what} still drifts "
                            f"{self.rest_slopes[worst] * 60:.3f} degC/min (at most {self.settings.rest_rate_c_min} "
                            "degC/min; give --rest-rate or --rest-timeout)")
            self.done = True

    def _rest_pipes(self, t: float) -> np.ndarray:
        ts = np.array(self._t)
        return np.array(self._pipe)[ts >= t - 30.0].mean(axis=0)

    def _next_phase(self, t: float, note: str) -> None:
        self.phase.end_s = t
        self.phase.note = note
        order = self._order()
        nxt = order[order.index(self.phase.name) + 1]
        if nxt == "end":
            self.done = True
            return
        if nxt == "pump-off":
            self.watches = []
            self.phases.append(Phase(nxt, t, self.u0))
            return
        ts, ys = self.record()
        setpoint = self._step_setpoint(nxt)
        if setpoint is None:
            return
        rest = ys[ts >= t - 30.0].mean(axis=0) if nxt == "heat" or "heat" not in self.steps else ys[-1]
        self.watches = [StepWatch(t, float(y0), self.settings.noise_c) for y0 in rest]
        self.steps[nxt] = setpoint
        self.phases.append(Phase(nxt, t, setpoint))

    def _order(self) -> list[str]:
        steps = ["heat", "cool"] if self.settings.mode == "both" else [self.settings.mode]
        return ["rest", *steps, *(["pump-off"] if self.pump_off_s > 0 else []), "end"]

    def _step_setpoint(self, mode: str) -> float | None:
        """The step's setpoint: a fraction of the Peltier's range from the start, within the
        Peltier's limits, and small enough that no cover or pipe ends nearer than
        :data:`MARGIN_C` to the safety limits (the cover limits, narrowed by the contact
        limits) even if it followed the setpoint all the way (gain 1: the water can reach
        it). None (and aborted) if no step of 1 degC fits."""
        p, s = self.loop.peltier, self.layout.safety
        size = self.settings.step_fraction * (p.max_c - p.min_c)
        rest = self.rest_c
        # inside the contact limits too: a cover someone touches during a tune stays where a
        # long contact may be (and the guard never clamps the step for an observer's contact)
        top = min([s.cover_max_c, *(c.max_c for c in s.contact_limits if c.max_c is not None)])
        bottom = max([s.cover_min_c, *(c.min_c for c in s.contact_limits if c.min_c is not None)])
        if mode == "heat":
            room = min(p.max_c - self.u0, top - MARGIN_C - max(float(np.nanmax(rest)), self.u0))
        else:
            room = min(self.u0 - p.min_c, min(float(np.nanmin(rest)), self.u0) - bottom - MARGIN_C)
        size = min(size, room)
        if size < 1.0:
            self.aborted = (f"no room for a {mode} step of at least 1 degC from {self.u0:.1f} degC: the Peltier's "
                            f"range ({p.min_c:g}..{p.max_c:g}) or the cover limits (safety.cover_min_c and "
                            f"cover_max_c, narrowed by safety.contact_limits: {bottom:g}..{top:g}) leave "
                            f"{max(room, 0):.1f} degC")
            self.done = True
            return None
        return self.u0 + size if mode == "heat" else self.u0 - size

    def remaining_s(self, t: float) -> float | None:
        """About how long the current phase has left (None where it cannot say yet)."""
        if self.phase.name in ("heat", "cool"):
            left = [w.remaining_s(t) for w in self.watches]
            return None if any(x is None for x in left) else max(x for x in left if x is not None)
        if self.phase.name == "pump-off":
            return max(self.pump_off_s - (t - self.phase.start_s), 0.0)
        return None

    def _command(self) -> LoopCommand:
        if self.phase.name == "pump-off":  # done after it: kept off until the run stops (and leaves it off)
            return LoopCommand(self.u0, False, 0.0, np.ones(len(self.loop.branches)))
        setpoint = self.u0 if self.done else self.phase.setpoint_c  # done: held until the run stops
        return LoopCommand(setpoint, True, self.loop.pump.run_duty_pct, np.ones(len(self.loop.branches)))
