"""Injected plant and sensor faults, run on the simulator and judged on the plant's side.

Each :class:`FaultCase` runs the two-loop skin of :data:`LAYOUT`: loop ``left`` (MPC, two
branches, the faults go here) and loop ``right`` (bang-bang, no fault). At
:data:`FAULT_AT_S` the left loop's targets step up, so that the loop is driven hard when
the fault comes. A case then measures, from the simulator's own state rather than what
the host believes:

- when the left board's outputs went safe (Peltier off, pump off, valves closed);
- the hottest and coldest true cover and pipe temperature of every patch, whole run;
- whether the right loop kept running and tracking;
- the fault events, with their reasons.

``skinframe bench faults`` prints the table; ``tests/test_faults.py`` asserts each case's
bound. The bounds are this module's documentation of what the guard promises.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from skinframe.config.reader import parse_layout
from skinframe.engine.skin import Skin
from skinframe.events.bus import FaultEvent
from skinframe.spec import FaultInjection, Scenario, TargetChange
from skinframe_plugins.sim.device import SimDevice

FAULT_AT_S = 120.0
"""When the fault comes: the left loop's targets step up at the same moment."""
SETTLE_S = 30.0
"""How long each case runs past its bound (a late trip, and the temperatures after it)."""
PLANT_MIN_C, PLANT_MAX_C = 10.0, 43.0
"""Every true cover and pipe temperature must stay inside these (docs/explanation/safety.md)."""

LAYOUT = """
skin: faults
tick_s: 0.1
devices:
  L: {kind: sim, seed: 3, initial_c: 30, flow_meter: FLOW_METER}
  R: {kind: sim, seed: 4, initial_c: 30}
loops:
  left:
    actuator: L
    peltier: {min_c: 5, max_c: 45, rate_c_s: 0.5}
    pump: {flow_ml_min: 600}
    controller: {kind: mpc, period_s: 1.0}
    sensors: {tank: L/ch0}
    branches:
      - name: front
        valve: 0
        patches:
          - {name: left.front, sensors: {pipe: L/ch1, surface: L/ch11}, target_c: 33}
      - name: back
        valve: 1
        patches:
          - {name: left.back, sensors: {pipe: L/ch2, surface: L/ch12}, target_c: 31}
  right:
    actuator: R
    peltier: {min_c: 10, max_c: 40, rate_c_s: 0.5}
    pump: {flow_ml_min: 600}
    controller: {kind: bangbang, period_s: 1.0}
    sensors: {tank: R/ch0}
    patches:
      - {name: right.one, valve: 0, sensors: {pipe: R/ch1, surface: R/ch11}, target_c: 30}
"""
STEP_TARGETS = {"left.front": 36.0, "left.back": 29.0}
"""The left loop's targets from FAULT_AT_S on."""


@dataclass(frozen=True)
class FaultCase:
    """One injected fault, the reason its event must give, and the time to safe promised."""

    name: str
    kind: str
    device: str = "L"
    channel: int = 0
    bound_s: float = 1.0
    reason: str = ""
    flow_meter: bool = True


CASES: tuple[FaultCase, ...] = (
    FaultCase("thermocouple open (pipe)", "open", channel=1, bound_s=0.5, reason=r"pipe sensor L/ch1.*open"),
    FaultCase("thermocouple shorted (surface)", "short", channel=11, bound_s=0.5, reason=r"surface sensor L/ch11.*short"),
    FaultCase("reading out of range (tank)", "out_of_range", channel=0, bound_s=0.5, reason=r"tank sensor.*out of range"),
    FaultCase("sensor silent (pipe)", "dropout", channel=2, bound_s=0.6, reason=r"pipe sensor L/ch2.*stale"),
    FaultCase("pipe reading stuck", "stuck", channel=1, bound_s=20.0, reason=r"sensor watch: pipe sensor L/ch1.*stuck"),
    FaultCase("cover reading stuck", "stuck", channel=11, bound_s=70.0,
              reason=r"sensor watch: surface sensor L/ch11.*stuck"),
    FaultCase("tank reading stuck", "stuck", channel=0, bound_s=20.0, reason=r"(sensor|heater) watch: .*tank"),
    FaultCase("Peltier stuck heating", "peltier_stuck_heating", bound_s=20.0, reason=r"heater watch:.*stuck heating"),
    FaultCase("Peltier stuck cooling", "peltier_stuck_cooling", bound_s=20.0, reason=r"heater watch:.*stuck cooling"),
    FaultCase("pump stall (board's flow meter)", "pump_stall", bound_s=1.5, reason=r"pump stalled"),
    FaultCase("pump stall (no flow meter)", "pump_stall", bound_s=120.0, reason=r"flow watch:.*does not follow",
              flow_meter=False),
    FaultCase("valve stuck closed (board's flow meter)", "valve_stuck_closed", channel=0, bound_s=1.5,
              reason=r"flow too low"),
    FaultCase("valve stuck closed (no flow meter)", "valve_stuck_closed", channel=0, bound_s=120.0,
              reason=r"flow watch: the pipe of patch 'left.front'.*does not follow", flow_meter=False),
    FaultCase("valve stuck open", "valve_stuck_open", channel=1, bound_s=10.0,
              reason=r"flow watch: .*left.back.*valve stuck open"),
)


@dataclass
class FaultResult:
    """What one case measured."""

    case: FaultCase
    tripped_s: float | None  # fault to the loop's trip (host side)
    safe_s: float | None  # fault to the board's outputs safe (plant side)
    hottest_c: float  # whole run, every cover and pipe of the skin
    coldest_c: float
    hottest_after_c: float  # from the fault on
    coldest_after_c: float
    other_loop_tripped: bool
    other_loop_error_c: float  # the right loop's worst tracking error over the last minute
    reasons: list[str] = field(default_factory=list)

    @property
    def reason_ok(self) -> bool:
        return any(re.search(self.case.reason, r) for r in self.reasons)

    @property
    def within_limits(self) -> bool:
        return PLANT_MIN_C <= self.coldest_c and self.hottest_c <= PLANT_MAX_C


def layout_for(case: FaultCase | None):
    """The suite's layout (with or without the left board's flow meter)."""
    flow_meter = case.flow_meter if case is not None else True
    return parse_layout(LAYOUT.replace("FLOW_METER", "true" if flow_meter else "false"), "<faults>")


def run_case(case: FaultCase) -> FaultResult:
    """Run one case; see the module's docstring for what it measures."""
    after_s = case.bound_s + SETTLE_S
    layout = layout_for(case)
    targets = tuple(TargetChange(FAULT_AT_S, name, c) for name, c in STEP_TARGETS.items())
    fault = FaultInjection(case.device, case.channel, case.kind, FAULT_AT_S, None)
    skin = Skin(layout, scenario=Scenario((), (fault,), targets, "<faults>"))
    events: list[FaultEvent] = []
    skin.subscribe(lambda e: events.append(e) if isinstance(e, FaultEvent) else None)
    left, right = (cast(SimDevice, skin.devices[name]) for name in ("L", "R"))
    state: dict[str, Any] = {"safe_t": None, "hot": -np.inf, "cold": np.inf, "hot_after": -np.inf,
                             "cold_after": np.inf, "right_err": 0.0}
    right_target = layout.loops["right"].patches[0].target_c

    def on_tick(tick: Any) -> None:
        t = tick.t
        true = [dev.true_temperatures() for dev in (left, right)]
        nodes = np.concatenate([d[node] for d in true for node in ("cover", "pipe")])
        hot, cold = float(nodes.max()), float(nodes.min())
        state["hot"], state["cold"] = max(state["hot"], hot), min(state["cold"], cold)
        if t >= FAULT_AT_S:
            state["hot_after"], state["cold_after"] = max(state["hot_after"], hot), min(state["cold_after"], cold)
        if t >= FAULT_AT_S and state["safe_t"] is None and left.applied.is_safe:
            state["safe_t"] = t
        if t >= FAULT_AT_S + after_s - 60.0:
            state["right_err"] = max(state["right_err"], abs(float(true[1]["cover"][0]) - right_target))

    summary = skin.run(FAULT_AT_S + after_s, on_tick=on_tick)
    trip = summary.trips.get("left")
    trip_events = [e for e in events if e.loop == "left" and e.latched]
    tripped_s = trip_events[0].t - FAULT_AT_S if trip_events else None
    safe_s = state["safe_t"] - FAULT_AT_S if state["safe_t"] is not None else None
    reasons = [e.reason for e in events if e.loop == "left" and e.t >= FAULT_AT_S - 1.0]
    if trip and trip not in reasons:
        reasons.append(trip)
    return FaultResult(case, tripped_s, safe_s, state["hot"], state["cold"], state["hot_after"], state["cold_after"],
                       "right" in summary.trips, state["right_err"], reasons)


EMULATED_LAYOUT = """
skin: emulated
tick_s: 0.1
devices:
  board1: BOARD
loops:
  arm:
    actuator: board1
    peltier: {min_c: 10, max_c: 40}
    pump: {flow_ml_min: 300}
    controller: {kind: bangbang, period_s: 1.0}
    sensors: {tank: board1/ch0}
    patches:
      - {name: arm.front, valve: 0, sensors: {pipe: board1/ch1, surface: board1/ch2}, target_c: 30}
"""
EMULATED_BOARDS = {"can": "{kind: can, interface: virtual, channel: faults, node: 1}",
                   "serial": "{kind: serial, port: /dev/null}"}
EMULATED_CASES = (("Peltier stuck heating", "peltier_stuck_heating", 10.0, 30.0, 20.0),
                  ("pump stall", "pump_stall", 5.0, 12.0, 2.0))
"""(name, fault kind, when, run length, promised time to safe) on an emulated board."""
EMULATED_SPEED = 3.0


@dataclass
class EmulatedResult:
    """One fault on an emulated reference board, behind a real transport."""

    transport: str
    name: str
    reason: str | None
    tripped_s: float | None
    safe_s: float | None
    hottest_c: float


def run_emulated_case(transport: str, kind: str, at_s: float, seconds: float,
                      speed: float = EMULATED_SPEED) -> EmulatedResult:
    """A one-patch loop on an emulated board over ``transport`` (``can`` or ``serial``),
    with the fault ``kind`` injected in the board's physics at ``at_s``."""
    from skinframe.engine.clocks import RealTimeClock
    from skinframe.lab.emulator import emulate_layout
    layout = parse_layout(EMULATED_LAYOUT.replace("BOARD", EMULATED_BOARDS[transport]), "<emulated>")
    # The stale limit counts ticks of run time: at `speed` times real time, a host hiccup
    # that a real-time run's 3 ticks absorb spans `speed` times as many. Scale it back.
    stale = math.ceil(layout.safety.stale_ticks * speed)
    layout = dataclasses.replace(layout, safety=dataclasses.replace(layout.safety, stale_ticks=stale))
    fault = FaultInjection("board1", 0, kind, at_s, None)
    layout, links = emulate_layout(layout, speed=speed, options={"seed": 3}, scenario=Scenario((), (fault,)))
    board = links["board1"].board
    skin = Skin(layout)
    seen: dict[str, float] = {"hot": -np.inf}

    def watch(tick: Any) -> None:
        if "arm" in skin.guard.trips and "trip" not in seen:
            seen["trip"] = tick.t
        if tick.t >= at_s and "safe" not in seen and board.in_safe_state:
            seen["safe"] = tick.t
        true = board.sim.true_temperatures()
        seen["hot"] = max(seen["hot"], float(true["cover"].max()), float(true["pipe"].max()))

    try:
        skin.run(seconds, clock=RealTimeClock(skin.layout.tick_s, speed=speed), on_tick=watch)
    finally:
        links["board1"].stop()
    trip = skin.guard.trips.get("arm")
    return EmulatedResult(transport, kind, trip.reason if trip else None,
                          seen["trip"] - at_s if "trip" in seen else None,
                          seen["safe"] - at_s if "safe" in seen else None, seen["hot"])


def run(cases: tuple[FaultCase, ...] = CASES) -> int:
    """``skinframe bench faults``: every case, one line each, then a verdict."""
    print(f"fault suite: two loops, the fault on 'left' at {FAULT_AT_S:g} s with a target step, each case run "
          f"{SETTLE_S:g} s past its bound; plant-side figures", flush=True)
    print("hottest and coldest: true cover and pipe temperatures of every patch from the fault on "
          "(the whole run's are checked against the limits too)")
    header = f"{'fault':34} {'bound':>7} {'trip':>7} {'safe':>7} {'hottest':>8} {'coldest':>8}  right loop  reason"
    print(header)
    failures = 0
    for case in cases:
        r = run_case(case)
        ok = (r.safe_s is not None and r.safe_s <= case.bound_s and r.reason_ok and r.within_limits
              and not r.other_loop_tripped)
        failures += not ok
        right = "tripped" if r.other_loop_tripped else f"ok +-{r.other_loop_error_c:.2f}"
        print(f"{case.name:34} {case.bound_s:6.1f}s {_s(r.tripped_s):>7} {_s(r.safe_s):>7} {r.hottest_after_c:7.2f}C "
              f"{r.coldest_after_c:7.2f}C  {right:10}  {'' if ok else 'FAIL '}{(r.reasons or ['(none)'])[0][:110]}",
              flush=True)
    print(f"{len(cases) - failures} of {len(cases)} cases met their bound, kept every cover and pipe within "
          f"{PLANT_MIN_C:g}..{PLANT_MAX_C:g} degC and left the other loop running")
    print(f"\nemulated reference board, one loop, real time at {EMULATED_SPEED:g}x (board seconds); hottest: true "
          f"cover or pipe, whole run")
    for transport in EMULATED_BOARDS:
        for name, kind, at_s, seconds, bound in EMULATED_CASES:
            e = run_emulated_case(transport, kind, at_s, seconds)
            ok = e.safe_s is not None and e.safe_s <= bound and e.hottest_c <= PLANT_MAX_C
            failures += not ok
            print(f"{transport:7} {name:26} {bound:6.1f}s {_s(e.tripped_s):>7} {_s(e.safe_s):>7} {e.hottest_c:7.2f}C  "
                  f"{'' if ok else 'FAIL '}{(e.reason or '(no trip)')[:110]}", flush=True)
    return 1 if failures else 0


def _s(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}s"
