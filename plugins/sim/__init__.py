"""The built-in ``sim`` device kind: a simulated loop with its sensors."""

from __future__ import annotations

from dataclasses import fields

from skinframe import hookimpl
from skinframe.registry import KindRegistry
from skinframe.schema import Field

from .device import CHANNELS, VALVES, SimDevice, check_layout
from .presets import OVERRIDABLE, PRESETS, SimParams

_TYPES = {f.name: f.type for f in fields(SimParams)}

SCHEMA = {
    "seed": Field(int, 0, min=0, doc="random seed of sensor noise"),
    "preset": Field(str, "default", choices=tuple(PRESETS), doc="physical parameter set"),
    "initial_c": Field(float, None, min=0, max=45, nullable=True, doc="start temperature of every node; default ambient"),
    "sample_hz": Field(float, 10.0, min=0.1, max=1000, doc="sensor sampling rate"),
    "noise_c": Field(float, 0.01, min=0, max=5, doc="sensor noise, standard deviation"),
    "quantum_c": Field(float, 0.01, min=0, max=1, doc="sensor resolution (0: none)"),
    "offset_c": Field(float, 0.0, min=-10, max=10, doc="sensor offset, every channel"),
    "drift_c_h": Field(float, 0.0, min=-10, max=10, doc="sensor drift per hour, every channel"),
    "flow_meter": Field(bool, True, doc="report the measured flow and raise 0x04 on a stall, as the reference "
                                        "board does (false: flow unknown, reported NaN)"),
    "internal_step_s": Field(float, 0.05, min=0.0005, max=1.0, doc="largest integration step"),
    **{name: Field(int if _TYPES[name] in (int, "int") else float, None, min=0, min_exclusive=name != "tube_segments"
                   and not name.startswith("tube_c"), nullable=True, doc="override of the preset")
       for name in OVERRIDABLE if name != "ambient_c"},
    "ambient_c": Field(float, None, min=0, max=45, nullable=True, doc="ambient temperature; default the preset's (22)"),
}


@hookimpl
def skinframe_register_kinds(registry: KindRegistry) -> None:
    registry.add_device("sim", SimDevice, SCHEMA, channels=CHANNELS, valves=VALVES, check=check_layout,
                        simulated=True)
