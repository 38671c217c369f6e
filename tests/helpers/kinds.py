"""Small inline plugin kinds used by several tests (each a real implementation of an interface)."""

from __future__ import annotations

import numpy as np

from skinframe import hookimpl
from skinframe.plugin.interfaces import Controller, Device, LoopActuator, SensorSource
from skinframe.plugin.manager import load_plugins
from skinframe.plugin.schema import Field
from skinframe.records import ActuatorStatus, BoardCommand, ChannelFrame, LoopCommand, LoopState


class FixedDaq(Device, SensorSource):
    """A sensor-only DAQ with 8 channels reporting a fixed temperature (option ``value_c``)."""

    def read(self, now: float) -> ChannelFrame:
        n = 8
        return ChannelFrame(np.full(n, self.context.options["value_c"]), np.zeros(n, dtype=np.int8), np.full(n, now))


class ValveBox(Device, LoopActuator):
    """An actuator-only device (no sensors) with 4 valves that remembers what it was sent."""

    def __init__(self, context) -> None:
        super().__init__(context)
        self.sent: list[BoardCommand] = []

    def write(self, command: BoardCommand, now: float) -> None:
        self.sent.append(command)

    def heartbeat(self, now: float, running: bool) -> None:
        pass

    def status(self) -> ActuatorStatus:
        return ActuatorStatus(float("nan"), 0.0, 0.0, 0, self.context.now())


class FullHeat(Controller):
    """A reckless controller: Peltier at its maximum, pump and every valve open, forever."""

    def plan(self, state: LoopState) -> LoopCommand:
        return LoopCommand(100.0, True, 100.0, np.ones(len(self.context.loop.branches)))


class TestKinds:
    @hookimpl
    def skinframe_register_kinds(self, registry) -> None:
        registry.add_device("fixed-daq", FixedDaq, {"value_c": Field(float, 25.0)}, channels=8)
        registry.add_device("valve-box", ValveBox, {}, valves=4)
        registry.add_controller("full-heat", FullHeat, {})


def plugins_with(*extra):
    """The built-in plugins plus the test kinds and any ``(name, plugin)`` given."""
    return load_plugins(extra=[("test-kinds", TestKinds()), *extra])
