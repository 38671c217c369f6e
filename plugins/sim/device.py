"""The ``sim`` device: one simulated loop behind the same interfaces a board implements.

It behaves like the reference board of docs/protocol.md: a command out of range is ignored
and flagged (0x10); no heartbeat for 500 ms puts it into its safe state (Peltier off,
pump off, valves closed) with flag 0x01, which it leaves only when heartbeats arrive
again and a command carries ``clear_fault``; its flow meter raises 0x04 when the flow
stays below 10 % of what the pump's duty should give. Physics advance to the time of
each read.

Actuator faults can be injected (``FaultInjection``): a Peltier stuck heating or cooling
(its driver welded on, whatever the command or safe state), a stalled pump, a valve stuck
open or closed. The board reports what it commands; the physics do what the fault makes
them do.
"""

from __future__ import annotations

import math

import numpy as np

from skinframe.arrays import any_set
from skinframe.plugin.interfaces import Device, DeviceContext, LoopActuator, ScenarioTarget, SensorSource
from skinframe.records import ActuatorStatus, BoardCommand, ChannelFrame
from skinframe.spec import SENSOR_FAULTS, FaultInjection, Scenario

from .network import PLATE_MAX_C, PLATE_MIN_C, LoopNetwork
from .options import CHANNELS, VALVES
from .presets import params_for
from .sensors import SensorSettings, SimulatedChannels

FLAG_HEARTBEAT_LOST = 0x01
FLAG_PUMP = 0x04
FLAG_OUT_OF_RANGE = 0x10
LOW_FLOW_FRACTION = 0.1  # docs/protocol.md: flow below 10 % of the duty's expected flow
LOW_FLOW_S = 1.0  # for this long before the board raises 0x04
SETPOINT_RANGE_C = (-10.0, 60.0)
RAMP_STEP_S = 0.02  # longest step while a contact's conductance ramps (it is held over a step)


class SimDevice(Device, SensorSource, LoopActuator, ScenarioTarget):
    """A simulated loop: Peltier, tank, tubes, patches, valves, pump and their sensors."""

    def __init__(self, context: DeviceContext) -> None:
        super().__init__(context)
        o = context.options
        loop = context.layout.loop_of_actuator(context.name)
        if loop is None:
            raise ValueError(f"sim device '{context.name}' is not the actuator of any loop")
        self.loop = loop
        self.params = params_for(o["preset"], o)
        branches = [[next(p.index for p in loop.patches if p.name == name) for name in b.patches]
                    for b in loop.branches]
        self.net = LoopNetwork(self.params, branches, loop.pump.flow_ml_min, o["initial_c"])
        wired: dict[int, int] = {}
        if loop.tank is not None and loop.tank.device == context.name:
            wired[loop.tank.channel] = self.net.tank
        for p in loop.patches:
            nodes = {"pipe": self.net.pipe[p.index], "surface": self.net.cover[p.index], "inlet": self.net.inlet[p.index]}
            for role, ref in p.sensor_refs():
                if ref.device == context.name:
                    wired[ref.channel] = int(nodes[role])
        settings = SensorSettings(o["sample_hz"], o["noise_c"], o["quantum_c"], o["offset_c"], o["drift_c_h"])
        self.sensors = SimulatedChannels(CHANNELS, wired, settings, o["seed"])
        self.branch_valves = [b.valve for b in loop.branches]
        self._mask_cache: tuple[int, tuple[int, ...]] = (0, ())
        self.command = BoardCommand.safe()
        self.applied = BoardCommand.safe()
        self.fault_flags = 0
        self.latched_safe = False
        self.last_heartbeat: float | None = None
        self.watchdog_s: float = o["watchdog_s"]
        self.watchdog_fired_s: float | None = None  # when the heartbeat watchdog last took it safe
        self.host_running = False
        self._touch = np.zeros((0, 6))  # onset, end, ramp, conductance, skin_c, patch index
        self._untouched_until = -math.inf  # no touch is live from the last search up to this time
        self._step_limit = o["internal_step_s"]
        self._closed = False
        self.flow_meter: bool = o.get("flow_meter", True)
        self.actuator_faults: list[FaultInjection] = []
        self._low_flow_since: float | None = None

    # --- configuration -----------------------------------------------------------

    def apply_scenario(self, scenario: Scenario) -> None:
        index = {p.name: p.index for p in self.loop.patches}
        rows = [(t.onset_s, t.onset_s + t.duration_s, t.ramp_s, 1.0 / t.resistance_k_w, t.skin_c, index[t.patch])
                for t in scenario.touches if t.patch in index]
        if rows:
            self._touch = np.vstack([self._touch, np.array(rows)])
            self._untouched_until = -math.inf
        for fault in scenario.faults:
            if fault.device == self.name:
                self.inject_fault(fault)

    def inject_fault(self, fault: FaultInjection) -> None:
        """Play a fault: a sensor fault on one of this device's channels, or an actuator fault."""
        if fault.kind in SENSOR_FAULTS:
            self.sensors.inject(fault)
        else:
            self.actuator_faults.append(fault)

    # --- the board's behaviour ---------------------------------------------------

    def read(self, now: float) -> ChannelFrame:
        self._advance(now)
        self._watch_flow(now)
        return self.sensors.sample(now, self.net.T, self.params.ambient_c)

    def write(self, command: BoardCommand, now: float) -> None:
        self._advance(now)
        setpoint_ok = SETPOINT_RANGE_C[0] <= command.peltier_setpoint_c <= SETPOINT_RANGE_C[1]
        if not (setpoint_ok or not command.peltier_enable) or not 0.0 <= command.pump_duty_pct <= 100.0 \
                or not 0 <= command.valve_mask < (1 << VALVES):
            self.fault_flags |= FLAG_OUT_OF_RANGE  # ignored: the previous command stays
            return
        if command.clear_fault and self._heartbeat_alive(now):
            self.latched_safe = False
            self.fault_flags = 0
        self.command = command
        self._apply()

    def heartbeat(self, now: float, running: bool) -> None:
        self._advance(now)
        self.last_heartbeat = now
        self.host_running = running
        self._apply()

    def latch_safe(self, flag: int) -> None:
        """Enter the safe state with fault ``flag`` raised, as the board does on a fault it
        detects; it stays there until heartbeats arrive and a command clears the fault."""
        self.latched_safe = True
        self.fault_flags |= flag
        self._apply()

    def heartbeat_alive(self, now: float) -> bool:
        """Whether a heartbeat arrived within the board's 500 ms timeout."""
        return self._heartbeat_alive(now)

    def status(self) -> ActuatorStatus:
        a = self.applied
        flow = self.true_flow_ml_min() if self.flow_meter else float("nan")
        return ActuatorStatus(self.net.plate_c, a.pump_duty_pct, flow, self.fault_flags, self.net.t,
                              float(self.net.T[self.net.tank]))

    def true_flow_ml_min(self) -> float:
        """The water flowing now (what a flow meter would read)."""
        _, _, duty, mask = self._plant_inputs(self.applied, self.net.t)
        return duty / 100.0 * self.loop.pump.flow_ml_min if duty > 0 and self._open_branches(mask) else 0.0

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.applied = BoardCommand.safe()

    def _heartbeat_alive(self, now: float) -> bool:
        return self.last_heartbeat is not None and now - self.last_heartbeat <= self.watchdog_s

    def _apply(self) -> None:
        safe = self.latched_safe or not self.host_running or self._closed
        self.applied = BoardCommand.safe() if safe else self.command

    def _advance(self, now: float) -> None:
        """Integrate to ``now``; the heartbeat watchdog fires mid-interval if it is due."""
        if self.last_heartbeat is not None and not self.latched_safe:
            deadline = self.last_heartbeat + self.watchdog_s
            if deadline < now:
                self._integrate(deadline)
                self.watchdog_fired_s = deadline
                self.latched_safe = True
                self.fault_flags |= FLAG_HEARTBEAT_LOST
                self._apply()
        self._integrate(now)

    def _plant_inputs(self, a: BoardCommand, t: float) -> tuple[float, bool, float, int]:
        """(setpoint, enabled, pump duty, valve mask) the plant gets from ``a`` under the
        actuator faults active at ``t``."""
        setpoint = 0.0 if math.isnan(a.peltier_setpoint_c) else a.peltier_setpoint_c
        enabled, duty, mask = a.peltier_enable, a.pump_duty_pct, a.valve_mask
        for f in self.actuator_faults:
            if not (f.at_s <= t and (f.duration_s is None or t < f.at_s + f.duration_s)):
                continue
            if f.kind == "peltier_stuck_heating":
                setpoint, enabled = PLATE_MAX_C, True
            elif f.kind == "peltier_stuck_cooling":
                setpoint, enabled = PLATE_MIN_C, True
            elif f.kind == "pump_stall":
                duty = 0.0
            elif f.kind == "valve_stuck_open":
                mask |= 1 << f.channel
            elif f.kind == "valve_stuck_closed":
                mask &= ~(1 << f.channel)
        return setpoint, enabled, duty, mask

    def _watch_flow(self, now: float) -> None:
        """The board's flow meter: 0x04 after LOW_FLOW_S of too little flow while pumping."""
        a = self.applied
        expected = a.pump_duty_pct / 100.0 * self.loop.pump.flow_ml_min if self._open_branches(a.valve_mask) else 0.0
        if not self.flow_meter or expected <= 0 or self.true_flow_ml_min() >= LOW_FLOW_FRACTION * expected:
            self._low_flow_since = None
            return
        if self._low_flow_since is None:
            self._low_flow_since = now
        elif now - self._low_flow_since >= LOW_FLOW_S:
            self.fault_flags |= FLAG_PUMP

    def _integrate(self, until: float) -> None:
        net, a = self.net, self.applied
        if until <= net.t + 1e-12:
            return
        setpoint, enabled, duty, mask = self._plant_inputs(a, net.t)
        open_branches = self._open_branches(mask)
        live = self._live_touches(net.t, until)
        for start, end in self._pieces(net.t, until, live):
            g = gt = None
            if len(live):
                g, gt = self._contact(live, 0.5 * (start + end))
            net.step(end - net.t, setpoint, enabled, duty, open_branches, g, gt)  # to ``end``: no lag builds up

    def _live_touches(self, start: float, until: float) -> np.ndarray:
        """The touches live at some time from ``start`` to ``until`` (rows of the touch table).

        Time only moves on: once no touch is live, none is until the next one's onset, and the
        table is not searched again before then."""
        touches = self._touch
        if until <= self._untouched_until or not len(touches):
            return touches[:0]
        live = touches[(touches[:, 0] < until) & (touches[:, 1] > start)]
        if not len(live):
            pending = touches[:, 1] > start  # the touches not over yet all begin at ``until`` or later
            self._untouched_until = float(touches[pending, 0].min()) if any_set(pending) else math.inf
        return live

    def _pieces(self, start: float, until: float, live: np.ndarray) -> list[tuple[float, float]]:
        """The steps from ``start`` to ``until``: at most ``internal_step_s`` long, split where a
        live contact starts, ends or stops ramping, and at most RAMP_STEP_S long while one
        ramps (its conductance is held at the piece's middle)."""
        if not len(live):
            marks = [start, until]
        else:
            onset, end, ramp = live[:, 0], live[:, 1], live[:, 2]
            middle = 0.5 * (onset + end)
            edges = np.concatenate([onset, np.minimum(onset + ramp, middle), np.maximum(end - ramp, middle), end])
            marks = [start, *np.unique(edges[(edges > start + 1e-9) & (edges < until - 1e-9)]), until]
        pieces = []
        for a, b in zip(marks, marks[1:]):
            limit = self._step_limit
            if len(live):
                mid = 0.5 * (a + b)
                ramping = (ramp > 0) & (((mid > onset) & (mid < onset + ramp)) | ((mid > end - ramp) & (mid < end)))
                if any_set(ramping):
                    limit = min(limit, RAMP_STEP_S)
            count = max(1, math.ceil((b - a) / limit - 1e-9))
            pieces += [(a + (b - a) * k / count, a + (b - a) * (k + 1) / count) for k in range(count)]
        return pieces

    def _open_branches(self, mask: int) -> tuple[int, ...]:
        """Indices of the branches whose valve bit is set (masks are Python ints of any width)."""
        if mask != self._mask_cache[0]:
            self._mask_cache = (mask, tuple(i for i, v in enumerate(self.branch_valves) if (mask >> v) & 1))
        return self._mask_cache[1]

    def _contact(self, live: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        onset, end, ramp, g_full, skin, idx = live.T
        with np.errstate(divide="ignore", invalid="ignore"):
            f = np.where(ramp > 0, np.minimum(t - onset, end - t) / ramp, np.where((t >= onset) & (t < end), 1.0, 0.0))
        g = g_full * np.clip(f, 0.0, 1.0)
        n = self.net.n_patches
        patch = idx.astype(int)
        return np.bincount(patch, g, n), np.bincount(patch, g * skin, n)

    # --- for tests and benchmarks: the plant's truth ------------------------------

    def true_temperatures(self) -> dict[str, np.ndarray]:
        """The network's true node temperatures (not what the sensors report)."""
        net = self.net
        return {"tank": np.array([net.T[net.tank]]), "pipe": net.T[net.pipe].copy(),
                "cover": net.T[net.cover].copy(), "plate": np.array([net.plate_c])}

    def true_contact(self) -> dict[str, np.ndarray]:
        """Per patch (loop order): the heat flowing from skin into the cover now (W) and
        the contact energy since the start (J), from the network itself."""
        return {"heat_flow_w": self.net.contact_q_w.copy(), "energy_j": self.net.contact_energy_j.copy()}
