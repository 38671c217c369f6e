"""The six stages of a tick: read -> estimate -> control -> guard -> write -> publish.

:class:`CoreStages` is the core's own ``skinframe_tick`` implementation. The plugin
manager registers it once, as an essential plugin, so plugin wrappers run around every
tick. Every stage catches the failures of the plugins it calls and attributes them: the
loops concerned go to their safe state with a fault event; the tick goes on for the
others. Each stage's wall time lands in ``tick.timings``.

The stages hold no state of their own. What a loop knows lives on its
:class:`~skinframe.engine.skin.LoopRuntime`, what the guard knows on the
:class:`~skinframe.safety.guard.SafetyGuard`; the stages change them through their methods.
"""

from __future__ import annotations

import logging
import math
import time
from typing import TYPE_CHECKING, Callable

import numpy as np

from skinframe.arrays import all_set
from skinframe.errors import PluginOutputError, plugin_context, raised_at
from skinframe.plugin.hookspecs import hookimpl
from skinframe.readings import STATUS_OK, LoopReadings
from skinframe.records import (
    ActuatorStatus,
    ChannelStatus,
    ContactEvent,
    FaultEvent,
    LoopCommand,
    LoopState,
    ObserverOutput,
    TickInfo,
)
from skinframe.spec import PLAUSIBLE_READING_C, LoopSpec

if TYPE_CHECKING:
    from .skin import LoopRuntime, ObserverGroup, Skin

log = logging.getLogger("skinframe.engine.stages")

STAGES = ("read", "estimate", "control", "guard", "write", "publish")


class CoreStages:
    """The core's ``skinframe_tick``: it runs the stages, in order, on the skin it is given."""

    @hookimpl
    def skinframe_tick(self, skin: Skin, tick: TickInfo) -> None:
        for name, stage in _STAGE_FUNCTIONS:
            start = time.perf_counter()
            stage(skin, tick)
            tick.timings[name] = time.perf_counter() - start


def read(skin: Skin, tick: TickInfo) -> None:
    """Scenario targets due; every sensor device's frame; each loop's readings, actuator
    status, the guard's reading checks, and the loop state the later stages use."""
    t = tick.t
    skin.apply_due_targets(t)
    failed: dict[str, str] = {}
    for name, dev in skin.sensor_sources.items():
        try:
            skin.take_frame(name, dev.read(t))
        except Exception as exc:
            failed[name] = f"{skin.device_context(name)}: read failed: {type(exc).__name__}: {exc}"
    tick.events.extend(skin.device_faults(t))
    values, status, stamp = skin.sensor_layout.concat(skin.frames)
    for name in failed:  # a device that failed to read has no valid channel this tick
        off = skin.sensor_layout.offset[name]
        status[off:off + skin.frames[name].values.size] = int(ChannelStatus.STALE)
    guard = skin.guard
    for lr in skin.loops:
        for name in lr.devices & failed.keys():
            guard.trip(lr.spec.name, t, skin.device_source(name), failed[name])
        readings = lr.wiring.gather(values, status, stamp, t, skin.start_t)
        act_status: ActuatorStatus | None = None
        try:
            act_status = lr.actuator.status()
        except Exception as exc:
            name = lr.spec.actuator
            guard.trip(lr.spec.name, t, skin.device_source(name),
                       f"{skin.device_context(name)}: status failed: {type(exc).__name__}: {exc}")
        guard.check_readings(lr.spec, readings, lr.wiring, act_status, t, lr.command, lr.valve_open)
        if act_status is not None:
            guard.board_reported(lr.spec.name, act_status.fault_flags)
        lr.observe(readings, loop_state(lr, readings, t, act_status, guard.stale_after_s))
        assert lr.state is not None
        tick.states[lr.spec.name] = lr.state


def loop_state(lr: LoopRuntime, r: LoopReadings, t: float, status: ActuatorStatus | None,
               stale_s: float) -> LoopState:
    """What the controller and observers see of a loop this tick: readings by role, their
    validity, the board's status; heat flow and contact carried over from the last tick."""
    n = len(lr.spec.patches)
    f = r.flat
    assert f is not None
    roles = slice(0, len(r.roles) * n)  # every role of every patch; the tank after them
    usable = ~f.has[roles] | ((f.status[roles] == STATUS_OK) & (f.age_s[roles] <= stale_s)
                              & (np.abs(f.value[roles]) <= PLAUSIBLE_READING_C))
    ok = np.logical_and.reduce(usable.reshape(len(r.roles), n), axis=0)  # .all(axis=0), without its wrapper
    surface, pipe = r.roles["surface"], r.roles["pipe"]
    controlled = np.where(surface.has, surface.value, pipe.value)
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


def estimate(skin: Skin, tick: TickInfo) -> None:
    """Every observer group of every loop updates; its heat flows and contacts go into the
    loop's state, its events into the tick's. Then the model check takes the state (its
    warnings are the tick's events too)."""
    for lr in skin.loops:
        state = lr.state
        if state is None:
            continue
        observe(skin, lr, state, tick)
        if lr.model_check is not None:
            check_models(skin, lr, state, tick)


def check_models(skin: Skin, lr: LoopRuntime, state: LoopState, tick: TickInfo) -> None:
    """The loop's model check takes this tick's state. It is a diagnostic: should it fail, it
    is turned off for the loop with one fault event, and the loop runs on."""
    assert lr.model_check is not None
    held = skin.guard.is_tripped(lr.spec.name) or lr.spec.name in skin.guard.paused
    try:
        tick.events.extend(lr.model_check.update(state, held, (lambda: observer_misfit(lr)) if lr.observers
                                                 else None))
    except Exception as exc:
        log.error("model check of loop '%s' failed", lr.spec.name, exc_info=exc)
        lr.model_check = None
        tick.events.append(FaultEvent(tick.t, "model check", f"the model check of loop '{lr.spec.name}' failed "
                                      f"({type(exc).__name__}: {exc}) and is off for the rest of the run; the loop "
                                      "runs on", lr.spec.name, lr.spec.patch_names(), latched=False))


def observer_misfit(lr: LoopRuntime) -> np.ndarray:
    """Per patch of the loop, its observer's misfit (NaN where the observer does not say, or
    fails to: a diagnostic never trips a loop)."""
    out = np.full(len(lr.spec.patches), np.nan)
    for group in lr.observers:
        try:
            values = group.observer.misfit()
            if values is not None:
                out[group.index] = np.asarray(values, dtype=float).reshape(len(group.index))
        except Exception as exc:
            log.info("observer of loop '%s' (%s): misfit() failed: %s", lr.spec.name, group.kind, exc)
    return out


def observe(skin: Skin, lr: LoopRuntime, state: LoopState, tick: TickInfo) -> None:
    """Every observer group of one loop updates (see :func:`estimate`)."""
    if not lr.observers:
        return
    heat, contact = state.heat_flow_w.copy(), state.contact.copy()
    if not lr.observers[0].announced:  # once, with the observers' own start-up warnings
        tick.events.extend(FaultEvent(tick.t, "safety", text, lr.spec.name, (name,), latched=False)
                           for name, text in skin.guard.untimed_notices(lr.spec))
    for group in lr.observers:
        if not group.announced:
            tick.events.extend(startup_warnings(lr, group, tick.t))
        try:
            out = checked_output(group.observer.update(state), len(group.index))
            heat[group.index] = out.heat_flow_w
            contact[group.index] = out.contact
            tick.events.extend(e for e in out.events if isinstance(e, (ContactEvent, FaultEvent)))
        except Exception as exc:
            reason = f"{plugin_context(group.plugin, group.kind)}: observer of loop '{lr.spec.name}' {failure(exc)}"
            log.info("%s", reason, exc_info=exc)  # the traceback with -v
            skin.guard.trip(lr.spec.name, tick.t, f"plugin '{group.plugin}'", reason)
    state.heat_flow_w, state.contact = heat, contact


def startup_warnings(lr: LoopRuntime, group: ObserverGroup, t: float) -> list[FaultEvent]:
    """An observer's start-up warnings (:meth:`Observer.startup_warnings`), once, as fault
    events that do not latch; an observer whose warnings fail says so in the log only (a
    diagnostic never trips a loop)."""
    group.announced = True
    source = plugin_context(group.plugin, group.kind)
    try:
        warnings = [(str(name), str(text)) for name, text in group.observer.startup_warnings()]
    except Exception as exc:
        log.info("%s: observer of loop '%s': startup_warnings() failed: %s", source, lr.spec.name, exc)
        return []
    known = set(lr.spec.patch_names())
    events = []
    for name, text in warnings:
        log.info("%s: %s", source, text)  # the event itself is what the user sees
        events.append(FaultEvent(t, source, text, lr.spec.name, (name,) if name in known else (), latched=False))
    return events


def control(skin: Skin, tick: TickInfo) -> None:
    """Each loop's controller plans, at its own period, unless the loop is tripped or paused."""
    t = tick.t
    for lr in skin.loops:
        if skin.guard.is_tripped(lr.spec.name) or lr.spec.name in skin.guard.paused or lr.state is None:
            lr.next_control_t = t
            continue
        if t + 1e-9 < lr.next_control_t:
            continue
        lr.next_control_t = t + lr.spec.controller.period_s
        source = plugin_context(lr.controller_plugin, lr.spec.controller.kind)
        try:
            cmd = lr.controller.plan(lr.state)
            complaint = command_problem(cmd, lr.spec)
            if complaint not in (None, lr.last_complaint):  # each new one once: the guard clamps it
                tick.events.append(FaultEvent(t, source, f"controller of loop '{lr.spec.name}' proposed {complaint}",
                                              lr.spec.name, lr.spec.patch_names()))
            lr.last_complaint = complaint
            lr.proposed = cmd
            for reason in lr.controller.pending_faults:
                tick.events.append(FaultEvent(t, source, reason, lr.spec.name, lr.spec.patch_names()))
            lr.controller.pending_faults.clear()
        except Exception as exc:
            reason = f"{source}: controller of loop '{lr.spec.name}' {failure(exc)}"
            log.info("%s", reason, exc_info=exc)  # the traceback with -v
            skin.guard.trip(lr.spec.name, t, f"plugin '{lr.controller_plugin}'", reason)


def failure(exc: Exception) -> str:
    """How a plugin's failure reads in a trip reason: what it handed over that the core cannot
    take, or what it raised and where (the plugin's own file and line)."""
    if isinstance(exc, PluginOutputError):
        return f"gave what the core cannot take: {exc}"
    return f"failed: {type(exc).__name__}: {exc} (at {raised_at(exc)})"


def checked_output(out: object, n: int) -> ObserverOutput:
    """An observer's output as the core takes it, or :class:`PluginOutputError` saying what is
    wrong with it: ``n`` finite heat flows and ``n`` contact flags."""
    if not isinstance(out, ObserverOutput):
        raise PluginOutputError(f"update() returned {type(out).__name__}, expected ObserverOutput")
    heat = np.asarray(out.heat_flow_w, dtype=float)
    contact = np.asarray(out.contact)
    if heat.shape != (n,) or contact.shape != (n,):
        raise PluginOutputError(f"update() gave {heat.shape} heat flows and {contact.shape} contacts for {n} patch(es)")
    if not all_set(np.isfinite(heat)):
        bad = int(np.flatnonzero(~np.isfinite(heat))[0])
        raise PluginOutputError(f"update() gave a heat flow of {heat[bad]} W (patch {bad} of its group)")
    return ObserverOutput(heat, contact.astype(bool), out.events)


def command_problem(cmd: object, loop: LoopSpec) -> str | None:
    """What is out of range in a controller's command (the guard clamps it; the controller is
    told through a fault event), or ``None``. Raises :class:`PluginOutputError` for a command
    that cannot be clamped: not a command, NaN, or valves that are not the loop's."""
    if not isinstance(cmd, LoopCommand):
        raise PluginOutputError(f"plan() returned {type(cmd).__name__}, expected LoopCommand")
    duty = np.asarray(cmd.valve_duty, dtype=float)
    if duty.shape != (len(loop.branches),):
        raise PluginOutputError(f"plan() gave {duty.size} valve duties for {len(loop.branches)} branch(es)")
    values = [cmd.pump_duty_pct, *duty] + ([cmd.peltier_setpoint_c] if cmd.peltier_enable else [])
    if not all(math.isfinite(v) for v in values):
        raise PluginOutputError(f"plan() gave a value that is not a number: setpoint {cmd.peltier_setpoint_c}, pump "
                         f"{cmd.pump_duty_pct}, valve duties {duty.tolist()}")
    low, high = loop.peltier.min_c, loop.peltier.max_c
    if cmd.peltier_enable and not low <= cmd.peltier_setpoint_c <= high:
        return f"a Peltier setpoint of {cmd.peltier_setpoint_c:g} degC, outside {low:g}..{high:g} (clamped)"
    if not 0.0 <= cmd.pump_duty_pct <= 100.0:
        return f"a pump duty of {cmd.pump_duty_pct:g} %, outside 0..100 (clamped)"
    if np.any((duty < 0.0) | (duty > 1.0)):
        return f"valve duties {duty.tolist()}, outside 0..1 (clamped)"
    return None


def guard(skin: Skin, tick: TickInfo) -> None:
    """The safety guard turns each loop's proposed command into the one that is sent."""
    for lr in skin.loops:
        assert lr.readings is not None
        contact = lr.state.contact if lr.state is not None and lr.observers else None
        command = skin.guard.guard_command(lr.spec, lr.proposed, lr.readings, tick.t, contact)
        lr.apply_guarded(command, skin.guard.is_tripped(lr.spec.name))


def write(skin: Skin, tick: TickInfo) -> None:
    """Each loop's actuator gets its command and heartbeat; a failed write trips the loop
    and sends the safe command instead."""
    t = tick.t
    for lr in skin.loops:
        command = lr.board_command_for(t, clear_fault=skin.guard.is_clearing(lr.spec.name))
        name = lr.spec.actuator
        try:
            lr.actuator.write(command, t)
            lr.actuator.heartbeat(t, True)
        except Exception as exc:
            skin.guard.trip(lr.spec.name, t, skin.device_source(name),
                            f"{skin.device_context(name)}: write failed: {type(exc).__name__}: {exc}")
            lr.go_safe()
            lr.tripped = True
            try:
                lr.actuator.write(lr.board_command, t)
                lr.safe_write_failed = False
            except Exception:
                if not lr.safe_write_failed:  # once, not every tick; the board's watchdog is what is left
                    log.error("loop '%s': safe command could not be written either; the board's heartbeat "
                              "watchdog has to take it safe", lr.spec.name)
                lr.safe_write_failed = True


def publish(skin: Skin, tick: TickInfo) -> None:
    """The tick's and the guard's events go to the bus; telemetry to the recorder."""
    skin.publish([*tick.events, *skin.guard.take_events(), *skin.take_control_events()], tick.t)
    if skin.recorder is not None:
        skin.recorder.record(tick.t, skin.loops)


_STAGE_FUNCTIONS: tuple[tuple[str, Callable[[Skin, TickInfo], None]], ...] = (
    ("read", read), ("estimate", estimate), ("control", control), ("guard", guard), ("write", write),
    ("publish", publish))
