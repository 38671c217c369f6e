"""Scenarios: scripted touches, sensor faults and target changes for a run.

A scenario is the ``scenario:`` section of a layout or a YAML file of its own with the
same keys, given to ``skinframe run --scenario``. Touches and faults are played by
devices that can (the simulator); target changes by the skin itself.
"""

from __future__ import annotations

import fnmatch
from pathlib import Path
from typing import Any

from skinframe.errors import ConfigError
from skinframe.plugin.schema import Field
from skinframe.spec import (
    ACTUATOR_FAULTS,
    SENSOR_FAULTS,
    VALVE_FAULTS,
    ChannelRef,
    FaultInjection,
    Layout,
    Scenario,
    TargetChange,
    Touch,
)

from .validate import Validator
from .yamlsrc import LNode, load_located, read_source

TOUCH_RESISTANCE_K_W = {"grasp": 1.5, "touch": 12.0}
"""Default skin-to-cover contact resistance by kind of contact (full contact)."""

FAULT_KINDS = SENSOR_FAULTS + ACTUATOR_FAULTS + VALVE_FAULTS

TOUCH = {
    "patch": Field(str, doc="name of the touched patch"),
    "onset_s": Field(float, min=0, doc="start of the contact, seconds from the run's start"),
    "duration_s": Field(float, min=0, min_exclusive=True, doc="length of the contact"),
    "kind": Field(str, "touch", choices=tuple(TOUCH_RESISTANCE_K_W), doc="grasp (firm) or touch (soft)"),
    "skin_c": Field(float, 34.0, min=20, max=45, doc="skin temperature"),
    "resistance_k_w": Field(float, None, min=0.01, max=1000, nullable=True,
                            doc="contact resistance at full contact; default by kind"),
    "ramp_s": Field(float, 0.3, min=0, max=10, doc="time to reach and to leave full contact"),
}
FAULT = {
    "kind": Field(str, choices=FAULT_KINDS),
    "channel": Field(str, None, nullable=True, parse=ChannelRef.parse, doc="a sensor fault's channel, device/chN"),
    "device": Field(str, None, nullable=True, doc="an actuator or valve fault's device"),
    "valve": Field(int, None, nullable=True, min=0, max=1023, doc="a valve fault's valve"),
    "at_s": Field(float, min=0),
    "duration_s": Field(float, None, min=0, min_exclusive=True, nullable=True, doc="none: until the end"),
}
TARGET = {
    "at_s": Field(float, min=0),
    "patch": Field(str, doc="patch name or glob, e.g. 'arm.*'"),
    "target_c": Field(float, min=-50, max=100),
}
SCENARIO = {
    "touches": Field("list", (), item=Field("section", schema=TOUCH)),
    "faults": Field("list", (), item=Field("section", schema=FAULT)),
    "targets": Field("list", (), item=Field("section", schema=TARGET)),
}


def read_scenario(node: LNode | None, v: Validator, path: str, layout: Layout, source: str) -> Scenario:
    """Validate a scenario section against the layout's patches, devices, target limits and
    what its loops read and drive (a fault on a channel nothing reads tests nothing)."""
    layout_patches = {p.name: p for p in layout.patches()}
    devices = dict(layout.devices)
    target_range = (layout.safety.target_min_c, layout.safety.target_max_c)
    raw = v.section(node, SCENARIO, path)
    if raw is None:
        return Scenario(source=source)
    touches: list[Touch] = []
    for i, t in enumerate(raw.get("touches") or ()):
        # a field that failed validation is None here (its error is recorded): skip the touch
        if not t or None in (t.get("patch"), t.get("onset_s"), t.get("duration_s"), t.get("kind"), t.get("skin_c"),
                             t.get("ramp_s")):
            continue
        where = _join(path, f"touches[{i}]")
        if t["patch"] not in layout_patches:
            _unknown(v, f"{where}.patch", t["patch"], layout_patches, "patch")
            continue
        resistance = t["resistance_k_w"] if t["resistance_k_w"] is not None else TOUCH_RESISTANCE_K_W[t["kind"]]
        touches.append(Touch(t["patch"], t["onset_s"], t["duration_s"], t["skin_c"], resistance,
                             t["ramp_s"], t["kind"]))
    faults: list[FaultInjection] = []
    for i, f in enumerate(raw.get("faults") or ()):
        fault = _fault(v, _join(path, f"faults[{i}]"), f, devices)
        if fault is not None and _fault_reaches(v, _join(path, f"faults[{i}]"), fault, layout):
            faults.append(fault)
    targets: list[TargetChange] = []
    low, high = target_range
    for i, t in enumerate(raw.get("targets") or ()):
        if not t or None in (t.get("patch"), t.get("at_s"), t.get("target_c")):
            continue
        where = _join(path, f"targets[{i}]")
        if not fnmatch.filter(layout_patches, t["patch"]):
            _unknown(v, f"{where}.patch", t["patch"], layout_patches, "patch")
            continue
        if not low <= t["target_c"] <= high:
            v.error(v.mark_of(f"{where}.target_c"), f"{where}.target_c",
                    f"outside the safety limits (got {t['target_c']:g}; expected {low:g}..{high:g} degC)")
            continue
        targets.append(TargetChange(t["at_s"], t["patch"], t["target_c"]))
    return Scenario(tuple(sorted(touches, key=lambda x: x.onset_s)), tuple(faults),
                    tuple(sorted(targets, key=lambda x: x.at_s)), source)


def _fault(v: Validator, where: str, f: dict[str, Any] | None, devices: dict[str, Any]) -> FaultInjection | None:
    """One fault entry: a sensor fault names its ``channel``, an actuator fault its
    ``device`` (and a valve fault its ``valve``)."""
    if not f or None in (f.get("kind"), f.get("at_s")):
        return None  # a field failed validation, and its error is recorded
    kind = f["kind"]
    wants = {"channel"} if kind in SENSOR_FAULTS else {"device", "valve"} if kind in VALVE_FAULTS else {"device"}
    for key in ("channel", "device", "valve"):
        given = f.get(key) is not None
        if key in wants and not given:
            v.error(v.mark_of(where), f"{where}.{key}", f"missing: a fault of kind {kind} needs its {key}")
            return None
        if key not in wants and given:
            v.error(v.mark_of(f"{where}.{key}"), f"{where}.{key}",
                    f"not used by a fault of kind {kind} (it takes {' and '.join(sorted(wants))})")
            return None
    ref: ChannelRef | None = f.get("channel")
    device = ref.device if ref is not None else f["device"]
    if device not in devices:
        _unknown(v, f"{where}.{'channel' if ref is not None else 'device'}", device, devices, "device")
        return None
    index = ref.channel if ref is not None else (f["valve"] if kind in VALVE_FAULTS else 0)
    return FaultInjection(device, index, kind, f["at_s"], f["duration_s"])


def _fault_reaches(v: Validator, where: str, fault: FaultInjection, layout: Layout) -> bool:
    """Whether the layout reads the faulted channel, or drives the faulted valve or device;
    an error at ``where`` if not."""
    if fault.kind in SENSOR_FAULTS:
        read = {(ref.device, ref.channel) for loop in layout.loops.values()
                for ref in [*([loop.tank] if loop.tank else []), *(r for p in loop.patches for _, r in p.sensor_refs())]}
        if (fault.device, fault.channel) not in read:
            v.error(v.mark_of(f"{where}.channel"), f"{where}.channel",
                    f"no loop reads {fault.device}/ch{fault.channel}: a fault there would test nothing")
            return False
        return True
    loop = layout.loop_of_actuator(fault.device)
    if loop is None:
        v.error(v.mark_of(f"{where}.device"), f"{where}.device",
                f"device '{fault.device}' drives no loop: a {fault.kind} fault there would test nothing")
        return False
    if fault.kind in VALVE_FAULTS and fault.channel not in {b.valve for b in loop.branches}:
        v.error(v.mark_of(f"{where}.valve"), f"{where}.valve",
                f"loop '{loop.name}' uses no valve {fault.channel} (its valves: "
                f"{', '.join(str(b.valve) for b in loop.branches)}): a fault there would test nothing")
        return False
    return True


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _unknown(v: Validator, path: str, name: str, known: dict[str, Any], what: str) -> None:
    from skinframe.plugin.schema import suggest
    hint = suggest(name, list(known))
    v.error(v.mark_of(path), path, f"no {what} named '{name}'{' (' + hint + ')' if hint else ''} "
                                   f"(expected one of: {', '.join(known) or 'none'})")


def load_scenario(path: str | Path, layout: Layout) -> Scenario:
    """Read a scenario file for ``layout``; raises :class:`ConfigError` with every problem."""
    file = str(path)
    node = load_located(read_source(path, "scenario"), file)
    v = Validator(file)
    scenario = read_scenario(node, v, "", layout, file)
    if v.issues:
        raise ConfigError(v.issues)
    return scenario


def merge(a: Scenario, b: Scenario) -> Scenario:
    """Both scenarios at once (a layout's own and one given on the command line)."""
    return Scenario(tuple(sorted(a.touches + b.touches, key=lambda x: x.onset_s)), a.faults + b.faults,
                    tuple(sorted(a.targets + b.targets, key=lambda x: x.at_s)), b.source or a.source)
