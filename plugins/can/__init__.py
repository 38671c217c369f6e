"""The built-in ``can`` device kind: a board on a CAN bus through python-can, its frames
described by a DBC file (cantools) and a mapping of roles to signals. The reference
board of PROTOCOL.md is the default: ``{kind: can, channel: can0, node: 1}``."""

from __future__ import annotations

from skinframe.plugin import KindRegistry, hookimpl

from .options import CHANNELS, SCHEMA, VALVES


@hookimpl
def skinframe_register_kinds(registry: KindRegistry) -> None:
    registry.add_device("can", "skinframe_plugins.can.device:CanDevice", SCHEMA,
                        "A loop's board on a CAN bus (python-can), its messages described by a DBC.",
                        provides=("actuator", "sensors"), channels=CHANNELS, valves=VALVES,
                        check="skinframe_plugins.can.checks:check_layout")
