"""The tick cycle: read -> estimate -> control -> guard -> write -> publish.

The core implements the ``skinframe_tick`` hook itself to run the stages, so plugin
wrappers run around every tick. Every stage catches the failures of the plugins it
calls and attributes them: the loops concerned go to their safe state with a fault
event; the tick goes on for the others. Per-stage wall times are kept; under a
real-time clock, ticks that overrun their deadline are counted (with the slowest
stage), and a run of ``safety.overrun_ticks`` of them trips every loop.
"""

from __future__ import annotations

import logging
import math
import queue
import time
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from .bus import ContactEvent, FaultEvent
from .clocks import Clock
from .errors import plugin_context
from .hookspecs import hookimpl
from .plugins import Plugins
from .types import ActuatorStatus, BoardCommand, ChannelStatus, LoopCommand, LoopState

if TYPE_CHECKING:
    from .session import LoopRuntime, Skin

log = logging.getLogger("skinframe.scheduler")

STAGES = ("read", "estimate", "control", "guard", "write", "publish")


def call_isolated(plugins: Plugins, hook: str, **kwargs: Any) -> list[tuple[str, str]]:
    """Call every (non-wrapper) implementation of ``hook`` on its own.

    Failures are logged and returned as ``(plugin name, message)``; they never stop the
    other implementations from being called.
    """
    errors = []
    for impl in reversed(getattr(plugins.pm.hook, hook).get_hookimpls()):
        if impl.hookwrapper or impl.wrapper:
            continue
        try:
            impl.function(**{k: v for k, v in kwargs.items() if k in impl.argnames})
        except Exception as exc:
            msg = f"plugin '{impl.plugin_name}': {hook} raised {type(exc).__name__}: {exc}"
            log.error(msg)
            errors.append((impl.plugin_name, msg))
    return errors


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


@dataclass
class TickInfo:
    """One tick, as a ``skinframe_tick`` wrapper sees it. ``states`` and ``timings`` are
    filled by the stages (``timings`` in wall seconds per stage)."""

    index: int
    t: float
    lateness_s: float = 0.0
    states: dict[str, LoopState] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    events: list[Any] = field(default_factory=list)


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

    @property
    def speed(self) -> float:
        """Simulated seconds per wall second."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.inf


class _CoreTick:
    """The core's own implementation of ``skinframe_tick``: it runs the stages."""

    def __init__(self, scheduler: "Scheduler") -> None:
        self.scheduler = scheduler

    @hookimpl
    def skinframe_tick(self, tick: TickInfo) -> None:
        self.scheduler.run_stages(tick)


class Scheduler:
    """Runs a skin's ticks under a clock."""

    CORE_PLUGIN = "skinframe.core-tick"

    def __init__(self, skin: "Skin", clock: Clock, recorder: Any = None) -> None:
        self.skin = skin
        self.clock = clock
        self.recorder = recorder
        self.stats = {s: StageStats() for s in STAGES}
        self.jitter = StageStats()
        self.overruns = 0
        self.consecutive_overruns = 0
        self.missed_ticks = 0
        self.overruns_by_stage = {s: 0 for s in STAGES}
        self.ticks = 0
        self.events = 0
        self.t = 0.0
        self.wall_s = 0.0
        self._stop = False
        self._calls: queue.SimpleQueue[tuple[Callable[[], Any], Future]] = queue.SimpleQueue()
        pm = skin.plugins.pm
        if pm.has_plugin(self.CORE_PLUGIN):
            pm.unregister(name=self.CORE_PLUGIN)
        pm.register(_CoreTick(self), name=self.CORE_PLUGIN)

    def stop(self) -> None:
        """Ask the run to end after the current tick (thread-safe)."""
        self._stop = True

    def submit(self, call: Callable[[], Any]) -> Future:
        """Run ``call`` on the tick thread after the current tick (thread-safe); its result or
        exception comes back through the returned future. This is how other threads (the
        control API) change a running skin, which is not thread-safe itself."""
        future: Future = Future()
        self._calls.put((call, future))
        return future

    def _run_calls(self) -> None:
        while True:
            try:
                call, future = self._calls.get_nowait()
            except queue.Empty:
                return
            if not future.set_running_or_notify_cancel():
                continue
            try:
                future.set_result(call())
            except Exception as exc:
                future.set_exception(exc)

    # --- the run ----------------------------------------------------------------------

    def run(self, duration_s: float, on_tick: Callable[[TickInfo], None] | None = None) -> None:
        """Tick until ``duration_s`` of run time has passed (or :meth:`stop`)."""
        clock, skin = self.clock, self.skin
        last = int(round(duration_s / clock.tick_s)) if math.isfinite(duration_s) else None
        clock.start()
        wall0 = time.perf_counter()
        k = 0
        try:
            while (last is None or k <= last) and not self._stop:
                lateness = clock.wait(k)
                info = TickInfo(k, k * clock.tick_s, lateness)
                start = time.perf_counter()
                self._tick(info)
                elapsed = time.perf_counter() - start
                self.ticks += 1
                self.t = info.t
                self._account(info, elapsed)
                if on_tick is not None:
                    on_tick(info)
                self._run_calls()
                nxt = clock.next_tick(k)
                self.missed_ticks += nxt - k - 1
                k = nxt
        finally:
            self.wall_s = time.perf_counter() - wall0
            skin.plugins.pm.unregister(name=self.CORE_PLUGIN)
            while True:  # nothing runs after the last tick: say so rather than leave callers waiting
                try:
                    _, future = self._calls.get_nowait()
                except queue.Empty:
                    break
                if future.set_running_or_notify_cancel():
                    future.set_exception(RuntimeError("the skin stopped ticking"))

    def _tick(self, info: TickInfo) -> None:
        try:
            self.skin.plugins.pm.hook.skinframe_tick(tick=info)
        except Exception as exc:  # a tick wrapper raised: nothing of this tick can be trusted
            name = self._wrapper_of(exc)
            reason = f"plugin '{name}': skinframe_tick raised {type(exc).__name__}: {exc}"
            log.error(reason)
            self.skin.guard.trip_all(info.t, f"plugin '{name}'", reason)
            self.skin.safe_all(info.t)
            for lr in self.skin.loops:
                lr.tripped = True
            self._publish(self.skin.guard.events, info)
            self.skin.guard.events = []

    def _wrapper_of(self, exc: BaseException) -> str:
        codes = {impl.function.__code__: impl.plugin_name
                 for impl in self.skin.plugins.pm.hook.skinframe_tick.get_hookimpls()
                 if hasattr(impl.function, "__code__")}
        tb = exc.__traceback__
        found = "?"
        while tb is not None:
            found = codes.get(tb.tb_frame.f_code, found)
            tb = tb.tb_next
        return found

    def _account(self, info: TickInfo, elapsed: float) -> None:
        if not self.clock.realtime:
            return
        self.jitter.add(info.lateness_s)
        if elapsed > self.clock.budget_s:
            self.overruns += 1
            self.consecutive_overruns += 1
            slowest = max(info.timings, key=lambda stage: info.timings[stage]) if info.timings else "read"
            self.overruns_by_stage[slowest] += 1
            if self.consecutive_overruns == self.skin.layout.safety.overrun_ticks:
                self.skin.guard.trip_all(info.t, "scheduler", f"{self.consecutive_overruns} deadline overruns "
                                                              f"in a row (slowest stage: {slowest})")
        else:
            self.consecutive_overruns = 0

    # --- the stages -------------------------------------------------------------------

    def run_stages(self, tick: TickInfo) -> None:
        """The six stages of one tick (the core's ``skinframe_tick``)."""
        for stage in STAGES:
            start = time.perf_counter()
            getattr(self, f"_stage_{stage}")(tick)
            dt = time.perf_counter() - start
            tick.timings[stage] = dt
            self.stats[stage].add(dt)

    def _trip(self, lr: "LoopRuntime", t: float, source: str, reason: str) -> None:
        self.skin.guard.trip(lr.spec.name, t, source, reason)

    def _stage_read(self, tick: TickInfo) -> None:
        skin, t = self.skin, tick.t
        skin.apply_due_targets(t)
        failed: dict[str, str] = {}
        for name, dev in skin.sensor_sources.items():
            try:
                frame = dev.read(t)
                expected = skin.frames[name].values.shape
                if frame.values.shape != expected or frame.status.shape != expected or frame.stamp.shape != expected:
                    raise ValueError(f"frame of shape {frame.values.shape}, expected {expected}")
                skin.frames[name] = frame
            except Exception as exc:
                failed[name] = (f"{plugin_context(skin.device_plugin[name], skin.layout.devices[name].kind, name)}: "
                                f"read failed: {type(exc).__name__}: {exc}")
        self._device_faults(tick)
        values, status, stamp = skin.sensor_layout.concat(skin.frames)
        for name in failed:  # a device that failed to read has no valid channel this tick
            off = skin.sensor_layout.offset[name]
            status[off:off + skin.frames[name].values.size] = ChannelStatus.STALE
        for lr in skin.loops:
            for name in lr.devices & failed.keys():
                self._trip(lr, t, f"plugin '{skin.device_plugin[name]}'", failed[name])
            readings = lr.wiring.gather(values, status, stamp, t, skin.start_t)
            lr.readings = readings
            act_status: ActuatorStatus | None = None
            try:
                act_status = lr.actuator.status()
            except Exception as exc:
                name = lr.spec.actuator
                self._trip(lr, t, f"plugin '{skin.device_plugin[name]}'",
                           f"{plugin_context(skin.device_plugin[name], skin.layout.devices[name].kind, name)}: "
                           f"status failed: {type(exc).__name__}: {exc}")
            skin.guard.check_readings(lr.spec, readings, lr.wiring, act_status, t, lr.command, lr.valve_open)
            if lr.spec.name in skin.guard.clearing and act_status is not None and act_status.fault_flags == 0:
                skin.guard.clearing.pop(lr.spec.name, None)
            lr.state = self._state(lr, t, act_status, skin.guard.stale_after_s)
            tick.states[lr.spec.name] = lr.state

    def _device_faults(self, tick: TickInfo) -> None:
        """What devices reported about their links since the last tick, as fault events."""
        skin = self.skin
        for name, dev in skin.devices.items():
            if not dev.pending_faults:
                continue
            loop = skin.layout.loop_of_actuator(name)
            source = plugin_context(skin.device_plugin[name], skin.layout.devices[name].kind, name)
            while dev.pending_faults:
                reason = dev.pending_faults.popleft()
                tick.events.append(FaultEvent(tick.t, source, reason, loop.name if loop else None,
                                              loop.patch_names() if loop else ()))

    @staticmethod
    def _state(lr: "LoopRuntime", t: float, status: ActuatorStatus | None, stale_s: float) -> LoopState:
        r = lr.readings
        assert r is not None
        ok = np.ones(len(lr.spec.patches), dtype=bool)
        for role in r.roles.values():
            ok &= ~role.has | ((role.status == ChannelStatus.OK) & (role.age_s <= stale_s))
        surface, pipe = r.roles["surface"], r.roles["pipe"]
        controlled = np.where(surface.has, surface.value, pipe.value)
        n = len(lr.spec.patches)
        prev = lr.state
        tank_c = float(r.tank.value[0]) if len(r.tank.value) else (status.tank_c if status else math.nan)
        return LoopState(
            t=t, tank_c=tank_c,
            peltier_c=status.peltier_c if status else math.nan,
            pump_duty_pct=status.pump_duty_pct if status else math.nan,
            flow_ml_min=status.flow_ml_min if status else math.nan,
            fault_flags=status.fault_flags if status else 0,
            pipe_c=pipe.value, surface_c=surface.value, inlet_c=r.roles["inlet"].value,
            target_c=lr.target.copy(), controlled_c=controlled, valid=ok & np.isfinite(controlled),
            heat_flow_w=prev.heat_flow_w if prev is not None else np.zeros(n),
            contact=prev.contact if prev is not None else np.zeros(n, dtype=bool),
            last_command=lr.command, tripped=lr.tripped, valve_open=lr.valve_open)

    def _stage_estimate(self, tick: TickInfo) -> None:
        skin, t = self.skin, tick.t
        for lr in skin.loops:
            state = lr.state
            if state is None or not lr.observers:
                continue
            heat, contact = state.heat_flow_w.copy(), state.contact.copy()
            for group in lr.observers:
                try:
                    out = group.observer.update(state)
                    heat[group.index] = out.heat_flow_w
                    contact[group.index] = out.contact
                    tick.events.extend(e for e in out.events if isinstance(e, (ContactEvent, FaultEvent)))
                except Exception as exc:
                    self._trip(lr, t, f"plugin '{group.plugin}'",
                               f"{plugin_context(group.plugin, group.kind)}: observer of loop '{lr.spec.name}' "
                               f"failed: {type(exc).__name__}: {exc}")
            state.heat_flow_w, state.contact = heat, contact

    def _stage_control(self, tick: TickInfo) -> None:
        skin, t = self.skin, tick.t
        for lr in skin.loops:
            if skin.guard.is_tripped(lr.spec.name) or lr.spec.name in skin.guard.paused or lr.state is None:
                lr.next_control_t = t
                continue
            if t + 1e-9 < lr.next_control_t:
                continue
            lr.next_control_t = t + lr.spec.controller.period_s
            try:
                cmd = lr.controller.plan(lr.state)
                if not isinstance(cmd, LoopCommand):
                    raise TypeError(f"plan() returned {type(cmd).__name__}, expected LoopCommand")
                lr.proposed = cmd
                source = plugin_context(lr.controller_plugin, lr.spec.controller.kind)
                for reason in lr.controller.pending_faults:
                    tick.events.append(FaultEvent(t, source, reason, lr.spec.name, lr.spec.patch_names()))
                lr.controller.pending_faults.clear()
            except Exception as exc:
                self._trip(lr, t, f"plugin '{lr.controller_plugin}'",
                           f"{plugin_context(lr.controller_plugin, lr.spec.controller.kind)}: controller of loop "
                           f"'{lr.spec.name}' failed: {type(exc).__name__}: {exc}")

    def _stage_guard(self, tick: TickInfo) -> None:
        skin = self.skin
        for lr in skin.loops:
            assert lr.readings is not None
            contact = lr.state.contact if lr.state is not None and lr.observers else None
            lr.command = skin.guard.guard_command(lr.spec, lr.proposed, lr.readings, tick.t, contact)
            lr.tripped = skin.guard.is_tripped(lr.spec.name)
            if lr.state is not None:
                lr.state.tripped = lr.tripped

    def _stage_write(self, tick: TickInfo) -> None:
        skin, t = self.skin, tick.t
        for lr in skin.loops:
            c = lr.command
            lr.valve_open = lr.modulator.open_branches(c.valve_duty, t)
            mask = lr.modulator.mask_of(lr.valve_open)
            clearing = lr.spec.name in skin.guard.clearing
            lr.board_command = BoardCommand(c.peltier_setpoint_c if c.peltier_enable else 0.0, c.peltier_enable,
                                            c.pump_duty_pct, mask, clear_fault=clearing)
            name = lr.spec.actuator
            try:
                lr.actuator.write(lr.board_command, t)
                lr.actuator.heartbeat(t, True)
            except Exception as exc:
                self._trip(lr, t, f"plugin '{skin.device_plugin[name]}'",
                           f"{plugin_context(skin.device_plugin[name], skin.layout.devices[name].kind, name)}: "
                           f"write failed: {type(exc).__name__}: {exc}")
                lr.command = LoopCommand.safe(len(lr.spec.branches))
                lr.board_command = BoardCommand.safe()
                lr.valve_open = np.zeros(len(lr.spec.branches), dtype=bool)
                lr.tripped = True
                try:
                    lr.actuator.write(lr.board_command, t)
                    lr.safe_write_failed = False
                except Exception:
                    if not lr.safe_write_failed:  # once, not every tick; the board's watchdog is what is left
                        log.error("loop '%s': safe command could not be written either; the board's heartbeat "
                                  "watchdog has to take it safe", lr.spec.name)
                    lr.safe_write_failed = True

    def _stage_publish(self, tick: TickInfo) -> None:
        skin = self.skin
        events = tick.events + skin.guard.events
        skin.guard.events = []
        self._publish(events, tick)
        if self.recorder is not None:
            self.recorder.record(tick.t, skin.loops)

    def _publish(self, events: list[Any], tick: TickInfo) -> None:
        skin = self.skin
        for numbered in skin.bus.publish_many(events):
            self.events += 1
            hook = "skinframe_contact" if isinstance(numbered, ContactEvent) else "skinframe_fault"
            for plugin, error in call_isolated(skin.plugins, hook, event=numbered):
                skin.guard.trip_all(tick.t, f"plugin '{plugin}'", f"{error} (event {numbered.seq})")

    # --- results ----------------------------------------------------------------------

    def summary(self, reason: str) -> RunSummary:
        final: dict[str, dict[str, float]] = {}
        for lr in self.skin.loops:
            if lr.state is None:
                continue
            for p in lr.spec.patches:
                final[p.name] = {"controlled_c": float(lr.state.controlled_c[p.index]),
                                 "target_c": float(lr.target[p.index])}
        trips = {name: trip.reason for name, trip in self.skin.guard.trips.items()}
        return RunSummary(reason, self.t, self.wall_s, self.ticks, self.overruns, self.missed_ticks,
                          dict(self.overruns_by_stage), self.stats, self.jitter, self.events, trips, final)
