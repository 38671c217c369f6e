"""The built-in ``serial`` device kind: the reference board's line protocol (docs/protocol.md)
over a serial port or any pyserial URL: ``{kind: serial, port: /dev/ttyACM0}``."""

from __future__ import annotations

from skinframe.plugin import KindRegistry, hookimpl

from .options import CHANNELS, SCHEMA, VALVES, check_layout


@hookimpl
def skinframe_register_kinds(registry: KindRegistry) -> None:
    registry.add_device("serial", "skinframe_plugins.serial.device:SerialDevice", SCHEMA,
                        "A loop's board on a serial port, speaking the line protocol of the reference board.",
                        provides=("actuator", "sensors"), channels=CHANNELS, valves=VALVES, check=check_layout)
