"""The board side of docs/protocol.md on top of the simulator's physics, independent of the wire.

:class:`EmulatedBoard` holds one simulated loop (the loop a layout's device actuates) and
behaves like the reference board: range checks (an out-of-range command is ignored and
raises 0x0010), the 500 ms heartbeat watchdog into its safe state (0x0001), Peltier
over-temperature (0x0002), channel faults (0x0008, with the channel), clear_fault only
while heartbeats arrive, and every new fault reported once. Time runs ``speed`` times
faster than the wall, so a host running at the same speed sees real-time behaviour.
The transports (CAN, serial) call it from their threads; one lock guards it.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Mapping

from skinframe.plugin.interfaces import DeviceContext
from skinframe.plugin.schema import defaults
from skinframe.records import BoardCommand, ChannelStatus
from skinframe.spec import DeviceSpec, Layout, Scenario, frozen_map
from skinframe_plugins.sim import SCHEMA as SIM_SCHEMA
from skinframe_plugins.sim.device import SETPOINT_RANGE_C, SimDevice

REPORT_PERIOD_S = 0.1
PELTIER_MAX_C = 60.0
FLAG_HEARTBEAT_LOST, FLAG_OVER_TEMPERATURE, FLAG_PUMP, FLAG_CHANNEL, FLAG_RANGE = 0x01, 0x02, 0x04, 0x08, 0x10
NO_INDEX = 0xFF


@dataclass(frozen=True)
class ChannelReport:
    """One active channel as the board sends it (a number always: 0 where the sensor has none)."""

    channel: int
    status: int
    value_c: float
    counter: int


@dataclass(frozen=True)
class BoardReport:
    """What the board says every period: its status, its channels, and its new faults."""

    peltier_c: float
    tank_c: float
    pump_duty_pct: float
    flow_ml_min: float
    fault_flags: int
    channels: tuple[ChannelReport, ...]
    new_faults: tuple[tuple[int, int], ...]  # (code, channel or valve index or 0xFF)


def sim_layout(layout: Layout, device: str, options: Mapping[str, Any]) -> tuple[Layout, dict[str, Any]]:
    """``layout`` with ``device`` turned into a simulated one (its options from ``options``)."""
    sim_options = {**defaults(SIM_SCHEMA), **options}
    devices = dict(layout.devices)
    devices[device] = DeviceSpec(device, "sim", frozen_map(sim_options))
    return dataclasses.replace(layout, devices=devices), sim_options


class EmulatedBoard:
    """The reference board of one loop, its plant simulated.

    ``options`` are ``sim`` device options (``seed``, ``preset``, ``noise_c``, ...); the
    board plays the touches and sensor faults of ``scenario`` (times in board time).
    """

    def __init__(self, layout: Layout, device: str, options: Mapping[str, Any] | None = None,
                 speed: float = 1.0, scenario: Scenario | None = None) -> None:
        if layout.loop_of_actuator(device) is None:
            raise ValueError(f"device '{device}' drives no loop of the layout, so there is no board to emulate "
                             f"(devices driving loops: {', '.join(l.actuator for l in layout.loops.values())})")
        if not speed > 0 or not math.isfinite(speed):
            raise ValueError(f"speed must be a positive number (got {speed})")
        self.device = device
        layout_sim, sim_options = sim_layout(layout, device, options or {})
        self.sim = SimDevice(DeviceContext(device, "sim", sim_options, layout_sim))
        if scenario is not None:
            self.sim.apply_scenario(scenario)
        self.speed = speed
        self.lock = threading.RLock()
        self.sequence = 0
        self.heartbeats = 0
        self.commands = 0
        self._t0 = time.monotonic()
        self._reported_flags = 0
        self._bad_channels: set[int] = set()
        self._counter = 0

    def now(self) -> float:
        """The board's time (seconds since it started, ``speed`` times the wall)."""
        return (time.monotonic() - self._t0) * self.speed

    def wall_s(self, board_s: float) -> float:
        """Board seconds as wall seconds."""
        return board_s / self.speed

    # --- what the host says -------------------------------------------------------------

    def heartbeat(self, host_state: int) -> None:
        """A HostHeartbeat (host_state 1 running; 0 idle and 2 safe keep the outputs off)."""
        with self.lock:
            self.heartbeats += 1
            self.sim.heartbeat(self.now(), host_state == 1)

    def command(self, setpoint_c: float, enable: bool, pump_duty_pct: float, valve_mask: int,
                clear_fault: bool = False) -> int:
        """A LoopCommand; returns 0 if taken, else the serial error code (4: out of range)."""
        with self.lock:
            now = self.now()
            low, high = SETPOINT_RANGE_C
            if not (low <= setpoint_c <= high) or not 0 <= pump_duty_pct <= 100 or not 0 <= valve_mask <= 0xFFFF:
                self.sim.fault_flags |= FLAG_RANGE  # ignored: the previous command stays
                return 4
            self.sim.write(BoardCommand(setpoint_c, enable, pump_duty_pct, valve_mask, clear_fault), now)
            self.commands += 1
            self.sequence = (self.sequence + 1) & 0xFF
            return 0

    def clear(self) -> bool:
        """``CLR``: clear the latched faults; refused (False) unless heartbeats are arriving."""
        with self.lock:
            now = self.now()
            if not self.sim.heartbeat_alive(now):
                return False
            self.sim.write(dataclasses.replace(self.sim.command, clear_fault=True), now)
            return True

    # --- what the board does ------------------------------------------------------------

    def next_deadline(self) -> float:
        """The board time at which the heartbeat watchdog fires, if it is armed."""
        with self.lock:
            last = self.sim.last_heartbeat
            if last is None or self.sim.latched_safe:
                return math.inf
            return last + self.sim.watchdog_s

    def step(self) -> BoardReport:
        """Advance the physics to now, run the board's checks, and say what it reports."""
        with self.lock:
            now = self.now()
            frame = self.sim.read(now)
            if self.sim.net.plate_c > PELTIER_MAX_C and not self.sim.fault_flags & FLAG_OVER_TEMPERATURE:
                self.sim.latch_safe(FLAG_OVER_TEMPERATURE)
            self._counter = (self._counter + 1) & 0xFFFF
            if not self.sim.fault_flags & FLAG_CHANNEL:
                self._bad_channels = set()  # cleared (or never raised): a channel still bad is a new fault
            new_faults: list[tuple[int, int]] = []
            channels = []
            bad_now = set()
            for ch in self.sim.sensors.channels:
                status = int(frame.status[ch])
                value = float(frame.values[ch])
                if status not in (ChannelStatus.OK, ChannelStatus.STALE):
                    bad_now.add(int(ch))
                channels.append(ChannelReport(int(ch), status, value if math.isfinite(value) else 0.0,
                                              self._counter))
            for ch in sorted(bad_now - self._bad_channels):
                self.sim.fault_flags |= FLAG_CHANNEL
                new_faults.append((FLAG_CHANNEL, ch))
            self._bad_channels = bad_now
            flags = self.sim.fault_flags
            for bit in (FLAG_HEARTBEAT_LOST, FLAG_OVER_TEMPERATURE, FLAG_PUMP, FLAG_RANGE):
                if flags & bit and not self._reported_flags & bit:
                    new_faults.append((bit, NO_INDEX))
            self._reported_flags = flags
            s = self.sim.status()
            return BoardReport(s.peltier_c, s.tank_c, s.pump_duty_pct, s.flow_ml_min, flags, tuple(channels),
                               tuple(new_faults))

    @property
    def applied(self) -> BoardCommand:
        """What the board's outputs do now (the safe command while it is in its safe state)."""
        with self.lock:
            self.sim.read(self.now())  # a watchdog due by now has fired
            return self.sim.applied

    @property
    def in_safe_state(self) -> bool:
        """Peltier off, pump off, valves closed."""
        return self.applied.is_safe
