"""The layout's own sections, as schemas of :class:`~skinframe.plugin.schema.Field`: the
top level, loops with their Peltier and pump, branches, patches, models and safety.
``docs/reference/layout.md`` is generated from them."""

from __future__ import annotations

import re

from skinframe.plugin.schema import Field, Schema
from skinframe.spec import (
    BOARD_PELTIER_MAX_C,
    BOARD_PELTIER_MIN_C,
    HARD_TARGET_MAX_C,
    HARD_TARGET_MIN_C,
    HARD_TRIP_MAX_C,
    HARD_TRIP_MIN_C,
    NAME_PATTERN,
    ChannelRef,
)
from skinframe.thermal import MODEL_SETS, PARAM_NAMES


def _name(text: str) -> str:
    if not NAME_PATTERN.match(text):
        raise ValueError("a name of letters, digits, '_', '.' and '-'")
    return text


_CHANNEL = Field(str, None, nullable=True, parse=ChannelRef.parse, doc="a channel, device/chN")
FRAME_PATTERN = re.compile(r"\A[A-Za-z0-9_][A-Za-z0-9_.\-/]*\Z")


def _frame(text: str) -> str:
    if not FRAME_PATTERN.match(text):
        raise ValueError("a frame name of letters, digits, '_', '.', '-' and '/'")
    return text


def _vector(doc: str) -> Field:
    return Field("list", None, nullable=True, item=Field(float, min=-1e3, max=1e3), doc=doc)


GEOMETRY: Schema = {
    "link": Field(str, None, nullable=True, parse=_frame, doc="the robot's frame the patch is fixed to"),
    "position_m": _vector("the patch's centre in its link's frame, [x, y, z] in metres (each patch's own)"),
    "normal": _vector("outward surface normal in the link's frame, [x, y, z] (normalised when read)"),
    "area_m2": Field(float, None, nullable=True, min=0, min_exclusive=True, max=10, doc="the patch's area"),
    "body_part": Field(str, None, nullable=True, parse=_name, doc="the robot's body part (e.g. left_arm)"),
}
GEOMETRY_SHARED = ("link", "normal", "area_m2", "body_part")
"""What a loop or branch may set for its patches (a position is each patch's own)."""

TOP: Schema = {
    "skin": Field(str, parse=_name, doc="name of the skin"),
    "tick_s": Field(float, 0.1, min=0.001, max=10.0, doc="tick period"),
    "plugins": Field("list", (), item=Field(str), doc="extra plugin modules (dotted names)"),
    "devices": Field("map", item=Field("any")),
    "loops": Field("map", item=Field("any")),
    "safety": Field("any", None),
    "sinks": Field("map", {}, item=Field("any")),
    "transports": Field("map", {}, item=Field("any"), doc="what carries the served skin to other processes "
                                                         "(e.g. zenoh)"),
    "scenario": Field("any", None),
    "models": Field("map", {}, item=Field("any"), doc="named model sets of the layout's own (skinframe tune writes "
                                                      "them)"),
}
PELTIER: Schema = {
    "min_c": Field(float, min=BOARD_PELTIER_MIN_C, max=BOARD_PELTIER_MAX_C),
    "max_c": Field(float, min=BOARD_PELTIER_MIN_C, max=BOARD_PELTIER_MAX_C),
    "rate_c_s": Field(float, 0.5, min=0, min_exclusive=True, max=10, doc="setpoint slew limit"),
    "tau_s": Field(float, 10.0, min=0.1, max=600, doc="time constant of the plate following its setpoint"),
}
PUMP: Schema = {
    "flow_ml_min": Field(float, min=0, min_exclusive=True, max=10000, doc="flow at 100 % duty"),
    "run_duty_pct": Field(float, 100.0, min=1, max=100, doc="duty when the pump runs"),
}
LOOP: Schema = {
    "actuator": Field(str, doc="the device that drives this loop"),
    "peltier": Field("section", schema=PELTIER),
    "pump": Field("section", schema=PUMP),
    "controller": Field("any", doc="{kind: ..., period_s: ..., options}"),
    "sensors": Field("section", {"tank": None}, schema={"tank": _CHANNEL}),
    "valve_period_s": Field(float, 120.0, min=1, max=3600,
                            doc="time-proportioning period of valve duties (long enough for a pulse to flush a branch)"),
    "model": Field("any", "default", doc="default model of the loop's patches"),
    "observer": Field("any", None, doc="default observer of the loop's patches (none: no observer; "
                                       "absent: heatflow with its defaults)"),
    "geometry": Field("section", None, nullable=True, schema=GEOMETRY,
                      doc="default geometry of the loop's patches (link, normal, area_m2, body_part)"),
    "branches": Field("any", None),
    "patches": Field("any", None),
}
DEFAULT_OBSERVER = "heatflow"
"""The observer of a loop that names none (``observer: none`` turns observing off)."""

PATCH_SENSORS: Schema = {
    "pipe": Field(str, parse=ChannelRef.parse, doc="pipe temperature channel (required)"),
    "surface": _CHANNEL,
    "inlet": _CHANNEL,
}
PATCH: Schema = {
    "name": Field(str, parse=_name),
    "valve": Field(int, None, min=0, max=1023, nullable=True, doc="in a loop's patches list: its own valve"),
    "sensors": Field("section", schema=PATCH_SENSORS),
    "target_c": Field(float, min=-50, max=100),
    "weight": Field(float, 1.0, min=0, min_exclusive=True, max=1e6, doc="weight of its tracking error"),
    "model": Field("any", None),
    "observer": Field("any", None),
    "geometry": Field("section", None, nullable=True, schema=GEOMETRY,
                      doc="where the patch is on the robot (its loop's and branch's as defaults)"),
}
BRANCH: Schema = {
    "name": Field(str, None, nullable=True, parse=_name),
    "valve": Field(int, min=0, max=1023),
    "geometry": Field("section", None, nullable=True, schema=GEOMETRY,
                      doc="default geometry of the branch's patches"),
    "patches": Field("any"),
}
SAFETY: Schema = {
    "target_min_c": Field(float, HARD_TARGET_MIN_C, min=HARD_TARGET_MIN_C, max=HARD_TARGET_MAX_C),
    "target_max_c": Field(float, HARD_TARGET_MAX_C, min=HARD_TARGET_MIN_C, max=HARD_TARGET_MAX_C),
    "cover_min_c": Field(float, HARD_TARGET_MIN_C, min=HARD_TRIP_MIN_C, max=HARD_TRIP_MAX_C),
    "cover_max_c": Field(float, HARD_TARGET_MAX_C, min=HARD_TRIP_MIN_C, max=HARD_TRIP_MAX_C),
    "trip_min_c": Field(float, HARD_TRIP_MIN_C, min=HARD_TRIP_MIN_C, max=HARD_TRIP_MAX_C),
    "trip_max_c": Field(float, HARD_TRIP_MAX_C, min=HARD_TRIP_MIN_C, max=HARD_TRIP_MAX_C),
    "stale_ticks": Field(int, 3, min=1, max=100),
    "overrun_ticks": Field(int, 10, min=1, max=10000),
    # The watches may be tuned, but only so far that they still catch what they are for.
    "watch": Field("section", {}, schema={
        "fraction": Field(float, 0.25, min=0.05, max=0.9, doc="least share of the model's expected change"),
        "min_change_c": Field(float, 1.0, min=0.2, max=5.0, doc="smallest expected change that is checked"),
        "runaway_c": Field(float, 5.0, min=1.0, max=10.0, doc="how far beyond its drivers a temperature may go"),
        "stuck_s": Field(float, 10.0, min=1.0, max=60.0, doc="an exactly repeated reading for this long is stuck"),
        "stuck_span_c": Field(float, 0.5, min=0.1, max=5.0, doc="while its drivers moved this much"),
        "flow_min_fraction": Field(float, 0.1, min=0.02, max=0.9, doc="least share of the duty's expected flow"),
        "flow_low_s": Field(float, 2.0, min=0.2, max=10.0, doc="for this long"),
    }),
    "model_check": Field("section", {}, schema={
        "enabled": Field(bool, True, doc="compare each patch's answer with its model as the skin runs"),
        "drift_fraction": Field(float, 0.2, min=0.05, max=2.0,
                                doc="a gain or time constant off its model by more than this is a warning"),
        "observer_misfit": Field(float, 3.0, min=1.5, max=100.0,
                                 doc="an observer's innovations at rest this many times its stated noise is a warning"),
        "memory_s": Field(float, 1800.0, min=300.0, max=86400.0, doc="how much of the run the estimates are over"),
        "window_s": Field(float, 10.0, min=1.0, max=120.0, doc="length of one regression row"),
        "ambient_c": Field(float, 22.0, min=-10.0, max=45.0, doc="what the patches lose heat to"),
    }),
    "contact_limits": Field("list", None, nullable=True, item=Field("section", schema={
        "after_s": Field(float, min=0, max=86400, doc="seconds of continuous contact"),
        "max_c": Field(float, None, nullable=True, min=HARD_TRIP_MIN_C, max=HARD_TRIP_MAX_C),
        "min_c": Field(float, None, nullable=True, min=HARD_TRIP_MIN_C, max=HARD_TRIP_MAX_C),
    }), doc="narrower cover limits for long contacts (default: ISO 13732-3 and IEC 60601-1)"),
    "contact_tolerance_c": Field(float, 0.5, min=0.0, max=2.0,
                                 doc="how far past a contact limit a cover may go before the loop trips"),
    "contact_gap_s": Field(float, 60.0, min=0.0, max=3600.0,
                           doc="a contact that stops for less than this goes on being timed for its limits"),
}
MODEL: Schema = {
    "base": Field(str, "default", choices=tuple(MODEL_SETS)),
    "heat": Field("section", {}, schema={n: Field(float, None, min=0, nullable=True) for n in PARAM_NAMES}),
    "cool": Field("section", {}, schema={n: Field(float, None, min=0, nullable=True) for n in PARAM_NAMES}),
}
_MODE_OVERRIDES = Field("section", {}, schema={n: Field(float, None, min=0, nullable=True) for n in PARAM_NAMES})
MODEL_SET: Schema = {
    "base": Field(str, "default", choices=tuple(MODEL_SETS), doc="the built-in set it starts from"),
    "heat": _MODE_OVERRIDES,
    "cool": _MODE_OVERRIDES,
    "patches": Field("map", {}, item=Field("section", schema={"heat": _MODE_OVERRIDES, "cool": _MODE_OVERRIDES}),
                     doc="per patch name, its own heat and cool parameters"),
}
CONTROLLER_COMMON: Schema = {"period_s": Field(float, 1.0, min=0.001, max=3600, doc="planning period")}
