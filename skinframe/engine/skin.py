"""A running skin: devices, loops, controllers, observers, the guard, the bus and the sinks.

Lifecycle: build (from a validated layout) -> :meth:`Skin.open` (devices in layout
order) -> ticks (:meth:`Skin.tick`, driven by :mod:`skinframe.engine.scheduler`) ->
:meth:`Skin.close` (every loop to its safe state, stop hooks each isolated, devices closed
in reverse order, each isolated). Use it as a context manager, or call :meth:`Skin.run`.

The skin owns the run's state: its loops (:class:`LoopRuntime`), the latest frame of
every sensor device, the guard, the bus. The tick's stages (:mod:`skinframe.engine.stages`)
change it through the methods here.
"""

from __future__ import annotations

import fnmatch
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Collection, Protocol, Sequence

import numpy as np

from skinframe.config.scenario import merge
from skinframe.errors import PluginError, SafetyTrip, plugin_context
from skinframe.events.bus import ControlEvent, EventBus, FaultEvent, Subscription
from skinframe.plugin.durable import DurableSink
from skinframe.plugin.interfaces import (
    Controller,
    ControllerContext,
    Device,
    DeviceContext,
    LoopActuator,
    Observer,
    ObserverContext,
    ScenarioTarget,
    SensorSource,
    Sink,
    SinkContext,
)
from skinframe.plugin.manager import Plugins, load_plugins
from skinframe.readings import LoopReadings, LoopWiring, SensorLayout
from skinframe.records import (
    BoardCommand,
    ChannelFrame,
    ContactEvent,
    Event,
    LoopCommand,
    LoopState,
    RunOutcome,
    RunSummary,
    TickInfo,
)
from skinframe.safety.guard import SafetyGuard
from skinframe.safety.modelcheck import LoopModelCheck
from skinframe.spec import Layout, LoopSpec, Scenario

from .clocks import Clock, SimulatedClock
from .scheduler import Scheduler
from .valves import ValveModulator

__all__ = ["Skin", "LoopRuntime", "ObserverGroup", "DrivenSink", "Recorder", "SINK_QUEUE"]

log = logging.getLogger("skinframe.engine.skin")

SINK_QUEUE = 10000
"""Events a sink may fall behind by before it is told how many it lost."""


class DrivenSink:
    """A sink whose events another part of the program delivers, instead of a thread of
    the skin's: the daemon's endpoint stores each chunk on its own event loop and streams it
    the moment it is stored, without a hand-over between threads.

    The subscription is made when the skin opens, so nothing published is missed, and the
    skin delivers whatever is left itself when it closes.
    """

    def __init__(self, subscription: Subscription, deliver: Callable[[list[Any]], None]) -> None:
        self.subscription = subscription
        self._deliver = deliver
        self._lock = threading.Lock()  # one delivery at a time, so events stay in order

    def deliver_pending(self) -> int:
        """Deliver everything queued now, as one batch; returns how many events that was."""
        with self._lock:
            items = self.subscription.take_all()
            if items:
                self._deliver(items)
        return len(items)


@dataclass
class ObserverGroup:
    """One observer instance and the loop patch indices it watches."""

    observer: Observer
    index: np.ndarray
    kind: str
    plugin: str
    announced: bool = False  # its start-up warnings were published


def observer_groups(spec: LoopSpec, registry: Any, tick_s: float) -> list[ObserverGroup]:
    """The observers of one loop: one per kind and options, over the patches that name them
    (built, not prepared; raises :class:`PluginError` naming the plugin whose build failed)."""
    groups: dict[tuple[str, tuple], list[int]] = {}
    for p in spec.patches:
        if p.observer is not None:
            key = (p.observer.kind, tuple(sorted((k, repr(v)) for k, v in p.observer.options.items())))
            groups.setdefault(key, []).append(p.index)
    observers = []
    for (kind_name, _), idx in groups.items():
        okind = registry.get("observer", kind_name)
        patches = tuple(spec.patches[i] for i in idx)
        options = patches[0].observer.options if patches[0].observer else {}
        ctx = ObserverContext(spec, patches, tuple(idx), options, tick_s)
        obs = Skin._build(okind.plugin, okind.name, None, f"observer of loop '{spec.name}'",
                          lambda: okind.factory(ctx))
        observers.append(ObserverGroup(obs, np.array(idx, dtype=int), okind.name, okind.plugin))
    return observers


def untimed_patches(spec: LoopSpec, groups: Sequence[ObserverGroup]) -> np.ndarray:
    """Per patch of the loop, whether an observer watches it and does not time its contacts
    (:meth:`Observer.times_contacts`): the guard then holds it to the contact limits at all
    times. An observer whose answer fails or is malformed times none of its patches (the
    safe reading); patches no observer watches are never in contact."""
    untimed = np.zeros(len(spec.patches), dtype=bool)
    for group in groups:
        try:
            timed = group.observer.times_contacts()
            if timed is not None:
                timed = np.asarray(timed, dtype=bool).reshape(len(group.index))
        except Exception as exc:
            log.warning("%s: observer of loop '%s': times_contacts() failed (%s: %s): the guard holds its "
                        "patches to the contact limits at all times", plugin_context(group.plugin, group.kind),
                        spec.name, type(exc).__name__, exc)
            timed = np.zeros(len(group.index), dtype=bool)
        if timed is not None:
            untimed[group.index] = ~timed
    return untimed


@dataclass
class LoopRuntime:
    """The live state of one loop."""

    spec: LoopSpec
    wiring: LoopWiring
    actuator: LoopActuator
    controller: Controller
    controller_plugin: str
    observers: list[ObserverGroup]
    modulator: ValveModulator
    target: np.ndarray
    branch_of: np.ndarray
    command: LoopCommand
    proposed: LoopCommand
    board_command: BoardCommand = field(default_factory=BoardCommand.safe)
    valve_open: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    next_control_t: float = 0.0
    state: LoopState | None = None
    readings: LoopReadings | None = None
    tripped: bool = False
    safe_write_failed: bool = False  # the last attempt to write the safe command raised
    devices: frozenset[str] = frozenset()
    last_complaint: str | None = None  # what was last out of range in the controller's command
    model_check: LoopModelCheck | None = None

    def observe(self, readings: LoopReadings, state: LoopState) -> None:
        """This tick's readings and the state built from them."""
        self.readings = readings
        self.state = state

    def apply_guarded(self, command: LoopCommand, tripped: bool) -> None:
        """The command the guard lets through this tick, and whether the loop is tripped."""
        self.command = command
        self.tripped = tripped
        if self.state is not None:
            self.state.tripped = tripped

    def board_command_for(self, t: float, *, clear_fault: bool) -> BoardCommand:
        """The board command of this tick's guarded command: valve duties become on/off
        states at ``t``; ``clear_fault`` asks the board to leave its safe state."""
        c = self.command
        self.valve_open = self.modulator.open_branches(c.valve_duty, t)
        self.board_command = BoardCommand(c.peltier_setpoint_c if c.peltier_enable else 0.0, c.peltier_enable,
                                          c.pump_duty_pct, self.modulator.mask_of(self.valve_open),
                                          clear_fault=clear_fault)
        return self.board_command

    def go_safe(self) -> None:
        """Command the safe state: Peltier off, pump off, valves closed (sent by the caller)."""
        self.command = self.proposed = LoopCommand.safe(len(self.spec.branches))
        self.board_command = BoardCommand.safe()
        self.valve_open = np.zeros(len(self.spec.branches), dtype=bool)


class Recorder(Protocol):
    """Where the publish stage sends telemetry (:class:`~skinframe.engine.telemetry.TelemetryRecorder`)."""

    def record(self, t: float, loops: Sequence[LoopRuntime]) -> None:
        """One tick's state of every loop."""

    def close(self) -> None:
        """No more ticks: flush and close."""


class Skin:
    """A skin built from a layout, ready to open and tick."""

    def __init__(self, layout: Layout, plugins: Plugins | None = None, *, scenario: Scenario | None = None) -> None:
        self.layout = layout
        self.plugins = plugins or load_plugins(layout.plugins)
        self.pm = self.plugins.pm
        self.bus = EventBus()
        self.guard = SafetyGuard(layout)
        self.scenario = merge(layout.scenario, scenario) if scenario else layout.scenario
        self._pending_targets = list(self.scenario.targets)
        self.devices: dict[str, Device] = {}
        self.device_plugin: dict[str, str] = {}
        for name, spec in layout.devices.items():
            kind = self.plugins.registry.get("device", spec.kind)
            self.devices[name] = self._build(kind.plugin, kind.name, name, "build",
                                             lambda: kind.factory(DeviceContext(name, spec.kind, spec.options, layout)))
            self.device_plugin[name] = kind.plugin
        self.sensor_sources = {n: d for n, d in self.devices.items() if isinstance(d, SensorSource)}
        channels = {n: self.plugins.registry.get("device", layout.devices[n].kind).channels for n in self.sensor_sources}
        self.sensor_layout = SensorLayout(channels)
        self.frames: dict[str, ChannelFrame] = {n: ChannelFrame.empty(c) for n, c in channels.items()}
        self.loops = [self._loop_runtime(spec) for spec in layout.loops.values()]
        for lr in self.loops:
            self.guard.hold_untimed(lr.spec.name, untimed_patches(lr.spec, lr.observers))
        self.sinks: dict[str, Sink] = {}
        for name, sink_spec in layout.sinks.items():
            kind = self.plugins.registry.get("sink", sink_spec.kind)
            self.sinks[name] = self._build(kind.plugin, kind.name, None, f"sink '{name}': build",
                                           lambda: kind.factory(SinkContext(name, sink_spec.options, layout)))
        kept = [seq for seq in (s.last_seq() for s in self.sinks.values()) if seq is not None]
        if kept:  # numbers are never reused: go on after the last stored event
            self.bus = EventBus(start_seq=max(kept) + 1)
        self.bus.place_contacts({p.name: p.geometry.fields() for p in layout.patches()})
        self._sink_subs: list[Subscription] = []
        self.driven: dict[str, DrivenSink] = {}
        self.clock: Clock = SimulatedClock(layout.tick_s)
        self.opened: list[str] = []
        self.closed = False
        self.start_t = 0.0
        self.recorder: Recorder | None = None
        self.published = 0
        self.failures: list[str] = []
        self._control_events: list[ControlEvent] = []
        self.prepare_s = 0.0
        """How long the controllers' and observers' preparation took (at open)."""
        """Plugin failures that tripped no loop (a sink or a stop hook that raised, a close that failed)."""

    # --- building ---------------------------------------------------------------------

    @staticmethod
    def _build(plugin: str, kind: str, device: str | None, what: str, make: Callable[[], Any]) -> Any:
        try:
            return make()
        except Exception as exc:
            raise PluginError(f"{plugin_context(plugin, kind, device)}: {what} failed: "
                              f"{type(exc).__name__}: {exc}") from exc

    def _loop_runtime(self, spec: LoopSpec) -> LoopRuntime:
        registry = self.plugins.registry
        ckind = registry.get("controller", spec.controller.kind)
        controller = self._build(ckind.plugin, ckind.name, None, f"controller of loop '{spec.name}'",
                                 lambda: ckind.factory(ControllerContext(spec, spec.controller.options,
                                                                         spec.controller.period_s, self.layout)))
        observers = observer_groups(spec, registry, self.layout.tick_s)
        actuator = self.devices[spec.actuator]
        assert isinstance(actuator, LoopActuator)
        n_b = len(spec.branches)
        checking = self.layout.safety.model_check
        model_check = LoopModelCheck(spec, checking) if checking.enabled else None
        return LoopRuntime(spec, LoopWiring(spec, self.sensor_layout), actuator, controller, ckind.plugin, observers,
                           ValveModulator(np.array([b.valve for b in spec.branches]), spec.valve_period_s),
                           np.array([p.target_c for p in spec.patches]), np.array([p.branch for p in spec.patches]),
                           LoopCommand.safe(n_b), LoopCommand.safe(n_b), devices=frozenset(spec.devices_used()),
                           valve_open=np.zeros(n_b, dtype=bool), model_check=model_check)

    # --- lifecycle ----------------------------------------------------------------------

    @property
    def durable_sink(self) -> str | None:
        """The name of the first durable sink (the event store the daemon streams from), if any."""
        return next((name for name, s in self.sinks.items() if isinstance(s, DurableSink)), None)

    def open(self, clock: Clock | None = None, *, driven_sinks: Collection[str] = ()) -> None:
        """Configure hooks, open every device in layout order, then start hooks.

        The sinks named in ``driven_sinks`` get no thread: their events wait in
        :attr:`driven` for whoever delivers them. On a failure, the devices already opened
        are closed again before the error is raised.
        """
        unknown = sorted(set(driven_sinks) - set(self.sinks))
        if unknown:
            raise ValueError(f"no sink named {', '.join(unknown)} (sinks: {', '.join(self.sinks) or 'none'})")
        if clock is not None:
            self.clock = clock
        try:
            self.pm.hook.skinframe_configure(layout=self.layout)
        except Exception as exc:
            raise PluginError(f"skinframe_configure refused the layout: {type(exc).__name__}: {exc}") from exc
        self.prepare()
        for name, device in self.devices.items():
            device.context.now = self.clock.now
            try:
                device.open()
            except Exception as exc:
                self.close(f"device '{name}' failed to open")
                raise PluginError(f"{plugin_context(self.device_plugin[name], self.layout.devices[name].kind, name)}: "
                                  f"open failed: {type(exc).__name__}: {exc}") from exc
            self.opened.append(name)
            if isinstance(device, ScenarioTarget):
                device.apply_scenario(self.scenario)
        for name, sink in self.sinks.items():
            if name in driven_sinks:
                self.driven[name] = DrivenSink(self.bus.subscribe(maxsize=SINK_QUEUE, name=f"sink {name}"),
                                               self._sink_callback(name, sink))
                continue
            self._sink_subs.append(self.bus.subscribe(self._sink_callback(name, sink), maxsize=SINK_QUEUE,
                                                      name=f"sink {name}", batch=True))
        try:
            self.pm.hook.skinframe_start(skin=self)
        except Exception as exc:
            self.close("a start hook failed")
            raise PluginError(f"skinframe_start failed: {type(exc).__name__}: {exc}") from exc

    def prepare(self) -> None:
        """Every controller's and observer's one-time work (:meth:`Observer.prepare`), before
        any device opens: a board starts its heartbeat watchdog with the first heartbeat, and
        the first tick must then be as quick as any other. Raises :class:`PluginError` naming
        the plugin whose preparation failed."""
        started = time.perf_counter()
        for lr in self.loops:
            parts: list[tuple[str, str, Any]] = [(lr.controller_plugin, f"controller of loop '{lr.spec.name}'",
                                                  lr.controller)]
            parts += [(g.plugin, f"observer of loop '{lr.spec.name}'", g.observer) for g in lr.observers]
            for plugin, what, part in parts:
                try:
                    part.prepare()
                except Exception as exc:
                    raise PluginError(f"plugin '{plugin}': {what}: prepare failed: {type(exc).__name__}: "
                                      f"{exc}") from exc
        self.prepare_s = time.perf_counter() - started
        log.info("controllers and observers prepared in %.2f s", self.prepare_s)

    def _sink_callback(self, name: str, sink: Sink) -> Callable[[list[Any]], None]:
        kind = self.layout.sinks[name].kind
        plugin = self.plugins.registry.get("sink", kind).plugin
        failed = False
        # a sink with its own handle_batch takes a batch at once; others get each event on its own,
        # so that one failing event does not cost them the rest of the batch
        batched = type(sink).handle_batch is not Sink.handle_batch

        def deliver(events: list[Any]) -> None:
            nonlocal failed
            for group in [events] if batched else [[e] for e in events]:
                try:
                    if batched:
                        sink.handle_batch(group)
                    else:
                        sink.handle(group[0])
                except Exception as exc:
                    log.error("%s: sink '%s' failed: %s", plugin_context(plugin, kind), name, exc)
                    if not failed:  # one fault event per sink, not one per event it fails on
                        failed = True
                        self.failures.append(f"{plugin_context(plugin, kind)}: sink '{name}' failed: "
                                             f"{type(exc).__name__}: {exc}")
                        self.bus.publish(FaultEvent(self.clock.now(), plugin_context(plugin, kind),
                                                    f"sink '{name}' failed: {type(exc).__name__}: {exc}"))
        return deliver

    def safe_all(self, t: float) -> None:
        """Send every loop's safe command and a host-safe heartbeat (errors logged, never raised)."""
        for lr in self.loops:
            lr.go_safe()
            name = lr.spec.actuator
            if name not in self.opened:
                continue
            try:
                lr.actuator.write(lr.board_command, t)
                lr.actuator.heartbeat(t, False)
            except Exception as exc:
                log.error("%s: safe-state write failed: %s", self.device_context(name), exc)

    # --- the tick -----------------------------------------------------------------------

    def tick(self, info: TickInfo) -> None:
        """Run one tick: the ``skinframe_tick`` hook, the core's stages inside every wrapper.

        A wrapper that raises leaves nothing of the tick to trust: every loop trips and is
        sent its safe command at once.
        """
        try:
            self.pm.hook.skinframe_tick(skin=self, tick=info)
        except Exception as exc:
            name = self.plugins.raised_in("skinframe_tick", exc)
            reason = f"plugin '{name}': skinframe_tick raised {type(exc).__name__}: {exc}"
            log.error(reason)
            self.guard.trip_all(info.t, f"plugin '{name}'", reason)
            self.safe_all(info.t)
            for lr in self.loops:
                lr.tripped = True
            self.publish(self.guard.take_events(), info.t)

    def trip_all(self, t: float, source: str, reason: str) -> None:
        """Latch every loop in its safe state (its commands go safe from the next guard stage)."""
        self.guard.trip_all(t, source, reason)

    def take_frame(self, device: str, frame: ChannelFrame) -> None:
        """The frame ``device`` delivered this tick; refused unless its shape is the device's."""
        expected = self.frames[device].values.shape
        if frame.values.shape != expected or frame.status.shape != expected or frame.stamp.shape != expected:
            raise ValueError(f"frame of shape {frame.values.shape}, expected {expected}")
        self.frames[device] = frame

    def device_source(self, device: str) -> str:
        """Who a trip of ``device``'s failure is attributed to: ``plugin 'x'``."""
        return f"plugin '{self.device_plugin[device]}'"

    def device_context(self, device: str) -> str:
        """How failures of ``device`` are attributed: ``plugin 'x' (kind 'k', device 'd')``."""
        return plugin_context(self.device_plugin[device], self.layout.devices[device].kind, device)

    def device_faults(self, t: float) -> list[FaultEvent]:
        """What devices reported about their links since the last call, as fault events."""
        events = []
        for name, dev in self.devices.items():
            if not dev.pending_faults:
                continue
            loop = self.layout.loop_of_actuator(name)
            source = self.device_context(name)
            while dev.pending_faults:
                events.append(FaultEvent(t, source, dev.pending_faults.popleft(), loop.name if loop else None,
                                         loop.patch_names() if loop else ()))
        return events

    def publish(self, events: Sequence[Event], t: float) -> None:
        """Number ``events`` on the bus and call the event hooks; a hook that raises trips every loop."""
        for numbered in self.bus.publish_many(list(events)):
            self.published += 1
            hook = "skinframe_contact" if isinstance(numbered, ContactEvent) else "skinframe_fault"
            for plugin, error in self.plugins.call_isolated(hook, event=numbered):
                self.guard.trip_all(t, f"plugin '{plugin}'", f"{error} (event {numbered.seq})")

    def outcome(self) -> RunOutcome:
        """What the run did: events numbered, trips (latched now, and every one of the run),
        each patch's last controlled and target temperature, link counts, plugin failures."""
        final: dict[str, dict[str, float]] = {}
        for lr in self.loops:
            if lr.state is None:
                continue
            for p in lr.spec.patches:
                final[p.name] = {"controlled_c": float(lr.state.controlled_c[p.index]),
                                 "target_c": float(lr.target[p.index])}
        history = [{"loop": trip.loop, "t": trip.t, "source": trip.source, "reason": trip.reason,
                    "cleared_t": trip.cleared_t} for trip in self.guard.history]
        return RunOutcome(self.bus.published, self.bus.last_seq,
                          {name: trip.reason for name, trip in self.guard.trips.items()}, final,
                          self.link_counts(), history, list(self.failures))

    def link_counts(self) -> dict[str, dict[str, int]]:
        """Per device with a link, what it has counted (late writes, reconnects, dropped
        frames by kind, ...); a device whose count fails is listed with no counts."""
        counts: dict[str, dict[str, int]] = {}
        for name, dev in self.devices.items():
            try:
                mine = dev.link_counts()
            except Exception as exc:
                log.warning("%s: link counts failed: %s: %s", self.device_context(name), type(exc).__name__, exc)
                mine = {}
            if mine or type(dev).link_counts is not Device.link_counts:
                counts[name] = dict(mine)
        return counts

    def scheduler(self, clock: Clock | None = None) -> Scheduler:
        """A scheduler for this skin under ``clock`` (default: the skin's), with the layout's
        overrun limit."""
        return Scheduler(self, clock or self.clock, overrun_ticks=self.layout.safety.overrun_ticks)

    def close(self, reason: str = "stopped") -> None:
        """Every loop to its safe state, stop hooks (isolated), devices closed in reverse order."""
        if self.closed:
            return
        self.closed = True
        t = self.clock.now()
        self.safe_all(t)
        for plugin, error in self.plugins.call_isolated("skinframe_stop", skin=self, reason=reason):
            self.failures.append(f"plugin '{plugin}': {error}")
        for name in reversed(self.opened):
            try:
                self.devices[name].close()
            except Exception as exc:
                log.error("%s: close failed: %s", self.device_context(name), exc)
                self.failures.append(f"{self.device_context(name)}: close failed: {type(exc).__name__}: {exc}")
        self.bus.close()
        for name, driven in self.driven.items():
            try:  # what its driver has not delivered yet
                driven.deliver_pending()
            except Exception as exc:
                log.error("sink '%s': last events not delivered: %s", name, exc)
                self.failures.append(f"sink '{name}': last events not delivered: {type(exc).__name__}: {exc}")
        for name, sink in self.sinks.items():
            try:
                sink.close()
            except Exception as exc:
                log.error("sink '%s': close failed: %s", name, exc)
                self.failures.append(f"sink '{name}': close failed: {type(exc).__name__}: {exc}")

    def __enter__(self) -> "Skin":
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close("interrupted" if exc[0] is KeyboardInterrupt else "error" if exc[0] else "stopped")

    # --- control API --------------------------------------------------------------------

    def loop_of_patch(self, patch: str) -> tuple[LoopRuntime, int]:
        for lr in self.loops:
            for p in lr.spec.patches:
                if p.name == patch:
                    return lr, p.index
        raise KeyError(f"no patch named '{patch}'")

    def set_target(self, patch: str, target_c: float, who: str = "control") -> None:
        """Set the target of ``patch`` (or every patch matching a glob); refused outside the
        limits. A ``control`` event says who set what."""
        matched = [p for p in self.layout.patches() if fnmatch.fnmatchcase(p.name, patch)]
        if not matched:
            raise KeyError(f"no patch matches '{patch}'")
        for p in matched:
            self.guard.check_target(p, target_c)
        by_loop: dict[str, list[str]] = {}
        now = self.clock.now()
        for p in matched:
            lr, j = self.loop_of_patch(p.name)
            lr.target[j] = target_c
            by_loop.setdefault(lr.spec.name, []).append(p.name)
            self.guard.notice_held_target(lr.spec, p, target_c, now)
        for loop, names in by_loop.items():
            self._control_event(who, "set", f"target {target_c:g} degC for {', '.join(names)}", loop, tuple(names))

    def _control_event(self, who: str, action: str, detail: str, loop: str,
                       patches: tuple[str, ...] | None = None) -> None:
        # one queue in the order operators acted (a set before a pause stays before it)
        if patches is None:
            patches = self.layout.loops[loop].patch_names()
        self._control_events.append(ControlEvent(self.clock.now(), who, action, detail, loop, patches))

    def take_control_events(self) -> list[ControlEvent]:
        """The control events since the last call (the publish stage takes them)."""
        events, self._control_events = self._control_events, []
        return events

    def reset(self, loop: str) -> None:
        """Clear a latched trip of ``loop`` after re-checking its readings (raises SafetyTrip if unhealthy)."""
        lr = self._loop(loop)
        self.guard.reset(loop, lr.readings, lr.wiring, self.clock.now())
        lr.controller.reset()
        lr.next_control_t = self.clock.now()

    def _loop(self, loop: str) -> LoopRuntime:
        lr = next((x for x in self.loops if x.spec.name == loop), None)
        if lr is None:
            raise KeyError(f"no loop named '{loop}' (loops: {', '.join(x.spec.name for x in self.loops)})")
        return lr

    def pause(self, loop: str, who: str = "control") -> None:
        """Hold ``loop`` in its safe state (Peltier off, pump off, valves closed) until :meth:`resume`."""
        self._loop(loop)
        if self.guard.pause(loop, who):
            self._control_event(who, "pause", "paused: held in its safe state", loop)

    def resume(self, loop: str, who: str = "control") -> None:
        """Let a paused loop run again (its controller starts afresh)."""
        lr = self._loop(loop)
        if self.guard.resume(loop):
            self._control_event(who, "resume", "resumed", loop)
            lr.controller.reset()
            lr.next_control_t = self.clock.now()

    def apply_due_targets(self, t: float) -> None:
        """Scenario target changes whose time has come."""
        while self._pending_targets and self._pending_targets[0].at_s <= t + 1e-9:
            change = self._pending_targets.pop(0)
            try:
                self.set_target(change.patch, change.target_c, who="scenario")
            except (KeyError, SafetyTrip) as exc:
                log.error("scenario target change at %.1f s refused: %s", change.at_s, exc)

    def status(self) -> dict[str, Any]:
        """Per loop and patch what the skin knows now: temperatures, targets, estimates,
        contacts, trips and pauses (plain Python values; NaN where there is no reading)."""
        loops: dict[str, Any] = {}
        for lr in self.loops:
            s = lr.state
            trip = self.guard.trips.get(lr.spec.name)
            loop: dict[str, Any] = {
                "tripped": trip.reason if trip else None, "paused": lr.spec.name in self.guard.paused,
                "peltier_c": s.peltier_c if s else math.nan, "tank_c": s.tank_c if s else math.nan,
                "pump_duty_pct": s.pump_duty_pct if s else math.nan, "fault_flags": s.fault_flags if s else 0,
                "peltier_setpoint_c": lr.board_command.peltier_setpoint_c if lr.board_command.peltier_enable else None,
                "patches": {}}
            for p in lr.spec.patches:
                j = p.index
                loop["patches"][p.name] = {
                    "target_c": float(lr.target[j]),
                    **({k: float(getattr(s, k)[j]) for k in ("controlled_c", "pipe_c", "surface_c", "inlet_c",
                                                              "heat_flow_w")} if s else {}),
                    "contact": bool(s.contact[j]) if s else False, "valid": bool(s.valid[j]) if s else False}
            loops[lr.spec.name] = loop
        return {"skin": self.layout.skin, "t": self.clock.now(), "last_seq": self.bus.last_seq, "loops": loops,
                "links": self.link_counts()}

    def subscribe(self, callback: Callable[[Any], Any] | None = None, **filters: Any) -> Subscription:
        """Subscribe to the skin's events (see :meth:`skinframe.events.bus.EventBus.subscribe`)."""
        return self.bus.subscribe(callback, **filters)

    def run(self, duration_s: float, *, clock: Clock | None = None, recorder: Recorder | None = None,
            on_tick: Callable[[TickInfo], None] | None = None) -> RunSummary:
        """Open, tick for ``duration_s`` of run time, close; returns the run's summary."""
        clock = clock or SimulatedClock(self.layout.tick_s)
        self.open(clock)
        self.recorder = recorder
        scheduler = self.scheduler(clock)
        reason = "duration reached"
        try:
            scheduler.run(duration_s, on_tick=on_tick)
        except KeyboardInterrupt:
            reason = "interrupted"
        except BaseException as exc:
            reason = f"error: {exc}"
            raise
        finally:
            if recorder is not None:
                recorder.close()
            self.close(reason)
        return scheduler.summary(reason)

