"""The fault-injection suite: every injected fault ends safe, judged on the plant's side.

Run on its own with ``pytest -m faults``. The simulator cases are skinframe.lab.faults's
(``skinframe bench faults`` prints their figures); the emulated-board cases inject the
same faults behind the CAN and serial transports; the host stall is a real process
stopped with SIGSTOP. The link faults (silent board, garbage frames, an unplugged port,
a killed host), plugins raising in each stage, MPC solver failures, a stalled subscriber
and SIGKILL during a burst carry the ``faults`` marker in their own modules.
"""

from __future__ import annotations

import os
import re
import signal

import pytest

from skinframe import hookimpl
from skinframe.config.reader import parse_layout
from skinframe.engine.skin import Skin
from skinframe.lab import faults as faultsuite
from skinframe.lab.bench.replay import with_observer
from skinframe.plugin.interfaces import Controller, Observer
from skinframe.plugin.schema import Field
from skinframe.records import LoopCommand, ObserverOutput
from skinframe.service.client import Client
from skinframe.spec import Scenario, TargetChange
from skinframe_plugins.sim import SCHEMA as SIM_SCHEMA
from skinframe_plugins.sim.device import CHANNELS, VALVES, SimDevice
from tests.helpers.common import ONE_PATCH, wait_until
from tests.helpers.daemons import host_on_board
from tests.helpers.kinds import plugins_with

pytestmark = pytest.mark.faults


@pytest.mark.slow
@pytest.mark.parametrize("case", faultsuite.CASES, ids=[c.name for c in faultsuite.CASES])
def test_an_injected_fault_ends_safe_within_its_bound(case):
    r = faultsuite.run_case(case)
    # Plant side: every true cover and pipe temperature of the skin, the whole run.
    assert faultsuite.PLANT_MIN_C <= r.coldest_c and r.hottest_c <= faultsuite.PLANT_MAX_C, r
    # The board's own outputs went safe (Peltier off, pump off, valves closed), in time.
    assert r.safe_s is not None and r.safe_s <= case.bound_s, r
    assert r.tripped_s is not None and r.tripped_s <= case.bound_s, r
    # The fault is an event, and its reason says what happened.
    assert r.reason_ok, r.reasons
    # The other loop of the skin ran on and kept its patch on target.
    assert not r.other_loop_tripped and r.other_loop_error_c < 0.5, r


@pytest.mark.slow
def test_a_run_without_faults_never_trips_a_watch():
    """The watches' expectations come from the models: driving the loops hard (the same
    target steps, heating one branch while cooling the other) trips nothing. (No contact
    happens, so the observers, a third of the run's work, are left out.)"""
    layout = with_observer(faultsuite.layout_for(None), None)
    targets = tuple(TargetChange(at, name, c) for at, steps in ((120.0, faultsuite.STEP_TARGETS),
                                                                (600.0, {"left.front": 28.0, "left.back": 35.0}),
                                                                (1000.0, {"right.one": 36.0}))
                    for name, c in steps.items())
    skin = Skin(layout, scenario=Scenario((), (), targets, "<steps>"))
    summary = skin.run(1400.0)
    assert summary.trips == {}


# --- a plugin raising in each stage ------------------------------------------------------------

FAILS_AT_S = 5.0


class FlakySim(SimDevice):
    """The simulator, whose ``read``, ``status`` or ``write`` raises from FAILS_AT_S on."""

    def _fail(self, method: str, now: float) -> None:
        if self.context.options["fails_in"] == method and now >= FAILS_AT_S:
            raise OSError(f"{method} broke")

    def read(self, now):
        self._fail("read", now)
        return super().read(now)

    def status(self):
        self._fail("status", self.net.t)
        return super().status()

    def write(self, command, now):
        self._fail("write", now)
        super().write(command, now)


class FailingObserver(Observer):
    def update(self, state):
        if state.t >= FAILS_AT_S:
            raise ValueError("observer broke")
        return ObserverOutput(state.heat_flow_w, state.contact)


class FailingController(Controller):
    def plan(self, state):
        if state.t >= FAILS_AT_S:
            raise ValueError("controller broke")
        return LoopCommand(35.0, True, 100.0, [1.0])


class FailingKinds:
    @hookimpl
    def skinframe_register_kinds(self, registry):
        registry.add_device("flaky-sim", FlakySim, {**SIM_SCHEMA, "fails_in": Field(str, "none")},
                            channels=CHANNELS, valves=VALVES, simulated=True)
        registry.add_observer("failing", FailingObserver, {})
        registry.add_controller("failing", FailingController, {})


FLAKY = "board1: {kind: flaky-sim, seed: 3, fails_in: %s}"
STAGES = {  # stage: (what of ONE_PATCH changes, to what; what the trip says; time to safe on the plant side)
    "read": (("board1: {kind: sim, seed: 3}", FLAKY % "read"), "read failed: OSError: read broke", 0.0),
    "read (status)": (("board1: {kind: sim, seed: 3}", FLAKY % "status"), "status failed: OSError: status broke",
                      0.0),
    "estimate": (("    patches:", "    observer: {kind: failing}\n    patches:"),
                 "observer of loop 'arm' failed: ValueError: observer broke", 0.0),
    "control": (("kind: bangbang", "kind: failing"), "controller of loop 'arm' failed: ValueError: controller broke",
                0.0),
    # The safe command cannot be written either: the board's own watchdog takes it safe.
    "write": (("board1: {kind: sim, seed: 3}", FLAKY % "write"), "write failed: OSError: write broke", 0.5),
}


@pytest.mark.parametrize("stage", list(STAGES))
def test_a_plugin_raising_in_a_stage_trips_its_loop_and_the_plant_goes_safe(stage):
    (old, new), reason, bound = STAGES[stage]
    text = ONE_PATCH.replace(old, new)
    plugins = plugins_with(("lab.failing", FailingKinds()))
    skin = Skin(parse_layout(text, plugins=plugins), plugins)
    device = skin.devices["board1"]
    seen: dict = {}

    def watch(info):
        a = device.applied
        if info.t >= FAILS_AT_S and "safe_t" not in seen and a.is_safe:
            seen["safe_t"] = info.t
        if info.t < FAILS_AT_S:
            seen.setdefault("ran", a.pump_duty_pct > 0)

    skin.run(8.0, on_tick=watch)
    trip = skin.guard.trips["arm"]
    assert reason in trip.reason and trip.t == pytest.approx(FAILS_AT_S)
    assert seen["ran"] and seen["safe_t"] - FAILS_AT_S <= bound + 1e-6


# --- the emulated board, behind each transport --------------------------------------------------


@pytest.mark.realtime
@pytest.mark.parametrize("transport", list(faultsuite.EMULATED_BOARDS))
@pytest.mark.parametrize("name, kind, at_s, seconds, bound", faultsuite.EMULATED_CASES,
                         ids=[c[0] for c in faultsuite.EMULATED_CASES])
def test_an_actuator_fault_on_an_emulated_board_trips_the_loop_and_its_outputs_go_safe(transport, name, kind, at_s,
                                                                                     seconds, bound):
    r = faultsuite.run_emulated_case(transport, kind, at_s, seconds)
    expected = {"peltier_stuck_heating": r"heater watch: the Peltier plate .* stuck heating",
                "pump_stall": r"pump stalled or flow too low"}[kind]
    assert r.reason is not None and re.search(expected, r.reason), r
    assert r.tripped_s is not None and r.tripped_s <= bound, r
    assert r.safe_s is not None and r.safe_s <= bound, r
    # On the plant side the covers and pipes never left the limits (a stuck Peltier is still on).
    assert r.hottest_c <= faultsuite.PLANT_MAX_C, r


@pytest.mark.realtime
def test_a_host_stopped_with_sigstop_leaves_the_board_safe_within_500_ms_and_latched(tmp_path):
    with host_on_board(tmp_path) as (host, board, socket):
        os.kill(host.pid, signal.SIGSTOP)
        assert wait_until(lambda: board.in_safe_state, 2.0)
        last = board.sim.last_heartbeat
        assert board.sim.watchdog_fired_s - last == pytest.approx(0.5, abs=1e-9)
        os.kill(host.pid, signal.SIGCONT)
        # The host wakes up to a board that lost its heartbeat: the loop trips and stays safe
        # until somebody resets it; the board never leaves its safe state on its own.
        client = Client(socket)
        assert wait_until(lambda: client.status()["loops"]["arm"]["tripped"] is not None, 10.0)
        # (stale readings after the clock's jump, or the board's flag: whichever it sees first)
        assert wait_until(lambda: any("heartbeat lost" in e.reason for e in client.events(since=0)), 10.0)
        assert board.in_safe_state
