"""The safety guard: limits and trips that no plugin can turn off.

Every tick, for every loop, the guard checks the readings (sensor status, staleness,
temperatures against the trip limits, the board's own fault flags) and then the
controller's command (setpoint within the Peltier range and slew limit, no further
heating above ``cover_max_c`` nor cooling below ``cover_min_c``, duties within 0..1 and
0..100 %). The plant watches of :mod:`skinframe.safety.watch` check that each loop responds as
its model says (heater, flow, stuck sensors), and covers in long contact are held to the
narrower ``contact_limits``. A trip latches the loop in its safe state (Peltier disabled,
pump off, valves closed) with a fault event naming the reason, until
:meth:`SafetyGuard.reset` re-checks the readings and clears it. Other loops go on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from skinframe.arrays import any_set, readonly
from skinframe.errors import SafetyTrip
from skinframe.events.bus import FaultEvent
from skinframe.readings import STATUS_OK, LoopReadings, LoopWiring
from skinframe.records import ActuatorStatus, ChannelStatus, LoopCommand, describe_fault_flags, shown_c
from skinframe.spec import Layout, LoopSpec, PatchSpec

from .watch import LoopWatch

CLEAR_GRACE_S = 1.0
"""After a reset, how long the board may take to clear its fault flags."""
STATUS_WORDS = {int(s): s.name.lower().replace("_", " ") for s in ChannelStatus}


@dataclass
class LoopTrip:
    """A latched trip: when, who noticed, why; ``cleared_t`` when a reset cleared it (None
    while it holds)."""

    t: float
    source: str
    reason: str
    loop: str = ""
    cleared_t: float | None = None


def slewed_setpoint(loop: LoopSpec, setpoint_c: float, last_c: float | None, tick_s: float) -> float:
    """The Peltier setpoint the guard lets through before any cover limit: within the
    Peltier's range, and no further from the last one sent (``last_c``, None: none yet) than
    its slew rate allows in a tick."""
    setpoint = min(max(setpoint_c, loop.peltier.min_c), loop.peltier.max_c)
    if last_c is not None:
        step = loop.peltier.rate_c_s * tick_s
        setpoint = min(max(setpoint, last_c - step), last_c + step)
    return setpoint


class SafetyGuard:
    """Checks readings and commands of every loop; holds the latched trips."""

    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        self.limits = layout.safety
        self.stale_after_s = layout.safety.stale_ticks * layout.tick_s + 1e-6
        self.trips: dict[str, LoopTrip] = {}
        self.history: list[LoopTrip] = []
        """Every trip of the run in order, the cleared ones too (a run's outcome counts them all)."""
        self.events: list[FaultEvent] = []
        self.clearing: dict[str, float] = {}  # loop -> until when board fault flags may still show
        self._last_setpoint: dict[str, float] = {}
        self._branches: dict[str, np.ndarray] = {}
        self.paused: dict[str, str] = {}  # loop -> who paused it (held safe, not a fault)
        self.watches = {name: LoopWatch(loop, layout.safety.watch) for name, loop in layout.loops.items()}
        self.contact_since = {name: np.full(len(loop.patches), np.nan) for name, loop in layout.loops.items()}
        self.contact_seen = {name: np.full(len(loop.patches), np.nan) for name, loop in layout.loops.items()}
        self._timing = {name: False for name in layout.loops}  # any contact_since set (read every tick)
        self.untimed: dict[str, np.ndarray] = {}  # loop -> patches held to the contact limits at all times
        self._untimed_bounds: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # loop -> their (low, high)
        self._trip_limits = {name: (readonly(np.full(len(loop.patches), self.limits.trip_min_c)),
                                    readonly(np.full(len(loop.patches), self.limits.trip_max_c)))
                             for name, loop in layout.loops.items()}

    # --- trips ----------------------------------------------------------------------

    def is_tripped(self, loop: str) -> bool:
        return loop in self.trips

    def trip(self, loop: str, t: float, source: str, reason: str) -> None:
        """Latch ``loop`` in its safe state; the first trip of a latch emits a fault event."""
        if loop in self.trips:
            return
        self.trips[loop] = trip = LoopTrip(t, source, reason, loop)
        self.history.append(trip)
        self.clearing.pop(loop, None)
        patches = self.layout.loops[loop].patch_names()
        self.events.append(FaultEvent(t, source, reason, loop, patches, latched=True))

    def trip_all(self, t: float, source: str, reason: str) -> None:
        """Latch every loop in its safe state (see :meth:`trip`)."""
        for name in self.layout.loops:
            self.trip(name, t, source, reason)

    def take_events(self) -> list[FaultEvent]:
        """The fault events the guard raised since the last call (trips and resets; pauses
        and resumes are the skin's control events)."""
        events, self.events = self.events, []
        return events

    def is_clearing(self, loop: str) -> bool:
        """Whether ``loop`` was reset and its board has not yet reported its faults cleared:
        its commands then carry the protocol's clear-fault flag."""
        return loop in self.clearing

    def board_reported(self, loop: str, fault_flags: int) -> None:
        """The board of ``loop`` reported ``fault_flags``: a reset is complete once they are 0."""
        if fault_flags == 0:
            self.clearing.pop(loop, None)

    def reset(self, loop: str, readings: LoopReadings | None, wiring: LoopWiring | None, t: float) -> None:
        """Clear a latched trip if the readings are healthy now; raises :class:`SafetyTrip` if not."""
        if loop not in self.trips:
            return
        if readings is not None and wiring is not None:
            problem = self._reading_problem(self.layout.loops[loop], readings, wiring)
            if problem:
                raise SafetyTrip(f"loop '{loop}' cannot be reset: {problem}")
        self.trips.pop(loop).cleared_t = t
        self.watches[loop].reset()
        self.clearing[loop] = t + CLEAR_GRACE_S
        self._last_setpoint.pop(loop, None)
        self.events.append(FaultEvent(t, "safety", "trip cleared by reset", loop,
                                      self.layout.loops[loop].patch_names(), latched=False))

    def pause(self, loop: str, who: str) -> bool:
        """Hold ``loop`` in its safe state until :meth:`resume` (an operator's pause, not a trip).
        True if it was not paused already."""
        if loop in self.paused:
            return False
        self.paused[loop] = who
        self._last_setpoint.pop(loop, None)
        return True

    def resume(self, loop: str) -> bool:
        """End a pause (a latched trip, if any, stays until reset). True if it was paused."""
        if self.paused.pop(loop, None) is None:
            return False
        self.watches[loop].reset()
        return True

    def check_target(self, patch: PatchSpec, target_c: float) -> None:
        """Raise :class:`SafetyTrip` if ``target_c`` is outside the layout's target limits."""
        low, high = self.limits.target_min_c, self.limits.target_max_c
        if not (math.isfinite(target_c) and low <= target_c <= high):
            raise SafetyTrip(f"target {target_c:g} degC for patch '{patch.name}' is outside the safety "
                             f"limits {low:g}..{high:g} degC")

    # --- readings -------------------------------------------------------------------

    def check_readings(self, loop: LoopSpec, readings: LoopReadings, wiring: LoopWiring,
                       status: ActuatorStatus | None, t: float, sent: LoopCommand | None = None,
                       valve_open: np.ndarray | None = None) -> None:
        """Trip ``loop`` on a faulted, stale or out-of-limit reading, a board fault, or a
        plant that does not respond as its model says to ``sent`` (the command last written)
        with ``valve_open`` (the branches last opened)."""
        if loop.name in self.trips:
            return
        problem = self._reading_problem(loop, readings, wiring)
        if problem is None and status is not None:
            if status.fault_flags and t > self.clearing.get(loop.name, -math.inf):
                problem = f"board '{loop.actuator}' reports: {describe_fault_flags(status.fault_flags)}"
            elif t - status.stamp > self.stale_after_s:
                problem = f"board '{loop.actuator}' silent for {t - status.stamp:.2f} s"
        if problem is None and sent is not None and loop.name not in self.paused:
            problem = self.watches[loop.name].check(readings, wiring, status, sent,
                                                    valve_open if valve_open is not None else np.zeros(0, bool), t)
        if problem:
            self.trip(loop.name, t, "safety", problem)

    def _reading_problem(self, loop: LoopSpec, readings: LoopReadings, wiring: LoopWiring) -> str | None:
        lim = self.limits
        flat, n = readings.flat, len(loop.patches)
        assert flat is not None  # LoopReadings fills it
        # every channel at once; the roles one by one below only to name what is wrong
        covers = slice(0, 2 * n)  # pipe, then surface (ROLES' order)
        if not (any_set(flat.has & ((flat.status != STATUS_OK) | (flat.age_s > self.stale_after_s)))
                or any_set(flat.has[covers] & ((flat.value[covers] > lim.trip_max_c)
                                               | (flat.value[covers] < lim.trip_min_c)))):
            return None
        for role, r in [*readings.roles.items(), ("tank", readings.tank)]:
            bad = r.has & ((r.status != STATUS_OK) | (r.age_s > self.stale_after_s))
            if any_set(bad):
                j = int(np.flatnonzero(bad)[0])
                what = self._what(loop, role, j, wiring)
                if r.status[j] != ChannelStatus.OK:
                    return f"{what}: {STATUS_WORDS.get(int(r.status[j]), f'status {int(r.status[j])}')}"
                return f"{what}: stale (no sample for {r.age_s[j]:.2f} s)"
        for role in ("pipe", "surface"):
            r = readings.roles[role]
            if not any_set(r.has):
                continue
            hot = r.has & (r.value > lim.trip_max_c)
            cold = r.has & (r.value < lim.trip_min_c)
            for mask, word, limit in ((hot, "above", lim.trip_max_c), (cold, "below", lim.trip_min_c)):
                if any_set(mask):
                    j = int(np.flatnonzero(mask)[0])
                    return (f"{self._what(loop, role, j, wiring)} reads {shown_c(r.value[j])} degC, {word} the trip "
                            f"limit {limit:g} degC")
        return None

    @staticmethod
    def _what(loop: LoopSpec, role: str, j: int, wiring: LoopWiring) -> str:
        if role == "tank":
            return f"tank sensor {loop.tank} of loop '{loop.name}'"
        return f"{role} sensor {wiring.refs[role][j]} of patch '{loop.patches[j].name}'"

    # --- commands -------------------------------------------------------------------

    def _branch_of(self, loop: LoopSpec) -> np.ndarray:
        """Each patch's branch index (built once per loop)."""
        cached = self._branches.get(loop.name)
        if cached is None:
            cached = self._branches[loop.name] = np.array([p.branch for p in loop.patches], dtype=int)
        return cached

    def hold_untimed(self, loop: str, untimed: np.ndarray) -> None:
        """The patches of ``loop`` (a mask over its patches) whose contacts their observer does
        not time (:meth:`~skinframe.plugin.interfaces.Observer.times_contacts`): each is held to
        every contact limit at all times, as if a contact had gone on since the start."""
        mask = np.asarray(untimed, dtype=bool)
        if not any_set(mask):
            self.untimed.pop(loop, None)
            self._untimed_bounds.pop(loop, None)
            return
        low, high = (a.copy() for a in self._trip_limits[loop])
        for row in self.limits.contact_limits:
            if row.max_c is not None:
                high[mask] = np.minimum(high[mask], row.max_c)
            if row.min_c is not None:
                low[mask] = np.maximum(low[mask], row.min_c)
        self.untimed[loop] = readonly(mask.copy())
        self._untimed_bounds[loop] = (readonly(low), readonly(high))

    def untimed_notices(self, loop: LoopSpec) -> list[tuple[str, str]]:
        """``(patch name, sentence)`` for each patch of ``loop`` held to the contact limits at
        all times where that narrows what the cover limits alone allow, or leaves its target
        out of reach: what a user must know at start-up."""
        untimed = self.untimed.get(loop.name)
        if untimed is None:
            return []
        lim = self.limits
        out = []
        for j in np.flatnonzero(untimed):
            patch = loop.patches[j]
            low, high = self._held_range(loop.name, patch)
            unreachable = not low <= patch.target_c <= high
            narrower_low, narrower_high = low > lim.cover_min_c, high < lim.cover_max_c
            if not (narrower_low or narrower_high or unreachable):
                continue
            kept = (f"within {low:g}..{high:g} degC" if narrower_low and narrower_high else
                    f"at or above {low:g} degC" if narrower_low else f"at or below {high:g} degC")
            text = (f"patch '{patch.name}': its observer does not time its contacts, so the guard holds it to every "
                    f"safety.contact_limits row at all times: its cover is kept {kept}, and "
                    f"{lim.contact_tolerance_c:g} degC beyond that trips the loop")
            if unreachable:
                text += f"; its target of {patch.target_c:g} degC is outside that and will not be reached"
            out.append((patch.name, text))
        return out

    def notice_held_target(self, loop: LoopSpec, patch: PatchSpec, target_c: float, t: float) -> bool:
        """Say (a fault event, not latched) when a target set at run time for a patch held to
        the contact limits at all times (:meth:`hold_untimed`) lies outside them: the guard
        keeps the cover within them, so the target will not be reached. True if it said so."""
        untimed = self.untimed.get(loop.name)
        if untimed is None or not untimed[patch.index]:
            return False
        low, high = self._held_range(loop.name, patch)
        if low <= target_c <= high:
            return False
        self.events.append(FaultEvent(
            t, "safety", f"patch '{patch.name}': target {target_c:g} degC set, outside {low:g}..{high:g} degC, where "
                         "the guard holds this patch at all times (its observer does not time its contacts, so every "
                         "safety.contact_limits row applies): it will not be reached",
            loop.name, (patch.name,), latched=False))
        return True

    def _held_range(self, loop: str, patch: PatchSpec) -> tuple[float, float]:
        """The (low, high) cover range a patch of ``loop`` held at all times is kept within."""
        low, high = self._untimed_bounds[loop]
        return float(low[patch.index]), float(high[patch.index])

    def contact_limits(self, loop: LoopSpec, contact: np.ndarray | None, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Per patch, the (low, high) cover limits its contact allows now (the trip limits
        for patches not in contact); tracks when each contact started. A contact that stopped
        less than ``contact_gap_s`` ago is still timed, and its limits still hold. A patch whose
        contacts are not timed (:meth:`hold_untimed`) is held to every row at all times."""
        since, seen = self.contact_since[loop.name], self.contact_seen[loop.name]
        n = len(since)
        lim = self.limits
        untimed = self.untimed.get(loop.name)
        low, high = self._untimed_bounds[loop.name] if untimed is not None else self._trip_limits[loop.name]
        if contact is None or len(contact) != n:
            return low, high
        touching = np.asarray(contact, dtype=bool)
        if not any_set(touching) and not self._timing[loop.name]:
            return low, high
        low, high = self._trip_limits[loop.name]
        seen[touching] = t
        with np.errstate(invalid="ignore"):
            gone = ~touching & ~(t - seen <= lim.contact_gap_s)  # never seen, or gone longer than the gap
        since[gone] = np.nan
        since[touching & np.isnan(since)] = t
        timed = ~np.isnan(since)
        self._timing[loop.name] = any_set(timed)
        held = np.where(timed, t - since, -1.0)
        if untimed is not None:
            held = np.where(untimed, np.inf, held)
        for row in lim.contact_limits:
            applies = held >= row.after_s
            if row.max_c is not None:
                high = np.where(applies, np.minimum(high, row.max_c), high)
            if row.min_c is not None:
                low = np.where(applies, np.maximum(low, row.min_c), low)
        return low, high

    def _in_contact(self, loop: str) -> bool:
        """Whether any patch of ``loop`` is in a contact the guard is timing, or held to the
        contact limits at all times."""
        return self._timing[loop] or loop in self.untimed

    def _contact_problem(self, loop: LoopSpec, readings: LoopReadings, low: np.ndarray, high: np.ndarray,
                         t: float) -> str | None:
        surface, pipe = readings.roles["surface"], readings.roles["pipe"]
        cover = np.where(surface.has, surface.value, pipe.value)
        tol = self.limits.contact_tolerance_c
        for bad, word, limit in ((cover > high + tol, "above", high), (cover < low - tol, "below", low)):
            if any_set(bad):
                j = int(np.flatnonzero(bad)[0])
                untimed = self.untimed.get(loop.name)
                if untimed is not None and untimed[j]:
                    return (f"contact limit: patch '{loop.patches[j].name}', whose contacts its observer does not time "
                            f"and which is held to its contact limits at all times, reads {shown_c(cover[j])} degC, "
                            f"{word} the {limit[j]:g} degC limit (tolerance {tol:g})")
                held = t - self.contact_since[loop.name][j]
                return (f"contact limit: patch '{loop.patches[j].name}' has been in contact for {held / 60:.1f} min "
                        f"and reads {shown_c(cover[j])} degC, {word} the {limit[j]:g} degC limit for a contact that long "
                        f"(tolerance {tol:g})")
        return None

    def guard_command(self, loop: LoopSpec, command: LoopCommand, readings: LoopReadings, t: float,
                      contact: np.ndarray | None = None) -> LoopCommand:
        """The command that may be sent: clamped, or the safe command if the loop is tripped.

        ``contact`` (per patch, from the observers) applies the contact limits.
        """
        n_branches = len(loop.branches)
        contact_low, contact_high = self.contact_limits(loop, contact, t)
        if loop.name not in self.trips and self._in_contact(loop.name):
            problem = self._contact_problem(loop, readings, contact_low, contact_high, t)
            if problem:
                self.trip(loop.name, t, "safety", problem)
        if loop.name in self.trips or loop.name in self.paused:
            return LoopCommand.safe(n_branches)
        duty = np.asarray(command.valve_duty, dtype=float)
        if duty.shape != (n_branches,):
            self.trip(loop.name, t, "safety", f"controller returned {duty.size} valve duties for "
                                              f"{n_branches} branches")
            return LoopCommand.safe(n_branches)
        if command.peltier_enable and not math.isfinite(command.peltier_setpoint_c):
            self.trip(loop.name, t, "safety", f"controller returned Peltier setpoint {command.peltier_setpoint_c}")
            return LoopCommand.safe(n_branches)
        duty = np.minimum(np.maximum(np.where(np.isnan(duty), 0.0, duty), 0.0), 1.0)  # NaN: closed
        pump = command.pump_duty_pct if math.isfinite(command.pump_duty_pct) else 0.0
        pump = min(max(pump, 0.0), 100.0)
        if not command.peltier_enable:
            self._last_setpoint.pop(loop.name, None)
            return LoopCommand(float("nan"), False, pump, duty)
        lim = self.limits
        setpoint = slewed_setpoint(loop, command.peltier_setpoint_c, self._last_setpoint.get(loop.name),
                                   self.layout.tick_s)
        pipe_r, surface_r = readings.roles["pipe"], readings.roles["surface"]
        pipe, surface = np.where(pipe_r.has, pipe_r.value, np.nan), np.where(surface_r.has, surface_r.value, np.nan)
        hottest, coldest = np.fmax(pipe, surface), np.fmin(pipe, surface)
        high, low = np.minimum(lim.cover_max_c, contact_high), np.maximum(lim.cover_min_c, contact_low)
        too_hot, too_cold = hottest > high, coldest < low
        any_hot, any_cold = any_set(too_hot), any_set(too_cold)
        if any_hot:
            setpoint = min(setpoint, float(np.min(high[too_hot])))
        if any_cold:
            setpoint = max(setpoint, float(np.max(low[too_cold])))
        tank = readings.tank.value[0] if len(readings.tank.value) else np.nan
        if any_hot or any_cold:
            branch = self._branch_of(loop)
            # Water no cooler than a hot patch (or no warmer than a cold one) must not reach it.
            hot_b = np.bincount(branch[too_hot & ~(tank < hottest)], minlength=n_branches) > 0
            cold_b = np.bincount(branch[too_cold & ~(tank > coldest)], minlength=n_branches) > 0
            duty = np.where(hot_b | cold_b, 0.0, duty)
        self._last_setpoint[loop.name] = setpoint
        return LoopCommand(setpoint, True, pump, duty)
