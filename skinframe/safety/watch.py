"""The guard's plant watches: is each loop doing what its model says it should?

Firmware heater watchdogs (Klipper's ``verify_heater``, Marlin's thermal runaway
protection) compare a heater against fixed degrees per seconds, which users loosen when
their machine is slower than the defaults. Here every expectation comes from the loop's
models instead, so it scales with the plant:

- **follow**: a temperature driven towards another through a first-order lag (the plate
  towards its setpoint, the tank towards the plate, a flowing pipe towards the tank) must
  make at least a ``fraction`` of the change the lag predicts over a window of a few time
  constants. Driven but not moving (a dead Peltier, no flow, a sensor that does not see it)
  fails this.
- **range**: a first-order lag never leaves the range of what drove it (and of where it
  started). A temperature beyond everything that drove it over the last five time
  constants by more than ``runaway_c`` is running away (a Peltier stuck heating or
  cooling, or a wrong sensor). Standing water behind a closed valve is held to its cover
  the same way (a valve stuck open lets the tank's water through).
- **stuck**: a reading repeated exactly for ``stuck_s`` while what drives it moved by
  ``stuck_span_c`` (or, for a cover, while its pipe's pull should have moved it that
  much) comes from a stuck sensor (real sensors always show their noise).
- **flow**: a flow meter that reads less than ``flow_min_fraction`` of what the pump's duty
  should give, for ``flow_low_s``, is a pump or flow fault; so is a flowing branch's first
  pipe that does not follow the tank (for boards without a meter, and a valve stuck shut).

Each check is vectorised over the items it watches (branches, channels), and each returns
the reason of its first failure, or None.
"""

from __future__ import annotations

import math

import numpy as np

from skinframe.arrays import all_set, any_set
from skinframe.readings import LoopReadings, LoopWiring
from skinframe.records import ActuatorStatus, LoopCommand, shown_c
from skinframe.spec import LoopSpec, WatchSpec
from skinframe.thermal import flow_capacity_w_k, for_role

FOLLOW_WINDOW_TAUS = 3.0
"""Window of the plate and tank follow checks, in time constants (95 % of a step)."""
FLOW_WINDOW_TAUS = 2.0
"""Window of a pipe's follow check after its dead time, in time constants (86 %)."""
RANGE_SPAN_TAUS = 5.0
"""How far back the range check looks, in time constants (an initial state decays to 0.7 %)."""
SURFACE_STUCK_FACTOR = 6.0
"""A cover follows its pipe slowly: its stuck window is this many times ``stuck_s``."""
CHECK_PERIOD_S = 0.5
"""How often the follow, flow and stuck checks run (runaways: every tick)."""
FAST_FACTOR = 4.0
"""A plant may be this many times faster than its model and still pass the follow checks."""
UNKNOWN_TAU_S = 60.0
"""What a runaway check looks back over where the model gives no time constant."""
MIN_FLOW_GAIN = 0.8
"""A pipe's flow check runs only where it keeps this much of the tank's rise (of its settling
point's, with a cover reading): with less, where it settles depends on the unknown ambient
(or cover) more than on the tank."""
STANDING_TAU_FACTOR = 2.0
"""Standing water is allowed twice its model's time to settle towards its cover."""
MIN_FLOW_DUTY_PCT = 20.0
"""Below this pump duty the flow is too slow for a pipe's model to say how it should follow."""


class FollowCheck:
    """Outputs driven towards inputs through first-order lags, checked window by window.

    A window starts when an item becomes driven; its prediction starts from the output and,
    after ``dead`` seconds, moves with time constant ``tau`` towards ``gain`` of the way to
    the input (the rest of the heat is lost on the way, as to ambient). A second prediction
    does the same ``FAST_FACTOR`` times faster and without dead time: a plant quicker than
    its model ends a window lower after an input that rose and fell. The window's expected
    change is the smaller of the two (none if they disagree in sign); when the window ends,
    the output must have moved at least ``fraction`` of it (if it was at least
    ``min_change``), unless it already sits where its input is now (within the rest of the
    expected change): an input that rose and fell within the window leaves a quick plant
    back near where it started, having followed it. The next window starts from where the
    output is. An item that stops being driven drops its window.
    """

    def __init__(self, n: int, tau_s: np.ndarray | float, dead_s: np.ndarray | float,
                 window_s: np.ndarray | float, fraction: float, min_change_c: float,
                 gain: np.ndarray | float = 1.0) -> None:
        self.tau = np.broadcast_to(np.asarray(tau_s, dtype=float), (n,)).copy()
        self.gain = np.broadcast_to(np.asarray(gain, dtype=float), (n,)).copy()
        self.dead = np.broadcast_to(np.asarray(dead_s, dtype=float), (n,)).copy()
        self.window = np.broadcast_to(np.asarray(window_s, dtype=float), (n,)).copy()
        self.fraction = fraction
        self.min_change = min_change_c
        self.start = np.full(n, np.nan)
        self.y0 = np.zeros(n)
        self.pred = np.zeros(n)
        self.pred_fast = np.zeros(n)
        self.remaining = np.zeros(n)  # per item at the last update: where the input leads, less the output
        self.last_t = math.nan

    def reset(self) -> None:
        self.start[:] = np.nan
        self.last_t = math.nan

    def update(self, t: float, u: np.ndarray, y: np.ndarray, driven: np.ndarray,
               scale: np.ndarray | float = 1.0, gain: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray,
                                                                                        np.ndarray]:
        """Advance to ``t``; ``scale`` stretches tau and dead time (a slower flow); ``gain``
        replaces the one given at construction from now on (a share that changes with the flow).

        Returns, per item: whether a window ended now, the change the model predicted over
        it, and the change measured.
        """
        dt = 0.0 if math.isnan(self.last_t) else max(t - self.last_t, 0.0)
        self.last_t = t
        if gain is not None:
            given = np.asarray(gain, dtype=float)
            self.gain = (given.copy() if given.shape == self.gain.shape
                         else np.broadcast_to(given, self.gain.shape).copy())
        ok = driven & np.isfinite(u) & np.isfinite(y)
        self.start[~ok] = np.nan
        new = ok & np.isnan(self.start)
        if any_set(new):  # windows begin (most checks: every window is running already)
            self.start[new] = t
            self.y0[new] = y[new]
            self.pred[new] = y[new]
            self.pred_fast[new] = y[new]
        elapsed = t - self.start
        dead, tau = self.dead * scale, self.tau * scale
        running = ok & ~new
        moving = running & (elapsed >= dead)
        target = self.y0 + self.gain * (u - self.y0)
        self.pred = np.where(moving, self.pred + (1.0 - np.exp(-dt / tau)) * (target - self.pred), self.pred)
        self.pred_fast = np.where(running, self.pred_fast + (1.0 - np.exp(-dt * FAST_FACTOR / tau))
                                  * (target - self.pred_fast), self.pred_fast)
        due = running & (elapsed >= dead + self.window * scale)
        nominal, fast = self.pred - self.y0, self.pred_fast - self.y0
        expected = np.where(np.sign(nominal) == np.sign(fast),
                            np.sign(nominal) * np.minimum(np.abs(nominal), np.abs(fast)), 0.0)
        moved = y - self.y0
        self.remaining = target - y
        if any_set(due):  # windows end, and the next ones start from here
            self.start[due] = t
            self.y0[due] = y[due]
            self.pred[due] = y[due]
            self.pred_fast[due] = y[due]
        return due, expected, moved

    def lagging(self, due: np.ndarray, expected: np.ndarray, moved: np.ndarray) -> np.ndarray:
        """Windows that ended with less than ``fraction`` of an expected change, the output
        still short of its input by more than the rest of that change."""
        direction, size = np.sign(expected), np.abs(expected)
        return due & (size >= self.min_change) & (moved * direction < self.fraction * size) \
            & (self.remaining * direction > (1.0 - self.fraction) * size)


class RangeCheck:
    """One temperature that must stay within the range of its drivers over a span, plus a margin.

    The span is kept as buckets of the drivers' lowest and highest values, so that a
    tick costs a few comparisons whatever the span (the range over the buckets is taken
    again only when one is added).
    """

    def __init__(self, span_s: float, margin_c: float, bucket_s: float = 1.0) -> None:
        self.buckets = max(2, int(math.ceil(span_s / bucket_s)))
        self.bucket_s = bucket_s
        self.margin = margin_c
        self.reset()

    def reset(self) -> None:
        self.lows: list[float] = []
        self.highs: list[float] = []
        self.bucket_end = -math.inf
        self.low = math.inf  # over every bucket kept
        self.high = -math.inf

    def update(self, t: float, driver_low: float, driver_high: float, y: float) -> tuple[float, float] | None:
        """Record this tick's drivers; the range ``y`` has left, if it has.

        The first bucket also holds ``y`` itself: a lag starts from its own state, which
        has faded once the span has passed.
        """
        if not (math.isfinite(driver_low) and math.isfinite(driver_high) and math.isfinite(y)):
            self.reset()  # a gap in what drove it: start the span again
            return None
        if not self.lows:
            driver_low, driver_high = min(driver_low, y), max(driver_high, y)
        if t >= self.bucket_end:
            self.lows.append(driver_low)
            self.highs.append(driver_high)
            if len(self.lows) > self.buckets:
                del self.lows[0], self.highs[0]
            self.bucket_end = t + self.bucket_s
            self.low, self.high = min(self.lows), max(self.highs)  # once a bucket, not every tick
        else:
            self.lows[-1] = min(self.lows[-1], driver_low)
            self.highs[-1] = max(self.highs[-1], driver_high)
            self.low, self.high = min(self.low, driver_low), max(self.high, driver_high)
        low, high = self.low, self.high
        if y > high + self.margin or y < low - self.margin:
            return low, high
        return None


class StuckCheck:
    """Channels whose reading repeats exactly while something should have moved it: their
    driver moved ``span_c``, or their model says the gap to the driver pulls them that far
    within the window (``pull``, the least over the window)."""

    def __init__(self, n: int, stuck_s: np.ndarray | float, span_c: float) -> None:
        self.stuck_s = np.broadcast_to(np.asarray(stuck_s, dtype=float), (n,)).copy()
        self.span = span_c
        self.last = np.full(n, np.nan)
        self.since = np.full(n, np.nan)
        self.low = np.full(n, np.inf)
        self.high = np.full(n, -np.inf)
        self.pull = np.zeros(n)

    def reset(self) -> None:
        self.last[:] = np.nan

    def update(self, t: float, y: np.ndarray, driver: np.ndarray, eligible: np.ndarray,
               pull: np.ndarray | None = None) -> np.ndarray:
        """Which channels are stuck now."""
        restart = (y != self.last) | ~eligible | ~np.isfinite(y) | ~np.isfinite(driver)
        self.last = np.where(restart, y, self.last)
        self.since = np.where(restart, t, self.since)
        self.low = np.where(restart, driver, np.fmin(self.low, driver))
        self.high = np.where(restart, driver, np.fmax(self.high, driver))
        moved = self.high - self.low >= self.span
        if pull is not None:
            self.pull = np.where(restart, pull, np.fmin(self.pull, pull))
            moved |= self.pull >= self.span
        return ~restart & (t - self.since >= self.stuck_s) & moved


class LoopWatch:
    """Every plant watch of one loop; :meth:`check` gives the first problem or None."""

    def __init__(self, loop: LoopSpec, watch: WatchSpec) -> None:
        self.loop = loop
        self.w = watch
        tau_plate = loop.peltier.tau_s
        first = loop.patches[0].model.heat
        # A model that leaves a time constant at zero says nothing about that response: its
        # follow check is off, and the runaway check looks back over UNKNOWN_TAU_S.
        self.tank_known = first.c_co_j_k * first.r_co_k_w > 0
        tau_tank = first.c_co_j_k * first.r_co_k_w if self.tank_known else UNKNOWN_TAU_S
        # the plate towards its setpoint and the tank towards the plate: one check of two items
        self.drive_follow = FollowCheck(2, np.array([tau_plate, tau_tank]), 0.0,
                                        FOLLOW_WINDOW_TAUS * np.array([tau_plate, tau_tank]), watch.fraction,
                                        watch.min_change_c)
        # The flowing water draws heat from the tank too: through each flowing patch's R_w,
        # but never more than the flow itself carries (C_co dT/dt = (plate - T)/R_co - G (T - pipes)).
        self.r_tank = first.r_co_k_w
        index = {p.name: p.index for p in loop.patches}
        self.tails = np.array([index[b.patches[-1]] for b in loop.branches], dtype=int)  # each branch's last patch
        self.patch_g_w_k = np.array([1.0 / p.model.heat.r_w_k_w if p.model.heat.r_w_k_w > 0 else np.inf
                                     for p in loop.patches])  # 0 K/W: the flow is the limit
        self.branch_g_w_k = np.bincount([p.branch for p in loop.patches], self.patch_g_w_k, len(loop.branches))
        self.plate_range = RangeCheck(RANGE_SPAN_TAUS * tau_plate, watch.runaway_c)
        self.tank_range = RangeCheck(RANGE_SPAN_TAUS * tau_tank, watch.runaway_c)
        # Each branch's first patch: its pipe follows the tank while water flows.
        self.heads = np.array([next(p.index for p in loop.patches if p.name == b.patches[0]) for b in loop.branches],
                              dtype=int)
        pipe_models = [for_role(loop.patches[j].model, True).heat for j in self.heads]
        tau_pipe = np.array([m.tau_s if m.tau_s > 0 else UNKNOWN_TAU_S for m in pipe_models])
        # A flowing pipe settles between its water and its cover, by their conductances (less
        # what it loses to ambient): the water's is its R_w, or what the branch's share of the
        # flow carries if that is less (many branches open on one pump).
        def conductance(r_k_w: float, none: float = 0.0) -> float:
            return 1.0 / r_k_w if r_k_w > 0 else none

        self.head_g_water = np.array([conductance(m.r_w_k_w, np.inf) for m in pipe_models])  # 0 K/W: the flow limits
        self.head_g_cover = np.array([conductance(m.r_c_k_w) for m in pipe_models])
        self.head_g_amb = np.array([conductance(m.r_aw_k_w) for m in pipe_models])
        self.flow_follow = FollowCheck(len(self.heads), tau_pipe, np.array([m.dead_time_s for m in pipe_models]),
                                       FLOW_WINDOW_TAUS * tau_pipe, watch.fraction, watch.min_change_c)
        self.flow_checked = np.array([m.tau_s > 0 for m in pipe_models])
        # Behind a closed valve the pipe's water stands still and settles towards its cover
        # (C_w R_c), keeping what its path to ambient lets it (R_aw against R_c): it stays
        # within its cover's range plus what is left of where it started. Going past that
        # towards the tank is water leaking through.
        heads_model = [loop.patches[j].model.heat for j in self.heads]
        to_cover = np.array([m.r_aw_k_w / (m.r_c_k_w + m.r_aw_k_w) for m in heads_model])
        stand = np.array([m.c_w_j_k * m.r_c_k_w for m in heads_model])
        self.standing_checked = (to_cover >= MIN_FLOW_GAIN) & (stand > 0)
        self.standing_tau = STANDING_TAU_FACTOR * np.where(stand > 0, stand, UNKNOWN_TAU_S)
        n_heads = len(self.heads)
        self.standing_t0, self.standing_y0 = np.full(n_heads, np.nan), np.zeros(n_heads)
        self.standing_low, self.standing_high = np.zeros(n_heads), np.zeros(n_heads)
        self.branch_of = np.array([p.branch for p in loop.patches], dtype=int)
        n = len(loop.patches)
        # every channel in one check: the tank, then each patch's pipe, inlet and surface
        windows_s = np.concatenate([[watch.stuck_s], np.full(2 * n, watch.stuck_s),
                                    np.full(n, watch.stuck_s * SURFACE_STUCK_FACTOR)])
        self.stuck = StuckCheck(3 * n + 1, windows_s, watch.stuck_span_c)
        # How much of its gap to the pipe a cover closes over its stuck window (C_c R_c).
        tau_cover = np.array([p.model.heat.c_c_j_k * p.model.heat.r_c_k_w for p in loop.patches])
        self.cover_pull = np.where(tau_cover > 0, 1.0 - np.exp(-watch.stuck_s * SURFACE_STUCK_FACTOR
                                                                / np.where(tau_cover > 0, tau_cover, 1.0)), 0.0)
        self.low_flow_since: float | None = None
        self.next_check_t = -math.inf
        self._no_flow = np.zeros(len(loop.branches), dtype=bool)
        self._opened = np.zeros(len(loop.branches), dtype=bool)
        self._shut = np.zeros(len(loop.branches), dtype=bool)

    def reset(self) -> None:
        """Forget every window (after a reset or a pause: the plant starts from rest)."""
        self.standing_t0[:] = np.nan
        self._opened[:] = False
        self._shut[:] = False
        checks: list[FollowCheck | RangeCheck | StuckCheck] = [
            self.drive_follow, self.flow_follow, self.plate_range, self.tank_range, self.stuck]
        for check in checks:
            check.reset()
        self.low_flow_since = None
        self.next_check_t = -math.inf

    def check(self, readings: LoopReadings, wiring: LoopWiring, status: ActuatorStatus | None,
              sent: LoopCommand, valve_open: np.ndarray, t: float) -> str | None:
        """The first problem of the loop's plant at ``t``, or None.

        ``sent`` is the command last written (what drives the plant), ``valve_open`` which
        branches the host last opened. Runaways are checked every tick; the slower checks
        (follow, flow, stuck) every ``CHECK_PERIOD_S``, which their windows of seconds to
        minutes do not notice.
        """
        if status is None:
            return None
        plate, tank = status.peltier_c, self._tank(readings, status)
        drive = sent.peltier_setpoint_c if sent.peltier_enable else tank  # an idle plate settles at the tank
        flowing = self._no_flow
        known = len(valve_open) == len(flowing)  # which valves the host opened (unknown before a write)
        if status.pump_duty_pct > 0 and known and any_set(valve_open):
            flowing = np.asarray(valve_open, dtype=bool)
        if known:
            self._opened |= valve_open  # a valve open at any tick since the last check has let water in
            self._shut |= ~flowing  # and one shut (or the pump off) at any tick has stopped it
        problem = self._runaway(plate, tank, drive, flowing, readings, t)
        if problem or t < self.next_check_t:
            return problem
        self.next_check_t = t + CHECK_PERIOD_S
        opened, self._opened = self._opened, np.zeros_like(self._opened)
        steady = flowing & ~self._shut
        self._shut = np.zeros_like(self._shut)
        return (self._follow(plate, tank, drive, sent, status, flowing, readings, t)
                or self._flow(status, tank, steady, known, opened, readings, t)
                or self._stuck(plate, tank, steady, readings, wiring, t))

    # --- the checks ---------------------------------------------------------------------

    @staticmethod
    def _tank(readings: LoopReadings, status: ActuatorStatus) -> float:
        return float(readings.tank.value[0]) if len(readings.tank.value) and readings.tank.has[0] else status.tank_c

    def _runaway(self, plate: float, tank: float, drive: float, flowing: np.ndarray, readings: LoopReadings,
                 t: float) -> str | None:
        name = self.loop.name
        if math.isfinite(plate):
            beyond = self.plate_range.update(t, drive, drive, plate)
            if beyond is not None:
                return (f"heater watch: the Peltier plate of loop '{name}' reads {plate:.1f} degC, beyond "
                        f"everything that drove it over {RANGE_SPAN_TAUS * self.loop.peltier.tau_s:.0f} s "
                        f"({beyond[0]:.1f}..{beyond[1]:.1f} degC) by more than {self.w.runaway_c:g}: "
                        f"{'stuck heating' if plate > beyond[1] else 'stuck cooling'}, or the plate sensor")
        low = high = plate if math.isfinite(plate) else drive
        if any_set(flowing):  # the water coming back from the patches heats or cools the tank too
            pipe = readings.roles["pipe"]
            returning = pipe.value[flowing[self.branch_of] & pipe.has]
            if returning.size and all_set(np.isfinite(returning)):
                low = min(low, float(np.minimum.reduce(returning)))
                high = max(high, float(np.maximum.reduce(returning)))
        beyond = self.tank_range.update(t, low, high, tank)
        if beyond is not None:
            return (f"heater watch: the tank of loop '{name}' reads {tank:.1f} degC, beyond what heated or "
                    f"cooled it ({beyond[0]:.1f}..{beyond[1]:.1f} degC) by more than {self.w.runaway_c:g}: "
                    f"{'stuck heating' if tank > beyond[1] else 'stuck cooling'}, or the tank sensor")
        return None

    def _water_load_c(self, tank: float, status: ActuatorStatus, flowing: np.ndarray,
                      readings: LoopReadings) -> float:
        """How far below the plate the flowing water holds the tank now: R_co times the heat it
        draws per degC of plate. Each flowing branch draws through its patches' R_w, but no more
        than its share of the flow carries; then the water leaves at its last pipe's temperature."""
        if status.pump_duty_pct <= 0 or not any_set(flowing) or not math.isfinite(tank):
            return 0.0
        pipe = readings.roles["pipe"]
        seen = pipe.has & np.isfinite(pipe.value)
        gap = np.where(seen, tank - pipe.value, 0.0)
        carried = flow_capacity_w_k(status.pump_duty_pct / 100.0 * self.loop.pump.flow_ml_min) / int(flowing.sum())
        limited = carried < self.branch_g_w_k  # the flow is the limit: it returns at the tail's temperature
        through = np.bincount(self.branch_of, np.where(seen & np.isfinite(self.patch_g_w_k), self.patch_g_w_k * gap,
                                                       0.0), len(flowing))
        drawn = np.where(limited, carried * gap[self.tails], through)
        return self.r_tank * float(drawn[flowing].sum())

    def _follow(self, plate: float, tank: float, drive: float, sent: LoopCommand, status: ActuatorStatus,
                flowing: np.ndarray, readings: LoopReadings, t: float) -> str | None:
        name = self.loop.name
        # the tank follows the plate less what the water draws: the same lag towards plate - load
        towards = plate - self._water_load_c(tank, status, flowing, readings)
        known = math.isfinite(plate)  # without a plate reading neither window runs (each starts again)
        due, expected, moved = self.drive_follow.update(t, np.array([drive, towards]), np.array([plate, tank]),
                                                        np.array([known and sent.peltier_enable,
                                                                  known and self.tank_known]))
        lagging = self.drive_follow.lagging(due, expected, moved)
        window = self.drive_follow.window
        if lagging[0]:
            return (f"heater watch: the Peltier plate of loop '{name}' does not follow its setpoint: its model "
                    f"expects {expected[0]:+.1f} degC over {window[0]:.0f} s, it moved "
                    f"{moved[0]:+.1f} (Peltier or its driver failed, or the plate sensor)")
        if lagging[1]:
            return (f"heater watch: the tank of loop '{name}' does not follow the Peltier plate: the model expects "
                    f"{expected[1]:+.1f} degC over {window[1]:.0f} s, it moved {moved[1]:+.1f} "
                    f"(no heat reaches the water, or the tank sensor)")
        return None

    def _flow(self, status: ActuatorStatus, tank: float, flowing: np.ndarray, known: bool, opened: np.ndarray,
              readings: LoopReadings, t: float) -> str | None:
        """Flow meter against the pump; each branch's first pipe following the tank while its
        valve is open (``flowing``: at every tick since the last check), and standing still
        while it is closed (``opened``: open at any tick since the last check)."""
        loop, w = self.loop, self.w
        expected_flow = status.pump_duty_pct / 100.0 * loop.pump.flow_ml_min if any_set(flowing) else 0.0
        if math.isfinite(status.flow_ml_min) and expected_flow > 0 and \
                status.flow_ml_min < w.flow_min_fraction * expected_flow:
            if self.low_flow_since is None:
                self.low_flow_since = t
            elif t - self.low_flow_since >= w.flow_low_s:
                return (f"flow watch: loop '{loop.name}' reports {status.flow_ml_min:.0f} mL/min with the pump at "
                        f"{status.pump_duty_pct:.0f} % and {int(flowing.sum())} valve(s) open (expected about "
                        f"{expected_flow:.0f}): pump stalled, valves stuck closed or a tube blocked")
        else:
            self.low_flow_since = None
        pipe = readings.roles["pipe"]
        duty = status.pump_duty_pct
        scale = loop.pump.run_duty_pct / duty if duty > 0 else 1.0
        heads = pipe.value[self.heads]
        covers = readings.roles["surface"]
        towards, share = self._pipe_settles(status, tank, flowing, covers.has[self.heads], covers.value[self.heads])
        usable = (duty >= MIN_FLOW_DUTY_PCT) & pipe.has[self.heads] & self.flow_checked & (share >= MIN_FLOW_GAIN)
        due, expected, moved = self.flow_follow.update(t, towards, heads, flowing & usable, max(scale, 1.0),
                                                       gain=share)
        failed = self.flow_follow.lagging(due, expected, moved)
        standing = (~opened if duty > 0 and known else self._no_flow) & pipe.has[self.heads] \
            & covers.has[self.heads] & self.standing_checked
        leak = self._leaking(standing, covers.value[self.heads], heads, tank, t)
        if leak is not None:
            b, low, high = leak
            branch, patch = loop.branches[b], loop.patches[self.heads[b]]
            return (f"flow watch: the pipe of patch '{patch.name}', first on branch '{branch.name}', reads "
                    f"{heads[b]:.1f} degC behind closed valve {branch.valve}, where standing water stays within "
                    f"{low:.1f}..{high:.1f} degC (its cover, and what is left of where it started), with the tank at "
                    f"{tank:.1f} (valve stuck open, or a leak past it)")
        if any_set(failed):
            b = int(np.flatnonzero(failed)[0])
            branch, patch = loop.branches[b], loop.patches[self.heads[b]]
            return (f"flow watch: the pipe of patch '{patch.name}', first on branch '{branch.name}', does not follow "
                    f"the tank: its model expects {expected[b]:+.1f} degC, it moved {moved[b]:+.1f} (no flow through "
                    f"valve {branch.valve}: pump stalled, valve stuck closed or tube blocked; or the pipe sensor)")
        return None

    def _pipe_settles(self, status: ActuatorStatus, tank: float, flowing: np.ndarray, has_cover: np.ndarray,
                      cover_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per branch head: where its pipe settles from the water and its cover, and the share
        of the way there it keeps against ambient.

        With a cover reading that is (G_w T_tank + G_c T_cover) / (G_w + G_c); without one,
        the tank, and the share counts the cover's pull as a loss (the check then runs only
        where the water dominates, ``MIN_FLOW_GAIN``)."""
        n_flowing = max(int(flowing.sum()), 1)
        carried = flow_capacity_w_k(status.pump_duty_pct / 100.0 * self.loop.pump.flow_ml_min) / n_flowing
        g_w = np.minimum(self.head_g_water, carried)
        g_c, g_a = self.head_g_cover, self.head_g_amb
        seen = has_cover & np.isfinite(cover_c)
        with np.errstate(invalid="ignore", divide="ignore"):
            towards = np.where(seen, (g_w * tank + g_c * np.where(seen, cover_c, 0.0)) / (g_w + g_c), tank)
            share = np.where(seen, (g_w + g_c) / (g_w + g_c + g_a), g_w / (g_w + g_c + g_a))
        return np.where(np.isnan(towards), tank, towards), np.where(np.isnan(share), 0.0, share)

    def _leaking(self, standing: np.ndarray, cover: np.ndarray, pipe: np.ndarray, tank: float,
                 t: float) -> tuple[int, float, float] | None:
        """The first standing branch whose pipe went past its range towards the tank, with
        that range."""
        self.standing_t0[~standing] = np.nan
        fresh = standing & np.isnan(self.standing_t0)
        self.standing_t0[fresh] = t
        self.standing_y0[fresh] = pipe[fresh]
        self.standing_low = np.where(fresh, cover, np.fmin(self.standing_low, cover))
        self.standing_high = np.where(fresh, cover, np.fmax(self.standing_high, cover))
        left = np.exp(-(t - self.standing_t0) / self.standing_tau)  # of where it started
        low = self.standing_low - np.maximum(self.standing_low - self.standing_y0, 0.0) * left
        high = self.standing_high + np.maximum(self.standing_y0 - self.standing_high, 0.0) * left
        margin = 2.0 * self.w.min_change_c
        hot = standing & (tank > high + margin) & (pipe > high + margin)
        cold = standing & (tank < low - margin) & (pipe < low - margin)
        bad = np.flatnonzero(hot | cold)
        return (int(bad[0]), float(low[bad[0]]), float(high[bad[0]])) if bad.size else None

    def _stuck(self, plate: float, tank: float, flowing: np.ndarray, readings: LoopReadings, wiring: LoopWiring,
               t: float) -> str | None:
        # one check of every channel (see __init__): the tank is driven by the plate, a flowing
        # patch's pipe and inlet by the tank, a cover by its pipe (which also pulls it)
        n = len(self.loop.patches)
        patch_flowing = flowing[self.branch_of]
        pipe, inlet, surface = (readings.roles[role] for role in ("pipe", "inlet", "surface"))
        y = np.concatenate([[tank], pipe.value, inlet.value, surface.value])
        driver = np.concatenate([[plate], np.full(2 * n, tank), pipe.value])
        eligible = np.concatenate([[True], pipe.has & patch_flowing, inlet.has & patch_flowing, surface.has & pipe.has])
        pull = np.zeros(3 * n + 1)
        pull[2 * n + 1:] = np.abs(pipe.value - surface.value) * self.cover_pull
        stuck = self.stuck.update(t, y, driver, eligible, pull)
        if not any_set(stuck):
            return None
        item = int(np.flatnonzero(stuck)[0])
        if item == 0:
            return (f"sensor watch: the tank sensor of loop '{self.loop.name}' repeated {shown_c(tank)} degC for "
                    f"{self.w.stuck_s:g} s while the Peltier plate moved {self.w.stuck_span_c:g} degC or more: "
                    f"stuck")
        role, j = ("pipe", "inlet", "surface")[(item - 1) // n], (item - 1) % n
        by = "its pipe moved, or pulled it," if role == "surface" else "the tank moved"
        return (f"sensor watch: {role} sensor {wiring.refs[role][j]} of patch '{self.loop.patches[j].name}' "
                f"repeated {shown_c(y[item])} degC for {self.stuck.stuck_s[item]:g} s while {by} "
                f"{self.w.stuck_span_c:g} degC or more: stuck")
