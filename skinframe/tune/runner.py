"""Runs the identification experiments on a layout's own devices and records them.

The skin is the layout's, built as ``skinframe run`` builds it: its devices, its guard
with every limit and watch, its heartbeats. Only the tuned loops' controllers are
replaced by their :class:`~.experiment.StepTest`. The raw record is a telemetry CSV (the
format of ``skinframe run --record``), so a fit can be redone offline from it.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from skinframe.engine.clocks import Clock
from skinframe.engine.skin import LoopRuntime, Skin
from skinframe.engine.telemetry import TelemetryRecorder
from skinframe.plugin.manager import Plugins
from skinframe.records import TickInfo
from skinframe.safety.guard import slewed_setpoint
from skinframe.spec import Layout

from .experiment import StepTest, TunePlan, select_patches
from .network import observed_network

log = logging.getLogger(__name__)

PROGRESS_S = 60.0
"""How often (run time) a progress line is printed during a phase."""


@dataclass
class ExperimentRun:
    """What the experiments did: their phases per loop, and why they stopped if they did not finish."""

    record: Path
    tests: dict[str, StepTest]
    skin: Skin
    """The skin the experiments ran on (closed at the end)."""
    aborted: dict[str, str] = field(default_factory=dict)
    interrupted: bool = False
    run_s: float = 0.0
    wall_s: float = 0.0

    @property
    def complete(self) -> bool:
        return not self.aborted and not self.interrupted


def plan_loops(layout: Layout, loops: list[str] | None, patch_glob: str | None) -> dict[str, tuple[int, ...]]:
    """The loops to tune with the loop indices of their tuned patches; raises ValueError
    naming a loop that does not exist or a glob that matches no patch."""
    names = loops or list(layout.loops)
    unknown = [n for n in names if n not in layout.loops]
    if unknown:
        raise ValueError(f"no loop named {', '.join(unknown)} (loops: {', '.join(layout.loops)})")
    chosen = {n: select_patches(layout.loops[n], patch_glob) for n in names}
    chosen = {n: idx for n, idx in chosen.items() if idx}
    if not chosen:
        raise ValueError(f"--patch {patch_glob!r} matches no patch of loop {', '.join(names)}")
    return chosen


def run_experiments(layout: Layout, plugins: Plugins, plan: TunePlan, chosen: dict[str, tuple[int, ...]],
                    clock: Clock, record: Path, say: Callable[[str], None] | None = None) -> ExperimentRun:
    """Run every chosen loop's experiment at once until each has ended (or one aborted, or
    Ctrl-C). The skin closes at the end, which leaves every loop safe: Peltier off, pump
    off, valves closed. ``say`` gets the progress lines (default: printed at once, also
    into a file or a pipe)."""
    say = say or functools.partial(print, flush=True)
    # nobody touches a cover being tuned (a simulated one keeps its scripted faults)
    skin = Skin(dataclasses.replace(layout, scenario=dataclasses.replace(layout.scenario, touches=())), plugins)
    tests: dict[str, StepTest] = {}
    for lr in skin.loops:
        if lr.spec.name in chosen:
            found = observed_network(lr.spec, chosen[lr.spec.name], plugins.registry)
            tests[lr.spec.name] = StepTest(lr.spec, layout, plan, chosen[lr.spec.name], lr.spec.controller.period_s,
                                           found[0] if found else None)
            lr.controller, lr.controller_plugin = tests[lr.spec.name], "skinframe.tune"
    out = ExperimentRun(record, tests, skin)
    recorder = TelemetryRecorder(record, skin.loops)  # an earlier file there is rotated to .1, not lost
    try:
        skin.open(clock)  # on a failure it closes what it opened and raises, naming the device
    except BaseException:
        recorder.close()
        raise
    skin.recorder = recorder
    scheduler = skin.scheduler(clock)
    shown: dict[str, tuple[str, float]] = {}
    last_setpoint: dict[str, float] = {}
    wall0 = time.monotonic()

    def on_tick(info: TickInfo) -> None:
        for lr in skin.loops:
            test = tests.get(lr.spec.name)
            if test is None or lr.spec.name in out.aborted:
                continue
            trip = skin.guard.trips.get(lr.spec.name)
            if trip is not None:
                out.aborted[lr.spec.name] = f"the guard tripped the loop at {trip.t:.1f} s: {trip.reason}"
            elif not test.done and (clamp := _clamped(lr, last_setpoint.get(lr.spec.name), layout.tick_s)):
                out.aborted[lr.spec.name] = f"the guard changed the experiment's command at {info.t:.1f} s: {clamp}"
            elif test.aborted:
                out.aborted[lr.spec.name] = test.aborted
            elif test.phases:
                _progress(lr.spec.name, test, info.t, shown, say)
            last_setpoint[lr.spec.name] = lr.command.peltier_setpoint_c
        if out.aborted or all(t.done for t in tests.values()):
            scheduler.stop()

    try:
        scheduler.run(math.inf, on_tick=on_tick)
    except KeyboardInterrupt:
        out.interrupted = True
    finally:
        recorder.close()
        skin.close("tune interrupted" if out.interrupted else "tune ended")
        out.run_s = scheduler.t
        out.wall_s = time.monotonic() - wall0
    for name, reason in out.aborted.items():
        say(f"[{name}] aborted: {reason}")
    return out


def _clamped(lr: LoopRuntime, last: float | None, tick_s: float) -> str | None:
    """What the guard changed in the experiment's command beyond the Peltier's slew limit
    (a cover at its limit: the step would no longer be the step the fit assumes)."""
    want, got = lr.proposed, lr.command
    if not got.peltier_enable:
        return None
    expected = slewed_setpoint(lr.spec, want.peltier_setpoint_c, last if last is not None and math.isfinite(last)
                               else None, tick_s)
    if abs(got.peltier_setpoint_c - expected) > 1e-6:
        return (f"setpoint {expected:.2f} held at {got.peltier_setpoint_c:.2f} degC (a cover at "
                "safety.cover_max_c or cover_min_c)")
    closed = (np.asarray(want.valve_duty) > 0) & (np.asarray(got.valve_duty) == 0)
    if closed.any():
        names = ", ".join(lr.spec.branches[int(i)].name for i in np.nonzero(closed)[0])
        return f"branch {names} closed (a cover at its limit)"
    return None


def _progress(loop: str, test: StepTest, t: float, shown: dict[str, tuple[str, float]],
              say: Callable[[str], None]) -> None:
    """A line when a phase starts, and every :data:`PROGRESS_S` within one."""
    ph = test.phase
    last = shown.get(loop)
    if last is not None and last[0] == ph.name and t - last[1] < PROGRESS_S and not test.done:
        return
    if test.done:
        if last is None or last[0] != "end":
            shown[loop] = ("end", t)
            say(f"[{loop}] experiments done at {t:.0f} s")
        return
    shown[loop] = (ph.name, t if last is None or last[0] != ph.name else last[1] + PROGRESS_S)
    elapsed = t - ph.start_s
    left = test.remaining_s(t)
    hint = f", about {left:.0f} s left" if left is not None else ""
    if ph.name == "rest":
        slopes = test.rest_slopes
        worst = max((abs(s) for s in slopes if np.isfinite(s)), default=float("nan"))
        detail = (f"waiting for drift under {test.settings.rest_rate_c_min:g} degC/min (now {worst * 60:.3f})"
                  if np.isfinite(worst) else "waiting for rest")
    elif ph.name in ("heat", "cool"):
        detail = f"setpoint {test.u0:.1f} -> {ph.setpoint_c:.1f} degC"
    elif ph.name == "pump-off":
        detail = "pump and Peltier off, each pipe settling with its cover"
    else:
        detail = f"setpoint {ph.setpoint_c:.1f} degC"
    say(f"[{loop}] {ph.name}: {detail}; {elapsed:.0f} s in{hint} (run time {t:.0f} s)")
