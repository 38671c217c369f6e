"""Typed, immutable layout objects (what :func:`skinframe.config.reader.load_layout` returns)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Iterator, Mapping

from .thermal import ThermalModel

NAME_PATTERN = re.compile(r"\A[A-Za-z0-9_][A-Za-z0-9_.\-]*\Z")
CHANNEL_PATTERN = re.compile(r"\A([A-Za-z0-9_][A-Za-z0-9_.\-]*)/ch(\d{1,4})\Z")

# Hard limits (docs/explanation/safety.md). A layout may narrow them, never widen them.
HARD_TARGET_MIN_C = 15.0
HARD_TARGET_MAX_C = 41.0
HARD_TRIP_MIN_C = 10.0
HARD_TRIP_MAX_C = 43.0
BOARD_PELTIER_MIN_C = -10.0
BOARD_PELTIER_MAX_C = 60.0
PLAUSIBLE_READING_C = 200.0
"""A reading beyond this magnitude is no temperature a water-cooled skin can have: its patch
is invalid for controllers and observers (the guard trips the loop on it anyway)."""


def frozen_map(d: Mapping[str, Any] | None = None) -> Mapping[str, Any]:
    """A read-only view of a copy of ``d``."""
    return MappingProxyType(dict(d or {}))


@dataclass(frozen=True)
class ChannelRef:
    """A sensor channel of a device, written ``device/chN`` in a layout."""

    device: str
    channel: int

    @classmethod
    def parse(cls, text: str) -> "ChannelRef":
        m = CHANNEL_PATTERN.match(text.strip())
        if not m:
            raise ValueError("a channel written device/chN, e.g. board1/ch3")
        return cls(m.group(1), int(m.group(2)))

    def __str__(self) -> str:
        return f"{self.device}/ch{self.channel}"


@dataclass(frozen=True)
class KindSpec:
    """A plugin section: which kind, and its validated options."""

    kind: str
    options: Mapping[str, Any] = field(default_factory=frozen_map)


@dataclass(frozen=True)
class DeviceSpec:
    """A named connection (a simulated loop, a CAN or serial board, a DAQ)."""

    name: str
    kind: str
    options: Mapping[str, Any]


@dataclass(frozen=True)
class ControllerSpec:
    """A loop's controller kind, how often it plans, and its options."""

    kind: str
    period_s: float
    options: Mapping[str, Any]


@dataclass(frozen=True)
class PeltierSpec:
    """Limits of a loop's Peltier setpoint (degC), its slew rate (degC/s), its plate's lag (s)."""

    min_c: float
    max_c: float
    rate_c_s: float
    tau_s: float = 10.0
    """Time constant of the plate following its setpoint (the board's own Peltier control);
    the guard's heater watch expects this response."""


@dataclass(frozen=True)
class PumpSpec:
    """The pump: nominal flow at 100 % duty, and the duty used when it runs."""

    flow_ml_min: float
    run_duty_pct: float


@dataclass(frozen=True)
class PatchGeometry:
    """Where a patch sits on the robot: a frame (``link``) and, in it, the patch's centre
    (``position_m``, metres) and outward surface normal (``normal``, a unit vector); its
    area in m^2 and the robot's body part. Each is None where the layout does not say."""

    link: str | None = None
    position_m: tuple[float, float, float] | None = None
    normal: tuple[float, float, float] | None = None
    area_m2: float | None = None
    body_part: str | None = None

    def fields(self) -> dict[str, Any]:
        """What the layout gives, as a contact event's fields (absent ones left out)."""
        return {k: v for k, v in (("link", self.link), ("position_m", self.position_m), ("normal", self.normal),
                                  ("area_m2", self.area_m2), ("body_part", self.body_part)) if v is not None}


@dataclass(frozen=True)
class PatchSpec:
    """One patch: where it sits in its loop, its sensors, its target and its model.

    ``branch`` is the index of its branch in the loop, ``position`` its place along the
    branch in flow order (0 first), ``index`` its place in the loop's patch arrays.
    """

    name: str
    loop: str
    index: int
    branch: int
    position: int
    valve: int
    pipe: ChannelRef
    surface: ChannelRef | None
    inlet: ChannelRef | None
    target_c: float
    weight: float
    model: ThermalModel
    observer: KindSpec | None
    geometry: PatchGeometry = PatchGeometry()

    def sensor_refs(self) -> Iterator[tuple[str, ChannelRef]]:
        """(role, channel) for every sensor the patch has."""
        for role in ("pipe", "surface", "inlet"):
            ref = getattr(self, role)
            if ref is not None:
                yield role, ref


@dataclass(frozen=True)
class BranchSpec:
    """A parallel branch of a loop: one valve, patches in series in flow order."""

    name: str
    valve: int
    patches: tuple[str, ...]


@dataclass(frozen=True)
class LoopSpec:
    """One water loop: actuator device, limits, controller, tank sensor, branches, patches.

    ``valve_period_s`` is the period over which a branch's valve duty becomes open time.
    """

    name: str
    actuator: str
    peltier: PeltierSpec
    pump: PumpSpec
    controller: ControllerSpec
    tank: ChannelRef | None
    branches: tuple[BranchSpec, ...]
    patches: tuple[PatchSpec, ...]
    valve_period_s: float = 120.0

    def patch_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.patches)

    def devices_used(self) -> set[str]:
        """Every device the loop reads from or writes to."""
        used = {self.actuator}
        if self.tank is not None:
            used.add(self.tank.device)
        for patch in self.patches:
            used.update(ref.device for _, ref in patch.sensor_refs())
        return used


@dataclass(frozen=True)
class ContactLimit:
    """From ``after_s`` seconds of continuous contact on, a patch's cover must stay within
    ``min_c..max_c`` (None: the trip limit stands)."""

    after_s: float
    max_c: float | None = None
    min_c: float | None = None


DEFAULT_CONTACT_LIMITS = (
    # ISO 13732-3: 15 degC is the pain threshold of skin on a cold surface; a contact of a
    # minute or more takes the skin towards the surface's temperature.
    ContactLimit(60.0, min_c=15.0),
    # IEC 60601-1: 41 degC for applied parts touching a person for 10 min or more; ISO
    # 13732-1 puts the burn threshold at 48 degC for 10 min and 43 degC for 8 h.
    ContactLimit(600.0, max_c=41.0),
)


@dataclass(frozen=True)
class WatchSpec:
    """The guard's plant watches (see :mod:`skinframe.safety.watch`).

    A temperature driven towards another must make at least ``fraction`` of the change the
    loop's model expects over its window, if that change is ``min_change_c`` or more; a
    temperature beyond everything that drove it (and the model's prediction) by
    ``runaway_c`` has run away. A channel that repeats its value exactly for ``stuck_s``
    while what drives it moved ``stuck_span_c`` is stuck. A reported flow below
    ``flow_min_fraction`` of the duty's expected flow for ``flow_low_s`` is a flow fault.
    """

    fraction: float = 0.25
    min_change_c: float = 1.0
    runaway_c: float = 5.0
    stuck_s: float = 10.0
    stuck_span_c: float = 0.5
    flow_min_fraction: float = 0.1
    flow_low_s: float = 2.0


@dataclass(frozen=True)
class ModelCheckSpec:
    """The run-time model check (see :mod:`skinframe.safety.modelcheck`).

    Each patch's gain and time constant are estimated from the last ``memory_s`` of the
    run (regression rows of ``window_s`` each) and compared with its model: off by more
    than ``drift_fraction`` (and by more than the estimate's uncertainty), the check
    publishes a warning. ``ambient_c`` is what the patches lose heat to. An observer whose
    innovations at rest are ``observer_misfit`` times as wide as the noise it was told, or
    wider, gets a warning too.
    """

    enabled: bool = True
    drift_fraction: float = 0.2
    observer_misfit: float = 3.0
    memory_s: float = 1800.0
    window_s: float = 10.0
    ambient_c: float = 22.0


@dataclass(frozen=True)
class SafetySpec:
    """Safety limits (degC). Layouts may only narrow the hard limits of docs/explanation/safety.md.

    Targets must lie in ``target_min_c..target_max_c``. Above ``cover_max_c`` (below
    ``cover_min_c``) the guard stops the Peltier from heating (cooling) the loop further.
    A cover or pipe reading above ``trip_max_c`` or below ``trip_min_c`` trips the loop.
    ``stale_ticks``: a reading older than this many ticks is a sensor fault.
    ``overrun_ticks``: this many deadline overruns in a row trip every loop.
    ``model_check``: the warning when a patch no longer answers as its model says.
    ``contact_limits``: narrower limits for covers in long contact (the observer's contact
    state), enforced as clamps and, beyond ``contact_tolerance_c``, as a trip. A contact
    that stops for less than ``contact_gap_s`` goes on being timed (a hand lifted for a
    moment, or a contact the observer told as two): what a cover does to skin builds up
    over the whole of it, and the limits hold through the gap.
    """

    target_min_c: float = HARD_TARGET_MIN_C
    target_max_c: float = HARD_TARGET_MAX_C
    cover_min_c: float = HARD_TARGET_MIN_C
    cover_max_c: float = HARD_TARGET_MAX_C
    trip_min_c: float = HARD_TRIP_MIN_C
    trip_max_c: float = HARD_TRIP_MAX_C
    stale_ticks: int = 3
    overrun_ticks: int = 10
    watch: WatchSpec = field(default_factory=WatchSpec)
    model_check: ModelCheckSpec = field(default_factory=ModelCheckSpec)
    contact_limits: tuple[ContactLimit, ...] = DEFAULT_CONTACT_LIMITS
    contact_tolerance_c: float = 0.5
    contact_gap_s: float = 60.0


@dataclass(frozen=True)
class SinkSpec:
    """A named event sink of some kind, with its options."""

    name: str
    kind: str
    options: Mapping[str, Any]


@dataclass(frozen=True)
class TransportSpec:
    """A named transport of some kind (what carries the served skin to other processes)."""

    name: str
    kind: str
    options: Mapping[str, Any]


@dataclass(frozen=True)
class Touch:
    """A simulated contact: which patch, when, how long, how warm and how firm.

    ``resistance_k_w`` is the skin-to-cover contact resistance at full contact; the
    contact ramps in and out over ``ramp_s``.
    """

    patch: str
    onset_s: float
    duration_s: float
    skin_c: float
    resistance_k_w: float
    ramp_s: float
    label: str


SENSOR_FAULTS = ("open", "short", "out_of_range", "stuck", "dropout")
ACTUATOR_FAULTS = ("peltier_stuck_heating", "peltier_stuck_cooling", "pump_stall")
VALVE_FAULTS = ("valve_stuck_open", "valve_stuck_closed")


@dataclass(frozen=True)
class FaultInjection:
    """A fault to inject into a simulated device.

    Sensor faults (``SENSOR_FAULTS``) act on ``channel``; valve faults on the valve whose
    index is ``channel``; the other actuator faults ignore it.
    """

    device: str
    channel: int
    kind: str
    at_s: float
    duration_s: float | None


@dataclass(frozen=True)
class TargetChange:
    """At ``at_s``, set the target of every patch matching the glob ``patch``."""

    at_s: float
    patch: str
    target_c: float


@dataclass(frozen=True)
class Scenario:
    """A script for a run: touches and sensor faults (for simulated devices), target changes."""

    touches: tuple[Touch, ...] = ()
    faults: tuple[FaultInjection, ...] = ()
    targets: tuple[TargetChange, ...] = ()
    source: str = ""


@dataclass(frozen=True)
class Layout:
    """A validated skin layout."""

    skin: str
    tick_s: float
    plugins: tuple[str, ...]
    devices: Mapping[str, DeviceSpec]
    loops: Mapping[str, LoopSpec]
    safety: SafetySpec
    sinks: Mapping[str, SinkSpec]
    scenario: Scenario
    source: str
    transports: Mapping[str, TransportSpec] = field(default_factory=frozen_map)

    def patches(self) -> Iterator[PatchSpec]:
        """Every patch of every loop, loop by loop in layout order."""
        for loop in self.loops.values():
            yield from loop.patches

    def patch(self, name: str) -> PatchSpec:
        for p in self.patches():
            if p.name == name:
                return p
        raise KeyError(name)

    def loop_of_actuator(self, device: str) -> LoopSpec | None:
        """The loop that ``device`` actuates, if any."""
        for loop in self.loops.values():
            if loop.actuator == device:
                return loop
        return None
