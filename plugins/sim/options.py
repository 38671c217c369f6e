"""The ``sim`` kind's options and layout check (light: imported to validate a layout, without
the simulator itself)."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from skinframe.plugin.schema import Field
from skinframe.spec import Layout

from .presets import OVERRIDABLE, PRESETS, SimParams

CHANNELS = 2048  # a simulated loop may have more channels than one reference board
VALVES = 1024  # a simulated loop may have more branches than one reference board

HEARTBEAT_TIMEOUT_S = 0.5
"""The reference board goes safe when no heartbeat came for this long (the default ``watchdog_s``)."""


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
    "watchdog_s": Field(float, HEARTBEAT_TIMEOUT_S, min=0.05, max=10,
                        doc="heartbeat watchdog: the board goes safe when no heartbeat came for this long (the "
                            "reference board's is 0.5; an emulated board's counts in its own time)"),
    "internal_step_s": Field(float, 0.1, min=0.0005, max=1.0, doc="longest exact step: the heating or cooling "
                             "resistances are chosen at a step's start and held over it"),
    **{name: Field(int if _TYPES[name] in (int, "int") else float, None, min=0, min_exclusive=name != "tube_segments"
                   and not name.startswith("tube_c"), nullable=True, doc="override of the preset")
       for name in OVERRIDABLE if name != "ambient_c"},
    "ambient_c": Field(float, None, min=0, max=45, nullable=True, doc="ambient temperature; default the preset's (22)"),
}


def check_layout(layout: Layout, name: str) -> list[tuple[str, str]]:
    """A sim device simulates exactly the loop it actuates; no other loop may read it."""
    loop = layout.loop_of_actuator(name)
    if loop is None:
        return [(f"devices.{name}", "a sim device simulates one loop, but no loop names it as its actuator "
                                    "(got no loop with actuator: " + name + ")")]
    problems = []
    watchdog_s = layout.devices[name].options["watchdog_s"]
    if layout.tick_s >= watchdog_s:
        problems.append(("tick_s", f"sim device '{name}' has a {watchdog_s * 1e3:.0f} ms heartbeat watchdog "
                                   f"(watchdog_s), and the skin sends a heartbeat every tick: ticking every "
                                   f"{layout.tick_s:g} s, loop '{loop.name}' would go safe at once (expected tick_s "
                                   f"< {watchdog_s:g})"))
    sample_hz = layout.devices[name].options["sample_hz"]
    stale_s = layout.safety.stale_ticks * layout.tick_s
    if 1.0 / sample_hz > stale_s:
        problems.append((f"devices.{name}.sample_hz", f"samples every {1 / sample_hz:g} s, but readings older "
                                                      f"than {stale_s:g} s (safety.stale_ticks x tick_s) are stale "
                                                      f"(got {sample_hz:g}; expected >= {1 / stale_s:g})"))
    for other in layout.loops.values():
        if other.name == loop.name:
            continue
        refs: list[tuple[str, Any]] = [("tank", other.tank)] if other.tank else []
        refs += [(f"{role} of patch '{p.name}'", ref) for p in other.patches for role, ref in p.sensor_refs()]
        for what, ref in refs:
            if ref.device == name:
                problems.append((f"devices.{name}", f"loop '{other.name}' reads {ref} ({what}), but sim device "
                                                    f"'{name}' simulates loop '{loop.name}' only"))
    return problems
