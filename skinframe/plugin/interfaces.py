"""The interfaces that plugin kinds implement.

A *device* is one connection (a simulated loop, a board on CAN or serial, a DAQ). Its
class derives from :class:`Device` and from :class:`SensorSource`, :class:`LoopActuator`
or both; the registry reads which from the class (or, for a kind registered by its
dotted name, from what the registration says it provides). Controllers, observers and sinks derive
from :class:`Controller`, :class:`Observer` and :class:`Sink`; transports (what carries a
served skin to other processes, Zenoh say) from :class:`Transport`.

Everything here is called from the tick thread, and nothing may block past the tick, except
for transports: they are called from threads of their own (see :class:`Transport`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Protocol, Sequence

from skinframe.records import (
    ActuatorStatus,
    BoardCommand,
    ChannelFrame,
    Delivered,
    LoopCommand,
    LoopState,
    ObserverOutput,
)
from skinframe.spec import Layout, LoopSpec, PatchSpec, Scenario
from skinframe.thermal import LumpedNetwork

if TYPE_CHECKING:
    import numpy as np

    from skinframe.events.bus import Subscription


__all__ = ["DeviceContext", "Device", "SensorSource", "LoopActuator", "ScenarioTarget", "ControllerContext",
           "Controller", "ObserverContext", "Observer", "SinkContext", "Sink", "TransportContext", "TransportHost",
           "Transport", "LoopView", "SkinView"]


@dataclass
class DeviceContext:
    """What a device is built from: its name, kind, validated options and the layout.

    ``now`` returns the current time in the run's clock (seconds); the session sets it
    before :meth:`Device.open`. Readings must be stamped in that clock.
    """

    name: str
    kind: str
    options: Mapping[str, Any]
    layout: Layout
    now: Callable[[], float] = field(default=lambda: 0.0)


class Device(ABC):
    """A connection to hardware or a simulation. Closing is idempotent; use as a context manager.

    A device that sees something wrong on its link (a garbled frame, an unknown message,
    a board's fault report, a lost connection) calls :meth:`report_fault`, from any
    thread; the scheduler publishes each report as a fault event of the device's loop.
    """

    def __init__(self, context: DeviceContext) -> None:
        self.context = context
        self.pending_faults: deque[str] = deque(maxlen=1000)

    def report_fault(self, reason: str) -> None:
        """Queue a fault event (not a trip) about this device; thread-safe."""
        self.pending_faults.append(reason)

    def claims(self) -> list[str]:
        """The hardware this device drives, as names (``can-socketcan-can0-node1``), so that
        two daemons never drive the same board; none for a simulation."""
        return []

    @property
    def name(self) -> str:
        return self.context.name

    def open(self) -> None:
        """Connect. Called once, in layout order, before the first tick."""

    def link_counts(self) -> dict[str, int]:
        """What the device's link has counted so far, by kind (late writes, reconnects,
        dropped frames, ...), for status and the run's summary; none for a device without a
        link (the simulator). Called from other threads than the tick's: return a copy."""
        return {}

    def close(self) -> None:
        """Disconnect and release everything. Safe to call more than once."""

    def __enter__(self) -> "Device":
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SensorSource(ABC):
    """A device that delivers temperature channels."""

    @abstractmethod
    def read(self, now: float) -> ChannelFrame:
        """The latest value, status and timestamp of every channel; must not block."""


class LoopActuator(ABC):
    """A device that drives one loop: Peltier, pump, valves, and the host heartbeat."""

    @abstractmethod
    def write(self, command: BoardCommand, now: float) -> None:
        """Send ``command`` (called every tick; send on change and as the board requires)."""

    @abstractmethod
    def heartbeat(self, now: float, running: bool) -> None:
        """Tell the board the host is alive (every tick); ``running`` false means host safe."""

    @abstractmethod
    def status(self) -> ActuatorStatus:
        """The actuator's latest report of itself."""


class ScenarioTarget(ABC):
    """A device that can play touches and faults of a scenario (the simulator)."""

    @abstractmethod
    def apply_scenario(self, scenario: Scenario) -> None:
        """Take the touches and faults that concern this device's loop and channels."""


@dataclass
class ControllerContext:
    """What a controller is built from: its loop, options, period and the safety limits."""

    loop: LoopSpec
    options: Mapping[str, Any]
    period_s: float
    layout: Layout


class Controller(ABC):
    """Plans one loop's commands. One instance per loop.

    A controller that cannot plan well (a solver that failed, say) returns its best safe
    command and calls :meth:`report_fault`; the scheduler publishes each report as a
    fault event of the loop, attributed to the controller's plugin.
    """

    def __init__(self, context: ControllerContext) -> None:
        self.context = context
        self.pending_faults: list[str] = []

    def report_fault(self, reason: str) -> None:
        """Queue a fault event (not a trip) for the loop, e.g. ``'QP solve failed: ...'``."""
        self.pending_faults.append(reason)

    @abstractmethod
    def plan(self, state: LoopState) -> LoopCommand:
        """The command for the coming period, from the loop's state (called every ``period_s``)."""

    def reset(self) -> None:
        """Forget internal state (integrators, plans); called when a tripped loop is reset."""


    def prepare(self) -> None:
        """Do the one-time work the first plan would do (build models and solvers, fill
        caches), so that the first tick takes no longer than the others: the skin calls it
        once, after the devices open and before the first tick (and so before the first
        heartbeat a tick sends). It must not change what the plans compute. Default: nothing."""


@dataclass
class ObserverContext:
    """What an observer is built from: its loop, the patches it watches and its options.

    ``patch_index`` gives the positions of ``patches`` in the loop's patch arrays.
    """

    loop: LoopSpec
    patches: tuple[PatchSpec, ...]
    patch_index: tuple[int, ...]
    options: Mapping[str, Any]
    tick_s: float


class Observer(ABC):
    """Estimates contact heat flow and decides contact for a group of patches of one loop.

    Patches of a loop with the same observer kind and options share one instance, so an
    implementation works on arrays over all of them.
    """

    def __init__(self, context: ObserverContext) -> None:
        self.context = context

    @abstractmethod
    def update(self, state: LoopState) -> ObserverOutput:
        """Estimates for ``context.patches`` (in that order) from the loop's state."""


    def prepare(self) -> None:
        """Do the one-time work the first update would do (build models and solvers, fill
        caches), so that the first tick takes no longer than the others: the skin calls it
        once, after the devices open and before the first tick (and so before the first
        heartbeat a tick sends). It must not change what the updates compute. Default: nothing."""

    def startup_warnings(self) -> list[tuple[str, str]]:
        """What the observer tells its user once, as the run starts: ``(patch name, sentence)``
        for each patch that its sensors and network let it see poorly (how late it finds a
        firm grasp, what it misses). The core publishes each as a fault event that does not
        latch (nothing is wrong with the plant) and logs it. Default: none."""
        return []

    def times_contacts(self) -> np.ndarray | None:
        """Per patch of ``context.patches``: whether the safety guard may time its contacts from
        this observer's ``contact`` flags, i.e. whether a contact of many minutes comes out as
        one contact (or as pieces with gaps shorter than ``safety.contact_gap_s``). Where it
        does not, the guard holds the patch to every ``safety.contact_limits`` row at all times,
        as if a contact had gone on since the start. None: every patch (the default); an
        observer that cannot keep a long contact whole on some patches must say so here."""
        return None

    @classmethod
    def assumed_network(cls, options: Mapping[str, Any]) -> LumpedNetwork | None:
        """The lumped network this kind assumes with ``options``, if it assumes one and takes
        its values as options named as :class:`~skinframe.thermal.LumpedNetwork`'s fields:
        ``skinframe tune`` then fits it to the cover and writes what it determined into the
        loop's observer section. Default: None (the tune leaves the observer alone)."""
        return None

    def misfit(self) -> np.ndarray | None:
        """Per patch of ``context.patches``: how many times as wide as the noise it was told
        its innovations at rest are (1 where its model of the patch holds; NaN where it has not
        learnt that yet), or None if it does not say. The core's model check warns about a
        patch whose misfit stays large. Default: None."""
        return None


@dataclass
class SinkContext:
    """What a sink is built from: its name, options and the layout."""

    name: str
    options: Mapping[str, Any]
    layout: Layout

    def path(self, key: str = "path") -> Path:
        """The file option ``key``, ``~`` expanded, relative to the layout file's folder (as
        every path in a layout is), or to the working directory for a layout not from a file."""
        path = Path(self.options[key]).expanduser()
        source = self.layout.source
        if not path.is_absolute() and source and Path(source).is_file():
            path = Path(source).resolve().parent / path
        return path


class Sink(ABC):
    """Receives every event (in its own thread, from a bounded queue)."""

    def __init__(self, context: SinkContext) -> None:
        self.context = context

    @abstractmethod
    def handle(self, event: Delivered) -> None:
        """Store or forward one event (a contact or fault event, or an EventsLost notice)."""

    def handle_batch(self, events: list[Delivered]) -> None:
        """Every event queued since the last call, in order (the session calls this; a sink
        that can store many at once, in one transaction say, overrides it)."""
        for event in events:
            self.handle(event)

    def flush(self) -> None:
        """Make everything handled so far durable."""

    def last_seq(self) -> int | None:
        """The highest event number this sink has kept from earlier runs, or ``None`` for a
        sink that keeps nothing. The skin numbers its events after the highest of these, so
        that numbers are never reused across restarts."""
        return None

    def close(self) -> None:
        """Flush and release; safe to call more than once."""


@dataclass
class TransportContext:
    """What a transport is built from: its name, validated options and the layout."""

    name: str
    options: Mapping[str, Any]
    layout: Layout


class TransportHost(Protocol):
    """What the daemon offers a transport: its skin's history, control and state. Every
    method may be called from any thread."""

    @property
    def token(self) -> str | None:
        """The daemon's control token (``--token-file``), or None: then no control is allowed."""

    def replay(self, after: int, flt: Any, limit: int) -> list[tuple[int, bytes]]:
        """Stored events after number ``after`` matching ``flt`` (an EventFilter), at most
        ``limit``, as (number, JSON line); the store's, else the daemon's ring of recent ones."""

    def seq_before(self, wall_t: float) -> int:
        """The number of the last event numbered before Unix time ``wall_t`` (0: none)."""

    def last_seq(self) -> int:
        """The number of the last event stored (or numbered, without a store)."""

    def control(self, request: dict[str, Any], who: str) -> dict[str, Any]:
        """Run a control request (the socket API's: ``op`` ``status``, ``set``, ``pause``,
        ``resume``, ``clear``) on the tick thread, through the safety guard; its reply."""

    def state(self, after_t: float | None = None, timeout_s: float = 0.0) -> dict[str, Any] | None:
        """The skin's telemetry (run time ``t``, Unix ``wall_t``, ``mono`` the monotonic clock
        when it was taken, and ``loops``, per loop: patch names,
        temperatures, targets, heat flows), taken by the tick at the highest rate a
        transport asked for. With ``timeout_s``, the first taken after run time ``after_t``,
        waiting for it that long; else the latest. None if there is none (yet)."""


class Transport(ABC):
    """Carries a served skin's events, telemetry and control to other processes.

    The daemon calls :meth:`start` once its endpoint listens, then :meth:`deliver` with
    every chunk of events once stored, in order, from a thread of the transport's own (a
    slow transport holds up neither the tick nor other subscribers; it is told what it
    missed if its queue overflows), and :meth:`stop` before the endpoint stops.
    """

    telemetry_hz: float = 0.0
    """How often the daemon samples :meth:`TransportHost.state` for this transport (0: never)."""

    def __init__(self, context: TransportContext) -> None:
        self.context = context

    @abstractmethod
    def start(self, host: TransportHost) -> None:
        """Open the transport; raise (a :class:`~skinframe.errors.SkinframeError` saying
        what) if it cannot, and the daemon does not start."""

    @abstractmethod
    def deliver(self, batch: Sequence[tuple[Delivered, bytes]]) -> None:
        """Stored events (and ``lost`` notices), with their JSON lines, in order."""

    def stop(self, reason: str) -> None:
        """Close; safe to call more than once."""


class LoopView(Protocol):
    """What a plugin sees of one running loop."""

    @property
    def spec(self) -> LoopSpec:
        """The loop as the layout declares it."""

    @property
    def state(self) -> LoopState | None:
        """Its state at the last tick (``None`` before the first)."""


class SkinView(Protocol):
    """What the ``skinframe_start``, ``skinframe_tick`` and ``skinframe_stop`` hooks see of
    the running skin (a :class:`skinframe.Skin`): enough to watch a run and to steer it the
    way the control API does, through the safety guard."""

    @property
    def layout(self) -> Layout:
        """The validated layout the skin was built from."""

    @property
    def loops(self) -> Sequence[LoopView]:
        """Its loops, in layout order."""

    def status(self) -> dict[str, Any]:
        """Per loop and patch what the skin knows now (plain Python values)."""

    def subscribe(self, callback: Callable[[Any], Any] | None = None, **filters: Any) -> Subscription:
        """Subscribe to the skin's events (see :meth:`skinframe.events.EventBus.subscribe`)."""

    def set_target(self, patch: str, target_c: float) -> None:
        """Set a patch's (or a glob's) target; refused outside the safety limits."""

