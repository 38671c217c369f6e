"""The run-time model check: does each patch still answer its water as its model says?

A patch's model (its FOPDT: gain ``K``, time constant ``tau``) implies, while water flows
through it, ``C dT/dt = G_c (T_s - T) - G_loss (T - T_amb)`` with ``G_c / C = K / tau``
and ``G_loss / C = (1 - K) / tau`` (the relation the ``mpc`` controller plans with). The
check estimates every patch in two such first-order stages, each

    dy/dt = alpha w (x - y) - beta y,    y and x above ambient,

linear in ``alpha`` and ``beta``, with gain ``alpha / (alpha + beta)`` and time constant
``1 / (alpha + beta)``:

- the pipe (``y``) answering the tank's water (``x``, the measured tank), ``w`` 1 while the
  pump runs and the patch's branch valve is open: a closed valve shows the pipe coasting on
  its losses (``beta``), an open one the water's pull (``alpha + beta``);
- the cover (``y``, where the patch has a surface sensor) answering its pipe (``x``), ``w``
  always 1. Taken from the tank directly, the cover would seem to coast where its pipe's
  water still heats it after a valve closes.

The patch's gain is the product of the stages' gains, its time constant the slower
stage's. Integrated over windows of ``window_s`` (sampled once a second, the trapezoid
rule), every window gives one regression row per stage. The closed loop switches valves and
targets, which is what tells the two parameters apart; data that do not (a loop held at one
state) leave the estimate uncertain, and it is not judged.

Rows go to the heat or cool estimate by the sign of their drive (rows without one to both),
weighted by exponential forgetting over ``memory_s``. Windows with a contact (and the minute
after it), an invalid reading, no tank temperature, a trip or a pause are left out; a row the
current estimate explains badly (a touch no observer flagged, a switch between samples) is
weighted down (Huber). Standard errors come from the rows' residuals, by the delta method.

A gain or time constant off its model by more than ``drift_fraction`` and by more than
three standard errors gives one warning: a fault event that does not latch, source
``model check``, naming the patch and the figures and suggesting ``skinframe tune``. The
patch is warned about again only after it came back within half the fraction. Nothing is
judged in the first half-memory of a run, nor a time constant that is mostly the tank's lag
(:data:`TANK_LAG_FACTOR`). An observer that says how well it fits
(:meth:`~skinframe.plugin.interfaces.Observer.misfit`) is warned about from
``observer_misfit`` on. It is never a trip: the limits and watches do not depend on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from skinframe.arrays import any_set
from skinframe.records import FaultEvent, LoopState
from skinframe.spec import LoopSpec, ModelCheckSpec

SOURCE = "model check"
AFTER_CONTACT_S = 60.0
"""Windows this soon after a contact ended are left out: the cover still gives back its heat."""
HUBER_K = 2.0
"""Rows whose residual is more than this many standard deviations are weighted down."""
SIGMAS = 3.0
"""A drift is warned about only when it exceeds this many standard errors of its estimate."""
SAMPLE_S = 1.0
"""The window integrals take a sample this often (the trapezoid rule; every tick where ticks
are slower): windows of seconds do not need the tick's resolution, and the check then costs
a tenth of the work at 0.1 s ticks."""
MIN_MEMORIES = 0.25
"""Estimates are judged once their rows weigh this many memories' worth of windows (in the
mode: heating and cooling share the run's windows)..."""
JUDGED_AFTER_MEMORIES = 0.5
"""...and once the check has run for this many memories: the first minutes of a run are the
plant leaving its rest, which a first-order line fits worst, and their rows must not carry
the estimate alone."""
TANK_LAG_FACTOR = 3.0
"""A time constant less than this many times the tank's lag (``C_co R_co``) is mostly the
tank's own: the water a valve lets in is already at the tank's temperature, so the patch
answers the valve much faster than its FOPDT says. Such a time constant is not judged."""
MODES = ("heat", "cool")


@dataclass(frozen=True)
class Estimates:
    """Each patch's gain and time constant in one mode, with standard errors (NaN where
    the data do not determine them)."""

    gain: np.ndarray
    gain_se: np.ndarray
    tau_s: np.ndarray
    tau_se: np.ndarray


class ModeRows:
    """The forgotten normal equations of every patch of a loop, for one mode."""

    def __init__(self, n: int) -> None:
        self.m = np.zeros((n, 2, 2))
        self.v = np.zeros((n, 2))
        self.bb = np.zeros(n)
        self.weight = np.zeros(n)  # sum of the rows' forgetting weights (the effective row count)

    def forget(self, factor: float) -> None:
        self.m *= factor
        self.v *= factor
        self.bb *= factor
        self.weight *= factor

    def add(self, rows: np.ndarray, a: np.ndarray, b: np.ndarray, w: np.ndarray) -> None:
        """Add row ``a[j] -> b[j]`` with weight ``w[j]`` for the patches in ``rows``."""
        a, b, w = a[rows], b[rows], w[rows]
        self.m[rows] += w[:, None, None] * a[:, :, None] * a[:, None, :]
        self.v[rows] += w[:, None] * a * b[:, None]
        self.bb[rows] += w * b * b
        self.weight[rows] += 1.0

    def solve(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per patch: (alpha, beta), their covariance and the residual standard deviation
        (NaN for a patch whose rows do not determine both)."""
        m = self.m
        det = m[:, 0, 0] * m[:, 1, 1] - m[:, 0, 1] * m[:, 1, 0]
        scale = m[:, 0, 0] * m[:, 1, 1]
        ok = (det > 1e-9 * scale) & (scale > 0) & (self.weight > 3)
        inv = np.full_like(m, np.nan)
        safe = np.where(ok, det, 1.0)
        inv[:, 0, 0], inv[:, 1, 1] = m[:, 1, 1] / safe, m[:, 0, 0] / safe
        inv[:, 0, 1] = inv[:, 1, 0] = -m[:, 0, 1] / safe
        inv[~ok] = np.nan
        theta = np.einsum("pij,pj->pi", inv, self.v)
        residual = self.bb - np.einsum("pi,pi->p", theta, self.v)
        sigma2 = np.maximum(residual, 0.0) / np.maximum(self.weight - 2.0, 1.0)
        return theta, inv * sigma2[:, None, None], np.sqrt(sigma2)


def estimates(theta: np.ndarray, cov: np.ndarray) -> Estimates:
    """Gain and time constant of each patch from (alpha, beta), by the delta method."""
    alpha, beta = theta[:, 0], theta[:, 1]
    total = alpha + beta
    ok = np.isfinite(total) & (total > 0) & (alpha > 0)
    total = np.where(ok, total, np.nan)
    d_gain = np.stack([beta, -alpha], axis=1) / total[:, None] ** 2
    d_tau = -np.ones_like(theta) / total[:, None] ** 2
    gain_var = np.einsum("pi,pij,pj->p", d_gain, cov, d_gain)
    tau_var = np.einsum("pi,pij,pj->p", d_tau, cov, d_tau)
    return Estimates(alpha / total, np.sqrt(np.maximum(gain_var, 0.0)), 1.0 / total, np.sqrt(np.maximum(tau_var, 0.0)))


class Stage:
    """One first-order stage of every patch of a loop, ``dy/dt = alpha w (x - y) - beta y``:
    its window integrals and its heat and cool rows."""

    def __init__(self, n: int, forgetting: float) -> None:
        self.rows = {mode: ModeRows(n) for mode in MODES}
        self.forgetting = forgetting
        self.y0 = np.zeros(n)
        self.last_y = np.zeros(n)
        self.last_drive = np.zeros(n)
        self.i_drive = np.zeros(n)
        self.i_y = np.zeros(n)
        self.clean = np.zeros(n, dtype=bool)
        self.sigma = {mode: np.full(n, np.nan) for mode in MODES}
        self.theta = {mode: np.full((n, 2), np.nan) for mode in MODES}

    def start(self, y: np.ndarray, drive: np.ndarray, usable: np.ndarray) -> None:
        self.y0, self.last_y, self.last_drive = y.copy(), y.copy(), drive.copy()
        self.i_drive[:] = 0.0
        self.i_y[:] = 0.0
        self.clean = usable & np.isfinite(y) & np.isfinite(drive)

    def add(self, y: np.ndarray, drive: np.ndarray, dt: float, usable: np.ndarray) -> None:
        self.i_drive += 0.5 * dt * (drive + self.last_drive)
        self.i_y += 0.5 * dt * (y + self.last_y)
        self.last_y, self.last_drive = y, drive
        self.clean &= usable & np.isfinite(y) & np.isfinite(drive)

    def end(self, y: np.ndarray, usable: np.ndarray) -> None:
        """The window ends at ``y``: its row goes into the estimates."""
        self.clean &= usable & np.isfinite(y)
        a = np.stack([self.i_drive, -self.i_y], axis=1)
        b = y - self.y0
        for mode, sign in (("heat", 1.0), ("cool", -1.0)):
            rows = self.clean & (sign * self.i_drive >= 0.0)
            self.rows[mode].forget(self.forgetting)
            # Huber: a row the estimate so far explains badly counts for less
            residual = np.abs(b - np.einsum("pi,pi->p", np.nan_to_num(self.theta[mode]), a))
            sigma = self.sigma[mode]
            known = np.isfinite(sigma) & (sigma > 0)
            limit = HUBER_K * np.where(known, sigma, 1.0)
            weight = np.where(known & (residual > limit), limit / np.maximum(residual, 1e-12), 1.0)
            self.rows[mode].add(rows, a, b, weight)
            self.theta[mode], _, self.sigma[mode] = self.rows[mode].solve()

    def estimates(self, mode: str) -> tuple[Estimates, np.ndarray]:
        """Each patch's estimate in ``mode``, and the weight of its rows."""
        theta, cov, _ = self.rows[mode].solve()
        return estimates(theta, cov), self.rows[mode].weight


class LoopModelCheck:
    """The model check of one loop: fed every tick's state, it gives its warnings.

    Two stages per patch: its pipe answering the tank's water through its valve, and,
    where it has a surface sensor, its cover answering its pipe. The patch's gain is the
    product of theirs, its time constant the slower one's.
    """

    def __init__(self, loop: LoopSpec, spec: ModelCheckSpec) -> None:
        self.loop, self.spec = loop, spec
        n = len(loop.patches)
        self.branch = np.array([p.branch for p in loop.patches], dtype=int)
        self.has_surface = np.array([p.surface is not None for p in loop.patches])
        params = {mode: [getattr(p.model, mode) for p in loop.patches] for mode in MODES}
        self.model_gain = {mode: np.array([m.gain for m in ms]) for mode, ms in params.items()}
        self.model_tau = {mode: np.array([m.tau_s for m in ms]) for mode, ms in params.items()}
        self.tau_judged = {mode: np.array([m.tau_s >= TANK_LAG_FACTOR * m.c_co_j_k * m.r_co_k_w for m in ms])
                           for mode, ms in params.items()}
        forgetting = math.exp(-spec.window_s / spec.memory_s)  # per window
        self.water, self.cover = Stage(n, forgetting), Stage(n, forgetting)
        self.window_start = math.nan
        self.last_t = math.nan
        self.contact_until = np.full(n, -math.inf)
        self.missed = np.zeros(n, dtype=bool)
        self.first_t = math.nan
        self.observer_warned = np.zeros(n, dtype=bool)
        self.warned = {mode: np.zeros(n, dtype=bool) for mode in MODES}

    def reset(self) -> None:
        """Start a new window (after a trip, a pause or a reset: the rows so far are kept)."""
        self.window_start = math.nan

    def update(self, state: LoopState, held: bool,
               misfit: Callable[[], np.ndarray] | None = None) -> list[FaultEvent]:
        """Take one tick's ``state``; ``held`` while the loop is tripped or paused; ``misfit``
        gives the observers' misfit per patch (see :meth:`Observer.misfit
        <skinframe.plugin.interfaces.Observer.misfit>`, NaN where none says), asked once a
        window. Returns the warnings this tick gives (usually none)."""
        t = state.t
        touching = np.asarray(state.contact, dtype=bool)
        if any_set(touching):
            self.contact_until = np.where(touching, t + AFTER_CONTACT_S, self.contact_until)
        if held or state.tripped or not math.isfinite(state.tank_c):
            self.reset()
            return []
        if not math.isnan(self.window_start) and t - self.last_t < SAMPLE_S - 1e-9:
            self.missed |= ~state.valid  # a reading lost between samples spoils the window too
            return []
        pipe, surface, water_drive = self._sample(state)
        if math.isnan(self.first_t):
            self.first_t = t
        usable = state.valid & ~self.missed & (t >= self.contact_until)
        self.missed[:] = False
        if math.isnan(self.window_start):
            self._start(t, pipe, surface, water_drive, usable)
            return []
        dt, self.last_t = t - self.last_t, t
        self.water.add(pipe, water_drive, dt, usable)
        self.cover.add(surface, pipe - surface, dt, usable)
        if t - self.window_start < self.spec.window_s - 1e-9:
            return []
        self.water.end(pipe, usable)
        self.cover.end(surface, usable)
        self._start(t, pipe, surface, water_drive, usable)
        events = [event for mode in MODES for event in self._judge(mode, t)]
        if misfit is not None:
            events += self._judge_observers(t, misfit())
        return events

    def _judge_observers(self, t: float, misfit: np.ndarray) -> list[FaultEvent]:
        """A warning for each patch whose observer's innovations at rest became ``observer_misfit``
        times its stated noise or wider (again only after they came back below two thirds of it)."""
        limit = self.spec.observer_misfit
        with np.errstate(invalid="ignore"):
            wide, narrow = misfit >= limit, misfit < limit / 1.5
        events = []
        for j in np.flatnonzero(wide & ~self.observer_warned):
            self.observer_warned[j] = True
            patch = self.loop.patches[j]
            events.append(FaultEvent(
                t, SOURCE,
                f"patch '{patch.name}': its observer's innovations at rest are {misfit[j]:.1f} times as wide as "
                f"the sensor noise it was told (noise_c): its network (params) does not describe this cover, or the "
                f"sensor is noisier than noise_c says. It asks for that much more evidence before it tells a contact, "
                f"so light touches go unseen; give the observer the cover's network and noise",
                self.loop.name, (patch.name,), latched=False))
        self.observer_warned &= ~narrow
        return events

    def _sample(self, state: LoopState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pipe and surface above ambient, and the water's pull on each pipe (0 behind a closed
        valve or a stopped pump)."""
        amb = self.spec.ambient_c
        pipe, surface = state.pipe_c - amb, state.surface_c - amb
        flowing = (state.pump_duty_pct > 0) & np.asarray(state.valve_open, dtype=bool)
        open_ = flowing[self.branch] if len(flowing) == len(self.loop.branches) else np.zeros(len(pipe), dtype=bool)
        return pipe, surface, np.where(open_, state.tank_c - amb - pipe, 0.0)

    def _start(self, t: float, pipe: np.ndarray, surface: np.ndarray, water_drive: np.ndarray,
               usable: np.ndarray) -> None:
        self.window_start = self.last_t = t
        self.water.start(pipe, water_drive, usable)
        self.cover.start(surface, pipe - surface, usable & self.has_surface)

    def estimates(self, mode: str) -> tuple[Estimates, np.ndarray]:
        """Each patch's gain and time constant in ``mode`` (``heat`` or ``cool``) as the run so
        far shows them, and whether its rows are enough to judge them."""
        spec = self.spec
        needed = MIN_MEMORIES * spec.memory_s / spec.window_s
        water, water_weight = self.water.estimates(mode)
        cover, cover_weight = self.cover.estimates(mode)
        s = self.has_surface
        one, zero = np.ones_like(water.gain), np.zeros_like(water.gain)
        g_cover = np.where(s, cover.gain, one)
        se_cover = np.where(s, cover.gain_se, zero)
        tau_cover = np.where(s, cover.tau_s, zero)
        slower = tau_cover > water.tau_s
        combined = Estimates(
            water.gain * g_cover, np.hypot(water.gain_se * g_cover, water.gain * se_cover),
            np.where(slower, tau_cover, water.tau_s), np.where(slower, cover.tau_se, water.tau_se))
        enough = (water_weight >= needed) & (~s | (cover_weight >= needed))
        return combined, enough

    def _judge(self, mode: str, t: float) -> list[FaultEvent]:
        spec = self.spec
        if t - self.first_t < JUDGED_AFTER_MEMORIES * spec.memory_s:  # too early: not worth estimating
            return []
        est, enough = self.estimates(mode)
        if not any_set(enough):
            return []
        figures = (("gain", est.gain, est.gain_se, self.model_gain[mode], ""),
                   ("time constant", est.tau_s, est.tau_se, self.model_tau[mode], " s"))
        with np.errstate(invalid="ignore", divide="ignore"):
            offs = [value / model - 1.0 for _, value, _, model, _ in figures]
            judged = (np.ones_like(enough), self.tau_judged[mode])
            drifted = [enough & judge & (np.abs(off) > spec.drift_fraction) & (np.abs(value - model) > SIGMAS * se)
                       for off, judge, (_, value, se, model, _) in zip(offs, judged, figures)]
            back = enough & ~np.any([judge & (np.abs(off) > spec.drift_fraction / 2)
                                     for off, judge in zip(offs, judged)], axis=0)
        warned = self.warned[mode]
        events = []
        for j in np.flatnonzero((drifted[0] | drifted[1]) & ~warned):
            warned[j] = True
            patch = self.loop.patches[j]
            said = [f"a {what} of {value[j]:.3g} +- {se[j]:.2g}{unit} against its model's {model[j]:.3g}{unit} "
                    f"({off[j]:+.0%})" for (what, value, se, model, unit), off, bad in zip(figures, offs, drifted)
                    if bad[j]]
            events.append(FaultEvent(
                t, SOURCE,
                f"patch '{patch.name}' answers its water ({mode}ing) with {' and '.join(said)}, over "
                f"the last {spec.memory_s / 60:.0f} min: its model ('{patch.model.name}') no longer describes it, "
                f"and what controls and observes it is off. Run `skinframe tune LAYOUT --patch {patch.name}` to "
                f"identify it again", self.loop.name, (patch.name,), latched=False))
        warned &= ~back
        return events
