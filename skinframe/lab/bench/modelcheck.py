"""``skinframe bench modelcheck``: the run-time model check on plants it must pass and on
plants it must warn about.

Every case is the two-patch loop of ``bench tune`` (a surface-sensed cover and a pipe-only
patch, bang-bang, ticking at 0.5 s) for an hour with its targets changed every 5 to 15
minutes: the nominal networks with their model sets (the default one touched now and then,
with its observer), the thin and thick covers with the models ``skinframe tune`` gives them
and with the default set that does not describe them, and a cover that loses five times
the heat (its step-test gain 30 % lower). For each: the warnings and when they came, and the
cover's estimated gain and time constant against its model.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from skinframe.config.reader import parse_layout
from skinframe.config.scenario import TOUCH_RESISTANCE_K_W
from skinframe.engine.skin import Skin
from skinframe.records import FaultEvent
from skinframe.safety.modelcheck import SOURCE
from skinframe.spec import Scenario, TargetChange, Touch

from .tune import Models, identify, two_patch_layout

LEAKY_COVER = "r_cover_amb_k_w: 4"
"""The default network with a cover that loses five times the heat: its gain is about 30 % lower."""
TOUCHES = ((600.0, 30.0), (1500.0, 120.0), (2400.0, 10.0), (3000.0, 300.0))
"""Grasps of the touched case (onset, duration in s): up to five minutes long."""


def with_device_options(text: str, options: str) -> str:
    """A two-patch layout whose simulated device takes ``options`` too."""
    return text.replace("watchdog_s: 2}", f"watchdog_s: 2, {options}}}")


def target_steps(seed: int, duration_s: float, low_c: float, high_c: float) -> tuple[TargetChange, ...]:
    """Every patch's target drawn in ``low_c..high_c`` every 5 to 15 minutes."""
    rng = np.random.default_rng(seed)
    changes, t = [], 0.0
    while t < duration_s:
        changes.append(TargetChange(t, "*", float(rng.uniform(low_c, high_c))))
        t += rng.uniform(300.0, 900.0)
    return tuple(changes)


def grasps(patch: str = "cover") -> tuple[Touch, ...]:
    """The touched case's grasps of ``patch``."""
    return tuple(Touch(patch, onset, duration, 34.0, TOUCH_RESISTANCE_K_W["grasp"], 0.3, "grasp")
                 for onset, duration in TOUCHES)


def run_checked(text: str, duration_s: float, scenario: Scenario) -> tuple[Skin, list[FaultEvent]]:
    """Run a layout's text; the skin and every fault event it published."""
    skin = Skin(parse_layout(text), scenario=scenario)
    events: list[FaultEvent] = []
    skin.subscribe(lambda e: events.append(e) if isinstance(e, FaultEvent) else None)
    skin.run(duration_s)
    return skin, events


def model_warnings(events: list[FaultEvent]) -> list[FaultEvent]:
    """The model check's warnings among ``events``."""
    return [e for e in events if e.source == SOURCE]


@dataclass
class CaseResult:
    """One case: its warnings (time, patch, the figures) and the cover's heat estimate."""

    name: str
    expect: str
    warnings: list[FaultEvent]
    gain: float
    model_gain: float
    tau_s: float
    model_tau_s: float
    wall_s: float


def run_case(name: str, expect: str, text: str, duration_s: float, seed: int,
             touched: bool = False) -> CaseResult:
    """Run one case (``expect``: ``none``, or the warning it must give: ``gain`` or ``tau``)."""
    low, high = (23.0, 27.0) if "sim-paper" in text else (24.0, 34.0)
    scenario = Scenario(grasps() if touched else (), (), target_steps(seed, duration_s, low, high))
    wall = time.perf_counter()
    skin, events = run_checked(text, duration_s, scenario)
    wall = time.perf_counter() - wall
    check = skin.loops[0].model_check
    assert check is not None
    est, _ = check.estimates("heat")
    cover = skin.layout.loops["l"].patches[0].model.heat
    return CaseResult(name, expect, model_warnings(events), float(est.gain[0]), cover.gain, float(est.tau_s[0]),
                      cover.tau_s, wall)


def warning_kind(event: FaultEvent) -> str:
    """What a model-check warning is about, in a word or two."""
    if "observer's innovations" in event.reason:
        return "observer"
    mode = "heating" if "(heating)" in event.reason else "cooling"
    what = [w for w, key in (("gain", "a gain of"), ("tau", "a time constant of")) if key in event.reason]
    return f"{'+'.join(what)} {mode}"


def tuned(network: str, seed: int) -> Models:
    """The models ``skinframe tune`` gives the two-patch loop on ``network``."""
    with tempfile.TemporaryDirectory() as tmp:
        fitted, *_ = identify(network, seed, Path(tmp))
    return {p.name: {"heat": p.heat, "cool": p.cool} for p in fitted.patches if p.heat and p.cool}


def run(quick: bool = False, seed: int = 4) -> int:
    """Print the table; exit 1 if a case did not come out as expected."""
    duration = 2400.0 if quick else 3600.0
    observed = "observer: {kind: heatflow}"
    cases = [
        ("default, touched, observed", "none", two_patch_layout("default").replace("observer: none", observed), True),
        ("paper", "none", two_patch_layout("paper"), False),
        ("leaky cover (gain -30 %)", "gain", with_device_options(two_patch_layout("default"), LEAKY_COVER), False),
    ]
    for network in (("thin",) if quick else ("thin", "thick")):
        print(f"tuning the two-patch loop on {network} ...", flush=True)
        models = tuned(network, seed)
        cases.append((f"{network}, tuned models", "none", two_patch_layout(network, models=models), False))
        cases.append((f"{network}, default set", "tau", two_patch_layout(network), False))
    print(f"model check, {duration / 60:.0f} min each, targets every 5-15 min (seed {seed})")
    print(f"{'case':30} {'expect':>6} {'K':>6} {'model':>6} {'tau s':>6} {'model':>6}  warnings (s: patch, what)")
    failed = 0
    for name, expect, text, touched in cases:
        r = run_case(name, expect, text, duration, seed, touched)
        said = "; ".join(f"{e.t:.0f}: {e.patches[0]}, {warning_kind(e)}" for e in r.warnings) or "none"
        print(f"{name:30} {expect:>6} {r.gain:6.3f} {r.model_gain:6.3f} {r.tau_s:6.0f} {r.model_tau_s:6.0f}  {said}",
              flush=True)
        ok = not r.warnings if expect == "none" else any(
            e.patches == ("cover",) and (("a gain" in e.reason) if expect == "gain" else ("time constant" in e.reason))
            for e in r.warnings)
        failed += not ok
    print("every case as expected" if not failed else f"{failed} case(s) not as expected")
    return 0 if not failed else 1
