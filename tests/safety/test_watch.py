"""The guard's plant watches and contact limits, piece by piece (the whole: test_faults.py)."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from skinframe.config.reader import parse_layout
from skinframe.errors import ConfigError
from skinframe.readings import LoopReadings, RoleReadings
from skinframe.records import ChannelStatus, LoopCommand
from skinframe.safety.guard import SafetyGuard
from skinframe.safety.watch import FollowCheck, RangeCheck, StuckCheck
from skinframe.thermal import MODEL_SETS
from tests.helpers.common import ONE_PATCH


def lag(y: float, u: float, dt: float, tau: float) -> float:
    return y + (u - y) * (1.0 - math.exp(-dt / tau))


# --- follow ------------------------------------------------------------------------------------


def follow_run(plant_tau: float, gain_seen: float = 1.0, seconds: float = 60.0, model_tau: float = 10.0):
    """A plant of time constant ``plant_tau`` driven from 20 to 30 degC, under a check whose
    model says ``model_tau``; returns every window's (failed, expected, moved)."""
    check = FollowCheck(1, model_tau, 0.0, 3 * model_tau, 0.25, 1.0)
    y, out = 20.0, []
    for k in range(int(seconds / 0.5) + 1):
        t = k * 0.5
        due, expected, moved = check.update(t, np.array([30.0]), np.array([y]), np.array([True]))
        if due[0]:
            out.append((bool(check.lagging(due, expected, moved)[0]), float(expected[0]), float(moved[0])))
        y = lag(y, 20.0 + gain_seen * 10.0, 0.5, plant_tau)
    return out


def test_a_plant_that_follows_its_model_passes_and_the_expectation_is_the_models():
    windows = follow_run(plant_tau=10.0)
    failed, expected, moved = windows[0]
    assert not failed and expected == pytest.approx(10.0 * (1 - math.exp(-3)), abs=0.2)
    assert moved == pytest.approx(expected, abs=0.2)


def test_a_plant_three_times_slower_than_its_model_still_passes():
    """Expectations come with room: a quarter of the model's change is enough."""
    assert not any(f for f, _, _ in follow_run(plant_tau=30.0))


def test_a_plant_that_does_not_move_fails_at_the_end_of_its_first_window():
    windows = follow_run(plant_tau=1e9)
    assert windows[0][0] and windows[0][2] == pytest.approx(0.0, abs=1e-6)


def pipe_windows(tank, start_c: float, seconds: float, plant_tau: float | None) -> list[bool]:
    """A pipe (model: 31 s, 8 s dead time, 62 s window) following ``tank(t)`` with
    ``plant_tau`` (None: standing still); whether each 0.5 s check found it lagging."""
    check = FollowCheck(1, 31.0, 8.0, 62.0, 0.25, 1.0)
    y, failed = start_c, []
    for k in range(int(seconds / 0.5)):
        t = k * 0.5
        u = tank(t)
        due, expected, moved = check.update(t, np.array([u]), np.array([y]), np.array([True]))
        failed.append(bool(check.lagging(due, expected, moved)[0]))
        if plant_tau is not None:
            y = lag(y, u, 0.5, plant_tau)
    return failed


def test_a_plant_faster_than_its_model_passes_when_its_input_rises_and_falls_within_a_window():
    """The case a lagging prediction alone gets wrong: it ends high while the plant is back."""
    # up 1.5 degC and back over the window; the plant ten times faster than the model
    assert not any(pipe_windows(lambda t: 32.0 + 1.5 * math.sin(math.pi * t / 70.0), 32.0, 80.0, plant_tau=3.0))


def test_a_pipe_back_at_its_tank_after_the_tank_rose_and_fell_has_followed_it():
    """A branch's pipe follows its tank within seconds; the pipe model says 31 s. The tank
    rises 3.4 degC and falls back within one window (seen on a two-branch loop under mpc,
    where it tripped the flow watch with the pipe 0.4 degC from the tank)."""
    def tank(t: float) -> float:
        return 35.2 + 3.4 * min(t / 45.0, 1.0) - 3.8 * min(max(t - 50.0, 0.0) / 20.0, 1.0)

    assert not any(pipe_windows(tank, 35.0, 75.0, plant_tau=1.0))
    # a tank that rose and stayed, with the pipe standing still (no flow), is still caught
    assert any(pipe_windows(lambda t: 35.2 + 3.4 * min(t / 45.0, 1.0), 35.0, 75.0, plant_tau=None))


def test_an_item_that_stops_being_driven_drops_its_window():
    check = FollowCheck(1, 10.0, 0.0, 30.0, 0.25, 1.0)
    for k in range(100):
        driven = np.array([k % 40 < 30])  # never 30 s in a row
        due, _, _ = check.update(k * 0.5, np.array([30.0]), np.array([20.0]), driven)
        assert not due[0]


def test_the_gain_scales_the_expectation_towards_the_input():
    check = FollowCheck(1, 10.0, 0.0, 30.0, 0.25, 1.0, gain=0.26)
    y = 20.0
    for k in range(61):
        due, expected, moved = check.update(k * 0.5, np.array([30.0]), np.array([y]), np.array([True]))
        y = lag(y, 22.6, 0.5, 10.0)
    assert due[0] and expected[0] == pytest.approx(2.6 * (1 - math.exp(-3)), abs=0.1)
    assert not check.lagging(due, expected, moved)[0]


# --- range and stuck ---------------------------------------------------------------------------


def test_a_lag_inside_its_drivers_range_passes_and_one_beyond_it_is_caught_with_the_range():
    check = RangeCheck(span_s=10.0, margin_c=5.0)
    for k in range(40):
        assert check.update(k * 0.5, 30.0, 30.0, 30.0 + (k % 3)) is None
    assert check.update(20.0, 30.0, 30.0, 36.0) == (30.0, 30.0)


def test_a_range_check_starts_from_where_the_output_was_and_forgets_it_after_its_span():
    check = RangeCheck(span_s=5.0, margin_c=1.0)
    assert check.update(0.0, 30.0, 30.0, 45.0) is None  # a hot start, decaying
    for k in range(1, 7):
        check.update(float(k), 30.0, 30.0, 30.0)
    assert check.update(7.0, 30.0, 30.0, 44.0) == (30.0, 30.0)


def test_a_repeated_reading_is_stuck_only_while_its_driver_moves():
    check = StuckCheck(2, 10.0, 0.5)
    stuck = np.zeros(2, dtype=bool)
    for k in range(25):
        t = k * 0.5
        driver = np.array([30.0 + 0.1 * t, 30.0])  # the first one's driver moves, the second's does not
        stuck = check.update(t, np.array([25.0, 25.0]), driver, np.array([True, True]))
    assert stuck.tolist() == [True, False]


def test_a_noisy_reading_is_never_stuck():
    rng = np.random.default_rng(1)
    check = StuckCheck(1, 10.0, 0.5)
    for k in range(200):
        t = k * 0.5
        value = np.round(25.0 + rng.normal(0, 0.01, 1), 2)
        assert not check.update(t, value, np.array([30.0 + 0.1 * t]), np.array([True]))[0]


@pytest.mark.slow
def test_a_model_without_time_constants_turns_those_checks_off_rather_than_tripping():
    from skinframe.engine.skin import Skin
    zeros = "{base: default, heat: {c_co_j_k: 0, tau_s: 0, c_w_j_k: 0, c_c_j_k: 0}}"
    text = ONE_PATCH.replace("    patches:", f"    model: {zeros}\n    observer: none\n    patches:")
    skin = Skin(parse_layout(text))
    assert skin.run(600.0).trips == {}


def tank_under_load(tank_c: float, heat_reaches: bool, seconds: float = 1000.0) -> str | None:
    """The forearm on the paper network (eight pipes at 25 degC drawing heat from a tank that
    its plate, at 40 degC, heats through R_co = 0.09 K/W), the tank integrated from
    ``tank_c``; the first problem the loop's watch finds, or None."""
    from skinframe.config.reader import load_layout
    from skinframe.engine.skin import Skin
    from skinframe.records import ActuatorStatus
    from skinframe.safety.watch import LoopWatch
    from tests.helpers.common import CONFIGS

    skin = Skin(load_layout(CONFIGS / "forearm.yaml"))
    runtime = skin.loops[0]
    loop = dataclasses.replace(runtime.spec, patches=tuple(
        dataclasses.replace(p, model=MODEL_SETS["sim-paper"]) for p in runtime.spec.patches))
    watch = LoopWatch(loop, skin.layout.safety.watch)
    heat = loop.patches[0].model.heat
    n = len(loop.patches)
    conductance = n / heat.r_w_k_w  # each flowing pipe through its R_w; the flow carries far more
    rng = np.random.default_rng(5)

    def role(value: float) -> RoleReadings:
        return RoleReadings(np.ones(n, dtype=bool), value + rng.normal(0, 0.01, n),
                            np.full(n, ChannelStatus.OK, dtype=np.int8), np.zeros(n))

    sent = LoopCommand(40.0, True, 100.0, np.ones(len(loop.branches)))
    for k in range(int(seconds / 0.5)):
        readings = LoopReadings({"pipe": role(25.0), "surface": role(24.0), "inlet": role(25.0)},
                                RoleReadings(np.ones(1, dtype=bool), np.array([tank_c + rng.normal(0, 0.01)]),
                                             np.full(1, ChannelStatus.OK, dtype=np.int8), np.zeros(1)))
        status = ActuatorStatus(40.0 + rng.normal(0, 0.01), 100.0, float("nan"), 0, k * 0.5)
        problem = watch.check(readings, runtime.wiring, status, sent, np.ones(len(loop.branches), dtype=bool),
                              k * 0.5)
        if problem:
            return problem
        heating = (40.0 - tank_c) / heat.r_co_k_w if heat_reaches else 0.0
        tank_c += 0.5 / heat.c_co_j_k * (heating - conductance * (tank_c - 25.0))
    return None


@pytest.mark.slow
def test_a_tank_held_below_its_plate_by_the_water_it_heats_passes_the_heater_watch():
    """At its equilibrium the tank stays 1.6 degC below a 40 degC plate: the watch expects that,
    not a rise to 40 (which it once did, tripping a healthy loop on a weakly coupled tank)."""
    heat = MODEL_SETS["sim-paper"].heat
    g_r = 8 / heat.r_w_k_w * heat.r_co_k_w
    equilibrium = (40.0 + g_r * 25.0) / (1.0 + g_r)
    assert 40.0 - equilibrium > 1.5
    assert tank_under_load(equilibrium, heat_reaches=True) is None
    assert tank_under_load(25.0, heat_reaches=True) is None  # and on its way there from cold


def test_a_tank_the_heat_does_not_reach_still_fails_the_heater_watch_under_that_load():
    problem = tank_under_load(25.0, heat_reaches=False)
    assert problem and "tank of loop 'arm' does not follow the Peltier plate" in problem


def branches_on_one_pump(patches: int, *faults) -> dict[str, str]:
    """The trips of ``patches`` patches in up to 16 branches sharing one 300 mL/min pump, 300 s.
    Ten one-patch branches get a tenth of the flow each: their pipes settle well below the
    tank, between their water and their covers. A hundred patches sit six or seven in series
    per branch: their water comes back to the tank far colder than the branch's first pipe."""
    from skinframe.engine.skin import Skin
    from skinframe.lab.bench.replay import with_observer
    from skinframe.lab.bench.sim import scaled_layout
    from skinframe.spec import Scenario
    layout = with_observer(parse_layout(scaled_layout(patches), f"<{patches} patches>"), None)  # the watches alone
    skin = Skin(layout, scenario=Scenario(faults=tuple(faults)))
    return skin.run(300.0).trips


@pytest.mark.slow
def test_many_branches_on_one_pump_do_not_fail_the_watches_and_a_stuck_valve_still_does():
    from skinframe.spec import FaultInjection
    assert branches_on_one_pump(10) == {}
    assert branches_on_one_pump(100) == {}
    trips = branches_on_one_pump(10, FaultInjection("d", 0, "valve_stuck_closed", 60.0, None))
    assert re.search(r"flow watch: the pipe of patch 'p0\.0'.*does not follow the tank", trips.get("l", "")), trips


# --- contact limits ------------------------------------------------------------------------------


def readings(cover_c: float) -> LoopReadings:
    def role(has: bool, value: float) -> RoleReadings:
        return RoleReadings(np.array([has]), np.array([value if has else np.nan]),
                            np.array([ChannelStatus.OK], dtype=np.int8), np.zeros(1))
    return LoopReadings({"pipe": role(True, cover_c), "surface": role(True, cover_c), "inlet": role(False, 0)},
                        role(True, cover_c))


def command(setpoint: float = 40.0) -> LoopCommand:
    return LoopCommand(setpoint, True, 100.0, np.ones(1))


def hold_contact(guard: SafetyGuard, cover_c: float, start: float, end: float, contact: bool = True) -> LoopCommand:
    """Every second from ``start`` to ``end``, a cover at ``cover_c`` (in contact or not)."""
    loop = guard.layout.loops["arm"]
    out = command()
    for t in np.arange(start, end + 0.5, 1.0):
        out = guard.guard_command(loop, command(), readings(cover_c), float(t), np.array([contact]))
    return out


def test_a_long_contact_on_a_cover_above_41_degC_trips_and_a_short_one_does_not():
    guard = SafetyGuard(parse_layout(ONE_PATCH))
    hold_contact(guard, 41.8, 0.0, 590.0)
    assert not guard.trips  # 43 degC is the limit for the first 10 minutes
    hold_contact(guard, 41.8, 591.0, 610.0)  # the same contact goes on: past 600 s now
    assert guard.trips["arm"].reason.startswith("contact limit: patch 'arm.front' has been in contact for 10.")
    assert "41 degC limit" in guard.trips["arm"].reason


def test_a_contact_told_as_two_is_timed_as_one_and_its_limits_hold_through_the_gap():
    """The observer may split a long contact (or a hand lifts for a moment): a gap shorter
    than contact_gap_s (60 s) does not restart the contact's clock."""
    guard = SafetyGuard(parse_layout(ONE_PATCH))
    hold_contact(guard, 41.8, 0.0, 300.0)
    hold_contact(guard, 41.8, 301.0, 320.0, contact=False)  # 20 s without contact
    hold_contact(guard, 41.8, 321.0, 590.0)
    assert not guard.trips
    hold_contact(guard, 41.8, 591.0, 610.0)
    assert "in contact for 10.0 min" in guard.trips["arm"].reason


def test_a_contact_after_a_longer_gap_is_timed_afresh_and_the_gap_can_be_set():
    guard = SafetyGuard(parse_layout(ONE_PATCH))
    hold_contact(guard, 41.8, 0.0, 300.0)
    hold_contact(guard, 41.8, 301.0, 400.0, contact=False)  # 100 s: the contact was over
    hold_contact(guard, 41.8, 401.0, 700.0)
    assert not guard.trips
    strict = SafetyGuard(parse_layout(ONE_PATCH + "safety: {contact_gap_s: 0}\n"))
    hold_contact(strict, 41.8, 0.0, 300.0)
    hold_contact(strict, 41.8, 301.0, 302.0, contact=False)
    hold_contact(strict, 41.8, 303.0, 650.0)
    assert not strict.trips  # timed from 303 s: 347 s of contact
    with pytest.raises(ConfigError, match="safety.contact_gap_s: out of range"):
        parse_layout(ONE_PATCH + "safety: {contact_gap_s: -1}\n")


def test_the_same_cover_without_contact_does_not_trip():
    guard = SafetyGuard(parse_layout(ONE_PATCH))
    hold_contact(guard, 41.8, 0.0, 700.0, contact=False)
    assert not guard.trips


def test_a_long_contact_on_a_cold_cover_trips_after_a_minute():
    guard = SafetyGuard(parse_layout(ONE_PATCH))
    hold_contact(guard, 14.2, 0.0, 55.0)
    assert not guard.trips
    hold_contact(guard, 14.2, 56.0, 65.0)
    assert "below the 15 degC limit" in guard.trips["arm"].reason


def test_a_contact_limit_clamps_heating_before_it_trips():
    text = ONE_PATCH + "safety:\n  contact_limits: [{after_s: 5, max_c: 35}]\n"
    guard = SafetyGuard(parse_layout(text))
    out = hold_contact(guard, 35.2, 0.0, 10.0)  # above 35, inside the 0.5 degC tolerance
    assert not guard.trips and out.peltier_setpoint_c <= 35.0


def test_a_patch_whose_contacts_are_not_timed_is_held_to_every_contact_limit_from_the_start():
    """An observer that cannot keep a long contact whole on a patch (through the pipe alone)
    says so; the guard then applies the ten-minute limit at once, contact told or not."""
    text = ONE_PATCH + "safety:\n  contact_limits: [{after_s: 600, max_c: 35}]\n"
    timed = SafetyGuard(parse_layout(text))
    hold_contact(timed, 35.8, 0.0, 30.0)
    assert not timed.trips  # a contact of half a minute: the 600 s row does not apply yet
    guard = SafetyGuard(parse_layout(text))
    guard.hold_untimed("arm", np.array([True]))
    out = hold_contact(guard, 35.2, 0.0, 5.0, contact=False)
    assert not guard.trips and out.peltier_setpoint_c <= 35.0  # clamped from the first second
    hold_contact(guard, 35.8, 6.0, 7.0, contact=False)
    assert guard.trips["arm"].reason == (
        "contact limit: patch 'arm.front', whose contacts its observer does not time and which is held to its "
        "contact limits at all times, reads 35.80 degC, above the 35 degC limit (tolerance 0.5)")
    [(name, notice)] = guard.untimed_notices(guard.layout.loops["arm"])
    assert name == "arm.front" and "its cover is kept at or below 35 degC, and 0.5 degC beyond that trips" in notice
    assert "target" not in notice  # its target (30) is within
    guard.hold_untimed("arm", np.array([False]))  # timed after all: back to the contact's own clock
    assert guard.untimed_notices(guard.layout.loops["arm"]) == [] and "arm" not in guard.untimed


def test_an_untimed_patch_whose_target_a_contact_limit_rules_out_is_told_so_and_the_defaults_say_nothing():
    text = ONE_PATCH + "safety:\n  contact_limits: [{after_s: 60, min_c: 31}, {after_s: 600, max_c: 38}]\n"
    guard = SafetyGuard(parse_layout(text))
    guard.hold_untimed("arm", np.array([True]))
    [(_, notice)] = guard.untimed_notices(guard.layout.loops["arm"])
    assert "kept within 31..38 degC" in notice and "its target of 30 degC is outside that and will not be reached" \
        in notice
    plain = SafetyGuard(parse_layout(ONE_PATCH))  # the default rows ask no more than the cover limits do
    plain.hold_untimed("arm", np.array([True]))
    assert plain.untimed_notices(plain.layout.loops["arm"]) == []


def test_contact_limits_and_watch_settings_are_checked_against_the_hard_limits():
    text = ONE_PATCH + ("safety:\n  contact_limits: [{after_s: 60, max_c: 45}, {after_s: 10, min_c: 20, max_c: 18}]\n"
                        "  watch: {fraction: 0.99}\n")
    with pytest.raises(ConfigError) as err:
        parse_layout(text, "lay.yaml")
    text_of = str(err.value)
    assert "safety.contact_limits[0].max_c: out of range (got 45" in text_of
    assert "safety.contact_limits[1].max_c: must exceed min_c" in text_of
    assert "safety.watch.fraction: out of range (got 0.99" in text_of


@pytest.mark.parametrize("entry, message", [
    ("{kind: pump_stall, channel: board1/ch1, at_s: 1}", "faults[0].channel: not used by a fault of kind pump_stall (it takes device)"),
    ("{kind: valve_stuck_open, device: board1, at_s: 1}", "faults[0].valve: missing"),
    ("{kind: open, device: board1, at_s: 1}", "faults[0].channel: missing"),
    ("{kind: pump_stall, device: board9, at_s: 1}", "no device named 'board9'"),
])
def test_actuator_faults_in_a_scenario_name_what_they_need(entry, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        parse_layout(ONE_PATCH + f"scenario:\n  faults: [{entry}]\n", "lay.yaml")
