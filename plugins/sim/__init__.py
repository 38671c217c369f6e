"""The built-in ``sim`` device kind: a simulated loop with its sensors."""

from __future__ import annotations

from skinframe.plugin import KindRegistry, hookimpl

from .options import CHANNELS, SCHEMA, VALVES, check_layout

__all__ = ["SCHEMA"]


@hookimpl
def skinframe_register_kinds(registry: KindRegistry) -> None:
    registry.add_device("sim", "skinframe_plugins.sim.device:SimDevice", SCHEMA, "A simulated loop: Peltier, tank, tubes, patches, valves, pump and their sensors.",
                        provides=("actuator", "sensors"), channels=CHANNELS, valves=VALVES, check=check_layout,
                        simulated=True)
