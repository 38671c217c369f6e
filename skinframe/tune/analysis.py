"""From a tune's record (a telemetry CSV) to fitted models: find the steps, fit each patch.

The steps are read from the loop's setpoint column, so any record with clean setpoint
steps from rest can be fitted (``skinframe tune --from run.csv``), not only one this
package wrote.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from skinframe.spec import LoopSpec

from .fopdt import FOPDTFit, StepInput, fit_step
from .settle import Asymptote, asymptote, response_start

STEP_MIN_C = 0.5
"""The least setpoint change read as a step."""
REST_S = 30.0
"""The rest a step starts from is the mean of this long before it."""
RESAMPLE_S = 1.0


@dataclass(frozen=True)
class LoopSteps:
    """The steps found in one loop's record, and where each one's data end."""

    u0_c: float
    heat: StepInput | None
    cool: StepInput | None
    heat_end_s: float
    cool_end_s: float


@dataclass
class PatchFit:
    """One patch's fitted models per mode (None where the record had no such step)."""

    name: str
    controlled: str
    heat: FOPDTFit | None = None
    cool: FOPDTFit | None = None
    errors: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


@dataclass
class LoopFit:
    """A loop's steps and its patches' fits."""

    loop: str
    steps: LoopSteps
    patches: list[PatchFit]


def resample(t: np.ndarray, y: np.ndarray, dt: float = RESAMPLE_S) -> tuple[np.ndarray, np.ndarray]:
    """Means over bins of ``dt`` seconds (fewer samples to fit, less noise per sample)."""
    bins = np.floor((t - t[0]) / dt).astype(int)
    ok = np.isfinite(y)
    count = np.bincount(bins[ok], minlength=bins[-1] + 1)
    total = np.bincount(bins[ok], weights=y[ok], minlength=bins[-1] + 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = total / count
    centre = t[0] + (np.arange(len(mean)) + 0.5) * dt
    return centre, mean


def find_steps(rec: dict[str, np.ndarray], loop: str) -> LoopSteps:
    """The heat and cool steps of ``loop`` in a record; raises ValueError if it has neither."""
    try:
        t, sp, pump = rec["t_s"], rec[f"{loop}.peltier_setpoint_c"], rec[f"{loop}.pump_duty_pct"]
    except KeyError as exc:
        raise ValueError(f"the record has no column {exc} (is it a record of this layout?)") from None
    on = np.isfinite(sp)
    if not on.any():
        raise ValueError(f"loop '{loop}': the Peltier never ran in the record")
    first = int(np.argmax(on))
    u0 = float(sp[first])
    end = float(t[on][-1])
    stopped = np.nonzero(on & (pump <= 0) & (np.arange(len(t)) > first))[0]
    limit = float(t[stopped[0]]) if stopped.size else end  # a step's data end where the pump stopped
    moves = [m for m in setpoint_moves(t, sp) if m[0] < limit and abs(m[1]) >= STEP_MIN_C]
    heat = cool = None
    heat_end = cool_end = float("nan")
    for k, (at, du, level, ramp) in enumerate(moves):
        following = moves[k + 1][0] if k + 1 < len(moves) else limit
        if du > 0 and heat is None and cool is None:
            heat, heat_end = StepInput(at, level - u0, ramp), following
        elif du < 0 and cool is None:
            cool, cool_end = StepInput(at, du, ramp), following
    if heat is None and cool is None:
        raise ValueError(f"loop '{loop}': no setpoint step of {STEP_MIN_C} degC or more in the record")
    return LoopSteps(u0, heat, cool, heat_end, cool_end)


def setpoint_moves(t: np.ndarray, sp: np.ndarray) -> list[tuple[float, float, float, float]]:
    """The setpoint's moves from one held level to the next, each as (start time, change,
    new level, how long it slewed): a step slewed over several ticks (the guard's rate
    limit) is one move."""
    moving = np.zeros(len(sp), dtype=bool)
    moving[1:] = np.isfinite(sp[1:]) & np.isfinite(sp[:-1]) & (np.abs(np.diff(sp)) > 1e-6)
    out = []
    i = 1
    while i < len(sp):
        if not moving[i]:
            i += 1
            continue
        j = i
        while j + 1 < len(sp) and moving[j + 1]:
            j += 1
        out.append((float(t[i - 1]), float(sp[j] - sp[i - 1]), float(sp[j]), float(t[j] - t[i - 1])))
        i = j + 1
    return out


def controlled_column(rec: dict[str, np.ndarray], patch: str) -> tuple[str, np.ndarray]:
    """The patch's controlled temperature in a record: its surface where it has one, else its pipe."""
    surface = rec.get(f"{patch}.surface_c")
    if surface is not None and np.isfinite(surface).any():
        return "surface", surface
    pipe = rec.get(f"{patch}.pipe_c")
    if pipe is None:
        raise ValueError(f"the record has no column for patch '{patch}'")
    return "pipe", pipe


def fit_loop(rec: dict[str, np.ndarray], loop: LoopSpec, patches: tuple[int, ...], noise_c: float) -> LoopFit:
    """Fit every chosen patch of ``loop`` to the steps its record holds."""
    steps = find_steps(rec, loop.name)
    fits = [fit_patch(rec, loop.patches[i].name, steps, noise_c) for i in patches]
    return LoopFit(loop.name, steps, fits)


def fit_patch(rec: dict[str, np.ndarray], name: str, steps: LoopSteps, noise_c: float) -> PatchFit:
    """One patch: the heat step from rest, then the cool step on top of what the heat fit
    says would have followed."""
    role, raw = controlled_column(rec, name)
    t, y = resample(rec["t_s"], raw)
    noise = noise_c / np.sqrt(max(RESAMPLE_S / _tick(rec), 1.0))
    out = PatchFit(name, role)
    touched = _contact_times(rec, name)
    base: tuple[float, FOPDTFit | None] | None = None
    if steps.heat is not None:
        y0 = _rest(t, y, steps.heat.t_s)
        out.heat = _fit(t, y - y0, steps.heat, steps.heat_end_s, noise, out, "heat", touched)
        base = (y0, out.heat)
    if steps.cool is None:
        return out
    if base is None:
        under = y - _rest(t, y, steps.cool.t_s)
    elif base[1] is None or not base[1].ok or steps.heat is None:
        out.errors.append("cool: not fitted, the heat fit it starts from was rejected (the cooling step follows "
                          "the heating response; without a model of that, the two cannot be told apart)")
        return out
    else:
        under = y - base[0] - base[1].response(t, steps.heat)
    out.cool = _fit(t, under, steps.cool, steps.cool_end_s, noise, out, "cool", touched)
    return out


def _contact_times(rec: dict[str, np.ndarray], name: str) -> np.ndarray:
    """When the patch's observer saw a contact during the record (none without an observer)."""
    flag = rec.get(f"{name}.contact")
    return rec["t_s"][flag > 0.5] if flag is not None else np.zeros(0)


def _tick(rec: dict[str, np.ndarray]) -> float:
    dt = np.diff(rec["t_s"][:100])
    return float(np.median(dt)) if dt.size else 0.1


def _rest(t: np.ndarray, y: np.ndarray, at: float) -> float:
    sel = (t >= at - REST_S) & (t < at) & np.isfinite(y)
    if not sel.any():
        raise ValueError(f"no reading in the {REST_S:.0f} s before the step at {at:.0f} s")
    return float(np.mean(y[sel]))


def _fit(t: np.ndarray, y: np.ndarray, step: StepInput, end_s: float, noise: float, out: PatchFit,
         mode: str, touched: np.ndarray) -> FOPDTFit | None:
    during = touched[(touched >= step.t_s - REST_S) & (touched <= end_s)]
    if during.size:  # observers raise false contacts in a step's transient, so this warns; the fit's checks judge
        out.notes.append(f"{mode}: its observer reported a contact at {during[0]:.0f} s during the step (if "
                         "someone touched the cover, tune again)")
    sel = (t >= step.t_s - REST_S) & (t <= end_s)
    ts, ys = t[sel], y[sel]
    asym = _asymptote(ts, ys, step.t_s, noise)
    try:
        return fit_step(ts, ys, step, noise_c=noise, asymptote=asym, max_dead_time_s=0.5 * (end_s - step.t_s))
    except ValueError as exc:
        out.errors.append(f"{mode}: {exc}")
        return None


def _asymptote(t: np.ndarray, y: np.ndarray, t_step: float, noise: float) -> Asymptote | None:
    """The three-point asymptote at the end of a step's record (a deviation), as the
    experiment's early stop judged it."""
    start = response_start(t, y, t_step, 0.0, noise)
    if start is None or len(t) < 30:
        return None
    return asymptote(t, y, start, float(t[-1]))
