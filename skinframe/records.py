"""The records passed between the stages of a tick, the events, and what a tick and a run report.

Readings travel as arrays indexed by channel, states and estimates as arrays indexed by
a loop's patch order, so that a loop with hundreds of patches is handled with numpy
operations rather than per-patch Python calls.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, Union

import numpy as np

__all__ = ["ChannelStatus", "NO_SAMPLE", "ChannelFrame", "ActuatorStatus", "FAULT_FLAG_NAMES", "describe_fault_flags", "shown_c",
           "LoopCommand", "BoardCommand", "LoopState", "ObserverOutput", "ContactEvent", "FaultEvent", "ControlEvent", "EventsLost", "DELIVERED_TYPES",
           "Event", "Delivered", "StageStats", "TickInfo", "RunOutcome", "RunSummary"]


class ChannelStatus(IntEnum):
    """Per-channel status codes, as on the reference board's wire (docs/protocol.md)."""

    OK = 0
    OPEN_CIRCUIT = 1
    SHORT = 2
    OUT_OF_RANGE = 3
    STALE = 4


NO_SAMPLE = -np.inf
"""Timestamp of a channel that has never been sampled."""


@dataclass
class ChannelFrame:
    """The latest reading of every channel of one sensor device.

    ``values`` in degC (NaN where unknown), ``status`` as :class:`ChannelStatus`,
    ``stamp`` the time of the sample in the run's clock (seconds), ``NO_SAMPLE`` if none.
    All three arrays have one entry per channel of the device.
    """

    values: np.ndarray
    status: np.ndarray
    stamp: np.ndarray

    @classmethod
    def empty(cls, channels: int) -> "ChannelFrame":
        return cls(np.full(channels, np.nan), np.full(channels, int(ChannelStatus.STALE), dtype=np.int8),
                   np.full(channels, NO_SAMPLE))


@dataclass(frozen=True)
class ActuatorStatus:
    """What a loop's actuator reports about itself (LoopStatus on the reference board).

    ``fault_flags`` uses the bits of docs/protocol.md (bit 0 heartbeat lost, ...); ``stamp``
    is when the report was made, in the run's clock. ``tank_c`` is the board's own tank
    reading (NaN if it has none); a loop without a tank sensor uses it.
    """

    peltier_c: float
    pump_duty_pct: float
    flow_ml_min: float
    fault_flags: int
    stamp: float
    tank_c: float = float("nan")


FAULT_FLAG_NAMES = {
    0x01: "heartbeat lost (board in its safe state)",
    0x02: "Peltier over-temperature",
    0x04: "pump stalled or flow too low",
    0x08: "temperature channel fault",
    0x10: "command out of range",
}


def shown_c(value: float) -> str:
    """A temperature for a message: two decimals, or three significant digits for a value no
    sensor reads (``1e+308``, not a 309-digit number)."""
    return f"{value:.2f}" if abs(value) < 1e5 or not math.isfinite(value) else f"{value:.3g}"


def describe_fault_flags(flags: int) -> str:
    """Words for a fault_flags byte, e.g. ``'heartbeat lost (...), pump stalled ...'``."""
    words = [text for bit, text in FAULT_FLAG_NAMES.items() if flags & bit]
    unknown = flags & ~sum(FAULT_FLAG_NAMES)
    if unknown:
        words.append(f"unknown flags 0x{unknown:02X}")
    return ", ".join(words) or "none"


@dataclass(frozen=True)
class LoopCommand:
    """What a controller proposes for its loop.

    ``valve_duty`` has one entry per branch of the loop (layout order), each in 0..1; the
    write stage turns duties into on/off valve timing. ``peltier_setpoint_c`` is ignored
    while ``peltier_enable`` is false.
    """

    peltier_setpoint_c: float
    peltier_enable: bool
    pump_duty_pct: float
    valve_duty: np.ndarray

    @classmethod
    def safe(cls, branches: int) -> "LoopCommand":
        """The safe command: Peltier disabled, pump off, valves closed."""
        return cls(float("nan"), False, 0.0, np.zeros(branches))

    @property
    def is_safe(self) -> bool:
        return (not self.peltier_enable) and self.pump_duty_pct == 0.0 and not np.any(self.valve_duty > 0)


@dataclass(frozen=True)
class BoardCommand:
    """A command as a board receives it (LoopCommand on the wire): valves as a bit mask."""

    peltier_setpoint_c: float
    peltier_enable: bool
    pump_duty_pct: float
    valve_mask: int
    clear_fault: bool = False

    @classmethod
    def safe(cls) -> "BoardCommand":
        return cls(0.0, False, 0.0, 0, False)

    @property
    def is_safe(self) -> bool:
        """Peltier off, pump off, valves closed."""
        return not self.peltier_enable and self.pump_duty_pct == 0 and self.valve_mask == 0


@dataclass
class LoopState:
    """Everything a controller or observer may know about its loop at one tick.

    Patch arrays are in the loop's patch order (``LoopSpec.patches``). Temperatures of
    roles a patch has no sensor for are NaN. ``controlled_c`` is what control acts on:
    the surface reading where a patch has one, else its pipe reading. ``valve_open``
    (per branch) is what the host last wrote to the valves, ``pump_duty_pct`` what the
    board reports running.
    """

    t: float
    tank_c: float
    peltier_c: float
    pump_duty_pct: float
    flow_ml_min: float
    fault_flags: int
    pipe_c: np.ndarray
    surface_c: np.ndarray
    inlet_c: np.ndarray
    target_c: np.ndarray
    controlled_c: np.ndarray
    valid: np.ndarray
    heat_flow_w: np.ndarray
    contact: np.ndarray
    last_command: LoopCommand
    tripped: bool = False
    valve_open: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))


@dataclass
class ObserverOutput:
    """An observer's result for the patches it watches (in the order it was given them).

    ``events`` are contact events without sequence numbers; the bus numbers them.
    """

    heat_flow_w: np.ndarray
    contact: np.ndarray
    events: list = field(default_factory=list)


# --- events ---------------------------------------------------------------------------

@dataclass(frozen=True)
class ContactEvent:
    """A contact starting or ending on a patch.

    ``t`` is when the event was decided (run clock, s); ``onset_s`` the estimated start
    of the contact, ``end_s`` its end (``None`` on ``start``). Heat flows in W (positive
    into the cover), ``energy_j`` so far. ``label`` is the observer's (``touch``,
    ``grasp``, ...), ``confidence`` in 0..1. The bus sets ``seq`` (never reused for a
    skin), ``run`` (the id of the daemon run that made it) and ``wall_t`` (Unix time when it
    was numbered), and the patch's place on the robot where the layout gives it
    (:class:`~skinframe.spec.PatchGeometry`: ``link``, ``position_m``, ``normal``,
    ``area_m2``, ``body_part``; None otherwise).
    """

    patch: str
    phase: str
    t: float
    onset_s: float
    end_s: float | None = None
    peak_w: float = 0.0
    mean_w: float = 0.0
    energy_j: float = 0.0
    label: str = "touch"
    confidence: float = 1.0
    seq: int = 0
    run: str = ""
    wall_t: float = 0.0
    link: str | None = None
    position_m: tuple[float, float, float] | None = None
    normal: tuple[float, float, float] | None = None
    area_m2: float | None = None
    body_part: str | None = None
    kind: str = field(default="contact", init=False)


@dataclass(frozen=True)
class FaultEvent:
    """Something went wrong: a trip, a sensor or plugin failure, a board fault.

    ``loop`` and ``patches`` say what it affects (empty when it is skin-wide, e.g. a sink
    failure); ``source`` who noticed (``safety``, ``plugin 'x' (...)``); ``latched``
    whether the loop stays in its safe state until reset. ``seq``, ``run`` and ``wall_t``
    as for :class:`ContactEvent`.
    """

    t: float
    source: str
    reason: str
    loop: str | None = None
    patches: tuple[str, ...] = ()
    latched: bool = False
    seq: int = 0
    run: str = ""
    wall_t: float = 0.0
    kind: str = field(default="fault", init=False)


@dataclass(frozen=True)
class ControlEvent:
    """Somebody changed a running skin: ``action`` is ``pause``, ``resume`` or ``set`` (a
    target), ``detail`` says what, ``source`` who (``control``: the control API, ``web``: the dashboard, ``scenario``).
    Not a fault: nothing went wrong. ``seq``, ``run`` and ``wall_t`` as for :class:`ContactEvent`.
    """

    t: float
    source: str
    action: str
    detail: str
    loop: str | None = None
    patches: tuple[str, ...] = ()
    seq: int = 0
    run: str = ""
    wall_t: float = 0.0
    kind: str = field(default="control", init=False)


@dataclass(frozen=True)
class EventsLost:
    """Delivered to a subscriber in place of events it cannot have: ones its full queue could
    not take, or, without an event store, ones before what the daemon still holds (an earlier
    run's). ``count`` is how many numbers are missing: after a daemon was killed some of them
    may never have been used (a restarted daemon numbers after every number reserved)."""

    count: int
    first_seq: int
    last_seq: int
    kind: str = field(default="lost", init=False)


Event = Union[ContactEvent, FaultEvent, ControlEvent]
Delivered = Union[ContactEvent, FaultEvent, ControlEvent, EventsLost]
DELIVERED_TYPES = (ContactEvent, FaultEvent, ControlEvent, EventsLost)
"""Every class a subscriber may receive (for ``isinstance``)."""


# --- ticks and runs ------------------------------------------------------------------

@dataclass
class StageStats:
    """Wall time of one stage over a run (seconds); keeps the last samples for percentiles."""

    count: int = 0
    total_s: float = 0.0
    max_s: float = 0.0
    samples: list[float] = field(default_factory=list)
    keep: int = 20000

    def add(self, dt: float) -> None:
        self.count += 1
        self.total_s += dt
        self.max_s = max(self.max_s, dt)
        if len(self.samples) < self.keep:
            self.samples.append(dt)
        else:
            self.samples[self.count % self.keep] = dt

    def percentile(self, q: float) -> float:
        return float(np.percentile(self.samples, q)) if self.samples else 0.0

    @property
    def mean_s(self) -> float:
        return self.total_s / self.count if self.count else 0.0


TICK_BUCKETS_S = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0)


class TickHistogram:
    """Counts of tick durations in fixed buckets (upper bounds ``bounds`` in seconds, then
    +Inf): what a Prometheus histogram reports, kept without storing samples."""

    def __init__(self, bounds: tuple[float, ...] = TICK_BUCKETS_S) -> None:
        self.bounds = bounds
        self.counts = [0] * (len(bounds) + 1)
        self.total_s = 0.0

    def add(self, dt: float) -> None:
        self.counts[bisect.bisect_left(self.bounds, dt)] += 1
        self.total_s += dt

    def cumulative(self) -> list[tuple[float, int]]:
        """(upper bound, ticks at most that long) per bucket, +Inf last."""
        out, running = [], 0
        for bound, count in zip((*self.bounds, math.inf), self.counts):
            running += count
            out.append((bound, running))
        return out


@dataclass
class TickInfo:
    """One tick, as a ``skinframe_tick`` wrapper sees it. ``states`` and ``timings`` are
    filled by the stages (``timings`` in wall seconds per stage)."""

    index: int
    t: float
    lateness_s: float = 0.0
    states: dict[str, LoopState] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    events: list[Event] = field(default_factory=list)


@dataclass
class RunOutcome:
    """What a skin says of its run at the end (the scheduler adds its timing to make a
    :class:`RunSummary`)."""

    events: int
    last_seq: int
    trips: dict[str, str]
    final: dict[str, dict[str, float]]
    links: dict[str, dict[str, int]]
    trip_history: list[dict[str, Any]]
    failures: list[str]


@dataclass
class RunSummary:
    """What a run did: time, speed, ticks, overruns, events, each loop's end state."""

    reason: str
    sim_s: float
    wall_s: float
    ticks: int
    overruns: int
    missed_ticks: int
    overruns_by_stage: dict[str, int]
    stage_stats: dict[str, StageStats]
    jitter: StageStats
    events: int
    trips: dict[str, str]
    final: dict[str, dict[str, float]]
    links: dict[str, dict[str, int]] = field(default_factory=dict)
    """Per device with a link, what it counted (late writes, reconnects, dropped frames)."""
    trip_history: list[dict[str, Any]] = field(default_factory=list)
    """Every trip of the run, cleared or not: ``loop``, ``t``, ``source``, ``reason``, ``cleared_t``."""
    failures: list[str] = field(default_factory=list)
    """Plugin failures that tripped nothing (a sink that raised, a device that did not close)."""
    last_seq: int = 0
    """The number of the run's last event (its first is ``last_seq - events + 1``)."""
    tick_time: StageStats = field(default_factory=StageStats)
    """Wall time of whole ticks (the first included)."""
    first_tick_s: float = math.nan
    """Wall time of the first tick."""

    @property
    def failed(self) -> bool:
        """Whether a loop tripped or a plugin failed during the run (``skinframe run`` exits 1)."""
        return bool(self.trip_history or self.failures)

    @property
    def speed(self) -> float:
        """Simulated seconds per wall second."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.inf
