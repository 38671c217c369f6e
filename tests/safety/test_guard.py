"""The safety guard, judged on the plant side (the simulator's true temperatures)."""

from __future__ import annotations

import numpy as np
import pytest

from skinframe.config.reader import parse_layout
from skinframe.engine.clocks import SimulatedClock
from skinframe.engine.scheduler import TickInfo
from skinframe.engine.skin import Skin
from skinframe.errors import SafetyTrip
from skinframe.events.bus import FaultEvent
from skinframe.lab.bench.replay import with_observer
from skinframe.records import BoardCommand
from tests.helpers.common import CONFIGS, ONE_PATCH, dedent, wait_until
from tests.helpers.kinds import plugins_with


def two_loops() -> str:
    return ONE_PATCH.replace("  board1: {kind: sim, seed: 3}",
                             "  board1: {kind: sim, seed: 3}\n  board2: {kind: sim, seed: 4}") + (
        "  leg:\n"
        "    actuator: board2\n"
        "    peltier: {min_c: 10, max_c: 40}\n"
        "    pump: {flow_ml_min: 300}\n"
        "    controller: {kind: bangbang}\n"
        "    patches:\n"
        "      - {name: leg.front, valve: 0, sensors: {pipe: board2/ch1}, target_c: 30}\n")


def run_skin(text: str, seconds: float, plugins=None, watch=None):
    layout = parse_layout(dedent(text), "lay.yaml", plugins=plugins)
    skin = Skin(layout, plugins)
    events: list = []
    skin.open(SimulatedClock(layout.tick_s))
    skin.subscribe(events.append)
    scheduler = skin.scheduler()
    scheduler.run(seconds, on_tick=watch)
    return skin, events, scheduler


def wait_for(events: list, n: int = 1) -> list:
    wait_until(lambda: len(events) >= n)
    return events


@pytest.mark.slow
@pytest.mark.faults
def test_a_reckless_controller_cannot_drive_the_plant_past_the_limits():
    text = ONE_PATCH.replace("kind: bangbang, period_s: 1.0", "kind: full-heat, period_s: 1.0").replace(
        "max_c: 40", "max_c: 60")
    plugins = plugins_with()
    skin = Skin(with_observer(parse_layout(dedent(text), plugins=plugins), None), plugins)  # no contact: no observer
    highest: list[float] = []

    def watch(info):
        true = skin.devices["board1"].true_temperatures()
        highest.append(max(true["cover"].max(), true["pipe"].max()))

    skin.run(1200.0, on_tick=watch)  # at full heat the plant reaches the limit within a minute, then is held there
    # Judged on the plant's true temperatures: held near cover_max (41), never at the trip limit ...
    assert 40.0 < max(highest) < 42.0
    # ... and still held there, not creeping up, over the last ten minutes
    held = np.array(highest[-6000:])
    assert held.min() > 40.5 and held.max() < 41.5


@pytest.mark.filterwarnings("error::RuntimeWarning")  # no numpy overflow either: the observer is not fed it
def test_an_absurd_reading_is_shown_short_in_the_trip_reason():
    """A sensor reading 1e308 trips its loop, and the reason says so in a few characters."""
    text = ONE_PATCH.replace("  board1: {kind: sim, seed: 3}", "  board1: {kind: sim, seed: 3}\n"
                             "  daq: {kind: fixed-daq, value_c: 1.0e+308}").replace("surface: board1/ch2", "surface: daq/ch0")
    skin, events, _ = run_skin(text, 1.0, plugins=plugins_with())
    trip = [e for e in wait_for(events) if isinstance(e, FaultEvent) and e.latched]
    assert trip and "surface sensor daq/ch0 of patch 'arm.front' reads 1e+308 degC, above the trip limit 43" in \
        trip[0].reason, trip[0].reason
    assert len(trip[0].reason) < 200
    skin.close()


def test_reading_above_the_trip_limit_latches_the_safe_state_with_a_reason():
    text = ONE_PATCH.replace("{kind: sim, seed: 3}", "{kind: sim, seed: 3, initial_c: 44}")
    skin, events, _ = run_skin(text, 5.0)
    assert skin.guard.is_tripped("arm")
    assert skin.devices["board1"].applied == BoardCommand.safe()
    trip = [e for e in wait_for(events) if isinstance(e, FaultEvent) and e.latched]
    assert trip and "above the trip limit 43" in trip[0].reason and trip[0].patches == ("arm.front",)
    assert trip[0].loop == "arm" and trip[0].source == "safety"
    skin.close()


@pytest.mark.slow
def test_cover_max_stops_further_heating_before_any_trip():
    text = ONE_PATCH.replace("kind: bangbang, period_s: 1.0", "kind: full-heat, period_s: 1.0").replace(
        "max_c: 40", "max_c: 60") + "safety: {cover_max_c: 33}\n"
    plugins = plugins_with()
    skin = Skin(with_observer(parse_layout(dedent(text), plugins=plugins), None), plugins)  # no contact: no observer
    setpoints: list[float] = []
    skin.run(1200.0, on_tick=lambda info: setpoints.append(skin.loops[0].command.peltier_setpoint_c))
    assert not skin.guard.trips
    assert max(setpoints) == 60.0  # heated at full power at first ...
    assert max(setpoints[-3000:]) < 36.0  # ... then held near the cover limit (released below it)
    assert skin.devices["board1"].true_temperatures()["cover"].max() < 33.5


@pytest.mark.faults
def test_open_sensor_trips_its_loop_within_a_tick_and_names_patch_and_channel():
    text = ONE_PATCH + dedent("""
        scenario:
          faults: [{channel: board1/ch2, kind: open, at_s: 30}]
    """)
    tripped_at = []
    skin = None

    def watch(info):
        if skin.guard.is_tripped("arm") and not tripped_at:
            tripped_at.append(info.t)

    layout = parse_layout(dedent(text))
    skin = Skin(layout)
    events: list = []
    skin.open(SimulatedClock(layout.tick_s))
    skin.subscribe(events.append)
    skin.scheduler().run(40.0, on_tick=watch)
    assert tripped_at and 30.0 <= tripped_at[0] <= 30.1 + 1e-9
    fault = wait_for(events)[0]
    assert "surface sensor board1/ch2 of patch 'arm.front': open circuit" in fault.reason
    assert skin.devices["board1"].applied == BoardCommand.safe()
    skin.close()


@pytest.mark.faults
def test_dropout_trips_after_the_stale_limit():
    text = ONE_PATCH + dedent("""
        scenario:
          faults: [{channel: board1/ch1, kind: dropout, at_s: 20}]
    """)
    layout = parse_layout(dedent(text))
    skin = Skin(layout)
    times = []
    skin.run(25.0, on_tick=lambda info: times.append(info.t) if skin.guard.is_tripped("arm") else None)
    assert times and 20.3 <= times[0] <= 20.5
    assert "stale" in skin.guard.trips["arm"].reason


@pytest.mark.slow
@pytest.mark.faults
def test_one_loop_trips_the_other_goes_on():
    text = two_loops() + dedent("""
        scenario:
          faults: [{channel: board2/ch1, kind: short, at_s: 10}]
    """)
    layout = with_observer(parse_layout(text), None)  # no contact: no observer
    skin = Skin(layout)
    skin.run(300.0)
    assert skin.guard.is_tripped("leg") and not skin.guard.is_tripped("arm")
    assert "short" in skin.guard.trips["leg"].reason
    arm = skin.loops[0]
    assert arm.state.controlled_c[0] > 28.0  # heated on toward 30 from 22 after the other loop's trip at 10 s


def test_targets_outside_the_limits_are_refused_with_the_limit():
    skin = Skin(parse_layout(ONE_PATCH))
    with pytest.raises(SafetyTrip, match=r"outside the safety limits 15\.\.41"):
        skin.set_target("arm.front", 45.0)
    skin.set_target("arm.*", 35.0)
    assert skin.loops[0].target[0] == 35.0


def test_reset_rechecks_the_readings_and_clears_the_board_fault():
    text = ONE_PATCH + dedent("""
        scenario:
          faults: [{channel: board1/ch1, kind: open, at_s: 5, duration_s: 5}]
    """)
    layout = parse_layout(dedent(text))
    skin = Skin(layout)
    skin.open(SimulatedClock(layout.tick_s))
    sched = skin.scheduler()
    sched.run(7.0)
    assert skin.guard.is_tripped("arm")
    with pytest.raises(SafetyTrip, match="cannot be reset: pipe sensor board1/ch1"):
        skin.reset("arm")
    # After the fault has gone, a reset clears the trip and the loop runs again.
    run_ticks(skin, sched, 71, 120)
    skin.reset("arm")
    run_ticks(skin, sched, 120, 200)
    assert not skin.guard.is_tripped("arm")
    assert skin.devices["board1"].applied.pump_duty_pct > 0
    skin.close()


def run_ticks(skin, sched, first: int, last: int) -> None:
    for k in range(first, last):
        skin.clock.tick = k
        skin.tick(TickInfo(k, k * skin.layout.tick_s))


@pytest.mark.faults
def test_nan_setpoint_from_a_controller_goes_safe():
    from skinframe import hookimpl
    from skinframe.plugin.interfaces import Controller
    from skinframe.records import LoopCommand

    class NanController(Controller):
        def plan(self, state):
            return LoopCommand(float("nan"), True, 100.0, np.ones(1))

    class P:
        @hookimpl
        def skinframe_register_kinds(self, registry):
            registry.add_controller("nan", NanController, {})

    plugins = plugins_with(("nan-plugin", P()))
    layout = parse_layout(ONE_PATCH.replace("kind: bangbang", "kind: nan"), plugins=plugins)
    skin = Skin(layout, plugins)
    skin.run(2.0)
    assert "controller of loop 'arm' gave what the core cannot take: plan() gave a value that is not a number: " \
        "setpoint nan" in skin.guard.trips["arm"].reason


def test_operators_changes_are_published_in_the_order_they_were_made():
    # a set and a pause that land between the same two ticks keep their order on the bus
    skin, events, scheduler = run_skin(ONE_PATCH, 0.5)
    skin.set_target("arm.front", 29.0, who="alice")
    skin.pause("arm", who="bob")
    skin.pause("arm", who="bob")  # already paused: nothing new to say
    skin.resume("arm", who="alice")
    scheduler.run(0.5)
    assert [(e.kind, e.action, e.source) for e in wait_for(events, 3)] == [
        ("control", "set", "alice"), ("control", "pause", "bob"), ("control", "resume", "alice")]


@pytest.mark.slow
@pytest.mark.parametrize("layout, patch, after_s, max_c", [("paper.yaml", "cover", 300, 31),
                                                          ("forearm.yaml", "arm.lower.front", 600, 32)])
def test_a_long_grasp_engages_its_contact_limit(layout, patch, after_s, max_c):
    """On the prototype's network a grasp warms the cover to skin temperature and its heat
    flow falls to a fraction of a watt; on the default cover it decays more slowly. The
    observer follows either as one contact, so the guard's limit for contacts of five or ten
    minutes engages (on the prototype's network it never did: the contact was told over after
    one to two minutes; on the default cover, split in two, it was the guard's contact_gap_s
    that carried the timer across)."""
    text = (CONFIGS / layout).read_text().split("\nsafety:")[0].rstrip() + "\n" + dedent(f"""
        safety:
          contact_limits: [{{after_s: {after_s}, max_c: {max_c}}}]
        scenario:
          touches: [{{patch: {patch}, onset_s: 400, duration_s: 660, kind: grasp, skin_c: 34.3}}]
    """)
    skin, events, _ = run_skin(text, 400.0 + after_s + 20.0)
    trip = [e for e in wait_for(events) if isinstance(e, FaultEvent) and e.latched]
    minutes = f"{after_s / 60:.1f} min"
    assert trip and trip[0].reason.startswith(f"contact limit: patch '{patch}' has been in contact for {minutes}"), trip
    assert 400.0 + after_s <= trip[0].t < 400.0 + after_s + 2.0
    skin.close()


# --- patches whose contacts are not timed --------------------------------------------------------

def _skin_observed_by(times_contacts):
    """ONE_PATCH watched by an observer that finds no contact and answers ``times_contacts``
    (a callable) when asked whether its contacts can be timed."""
    from skinframe import hookimpl
    from skinframe.plugin.interfaces import Observer
    from skinframe.records import ObserverOutput

    class Quiet(Observer):
        def update(self, state):
            n = len(self.context.patches)
            return ObserverOutput(np.zeros(n), np.zeros(n, dtype=bool), [])

        def times_contacts(self):
            return times_contacts()

    class P:
        @hookimpl
        def skinframe_register_kinds(self, registry):
            registry.add_observer("quiet", Quiet, {})

    plugins = plugins_with(("quiet-plugin", P()))
    text = ONE_PATCH.replace("    controller:", "    observer: {kind: quiet}\n    controller:")
    return Skin(parse_layout(text, plugins=plugins), plugins)


def test_an_observer_that_cannot_say_whether_it_times_contacts_gets_its_patches_held_at_all_times(caplog):
    assert _skin_observed_by(lambda: None).guard.untimed == {}  # the default: the observer's flags are timed
    assert _skin_observed_by(lambda: np.array([True])).guard.untimed == {}
    assert _skin_observed_by(lambda: np.array([False])).guard.untimed["arm"].tolist() == [True]

    def broken():
        raise RuntimeError("no idea")

    with caplog.at_level("WARNING"):
        skin = _skin_observed_by(broken)
    assert skin.guard.untimed["arm"].tolist() == [True]  # the safe reading of no answer
    assert ("plugin 'quiet-plugin' (kind 'quiet'): observer of loop 'arm': times_contacts() failed "
            "(RuntimeError: no idea)") in caplog.text
    assert _skin_observed_by(lambda: np.array([True, False])).guard.untimed["arm"].tolist() == [True]  # malformed


def test_a_target_set_at_run_time_outside_where_a_held_patch_is_kept_is_said_not_to_be_reached():
    """A patch held to the contact limits at all times keeps its cover within them whatever
    its target: one set beyond them (by an operator or a scenario) is accepted, as the
    target limits allow it, and a notice says it will not be reached; within them, nothing."""
    text = ONE_PATCH.replace("    controller:", "    observer: {kind: heatflow-paper}\n    controller:") \
        + "safety:\n  contact_limits: [{after_s: 600, max_c: 38}]\n"
    skin = Skin(parse_layout(text))
    assert skin.guard.untimed["arm"].tolist() == [True]
    skin.set_target("arm.front", 36.0, who="test")
    assert skin.guard.take_events() == []
    skin.set_target("arm.front", 40.0, who="test")
    (notice,) = skin.guard.take_events()
    assert (notice.source, notice.latched, notice.patches, notice.loop) == ("safety", False, ("arm.front",), "arm")
    assert "target 40 degC set, outside" in notice.reason and "38 degC" in notice.reason
    assert notice.reason.endswith("it will not be reached")
    assert skin.loops[0].target.tolist() == [40.0]  # accepted: within the target limits
    timed = Skin(parse_layout(ONE_PATCH + "safety:\n  contact_limits: [{after_s: 600, max_c: 38}]\n"))
    timed.set_target("arm.front", 40.0, who="test")  # its contacts are timed: the row holds during one only
    assert timed.guard.take_events() == []


@pytest.mark.slow
def test_a_long_grasp_on_a_patch_seen_through_the_pipe_alone_meets_its_contact_limit_long_before_ten_minutes():
    """Through the pipe alone a grasp of minutes comes out in pieces or ends early, so the
    guard does not time it: its ten-minute limit holds from the start. The grasp warms the
    cover past it well within the ten minutes, and the loop trips; at rest it never does."""
    text = dedent("""
        skin: test
        tick_s: 0.1
        devices:
          d: {kind: sim, seed: 3}
        loops:
          l:
            actuator: d
            peltier: {min_c: 10, max_c: 40}
            pump: {flow_ml_min: 300}
            controller: {kind: bangbang, period_s: 1.0}
            sensors: {tank: d/ch0}
            observer: {kind: heatflow}
            branches:
              - {valve: 0, patches: [{name: held, sensors: {pipe: d/ch1}, target_c: 27}]}
              - {valve: 1, patches: [{name: other, sensors: {pipe: d/ch3}, target_c: 28}]}
        safety:
          contact_limits: [{after_s: 600, max_c: 27.5}]
    """)
    skin, events, _ = run_skin(text, 150.0)
    assert skin.guard.untimed["l"].tolist() == [True, True] and skin.guard.trips == {}
    def safety_events(latched: bool) -> list[FaultEvent]:
        return [e for e in events if isinstance(e, FaultEvent) and e.source == "safety" and e.latched == latched]

    wait_until(lambda: len(safety_events(False)) >= 2)  # delivered by the bus's own thread
    notices = safety_events(False)
    assert [(e.patches, e.latched, e.t) for e in notices] == [(("held",), False, 0.0), (("other",), False, 0.0)]
    assert "its cover is kept at or below 27.5 degC" in notices[0].reason
    assert "its target of 28 degC is outside that and will not be reached" in notices[1].reason
    skin.close()
    grasp = "scenario:\n  touches: [{patch: held, onset_s: 60, duration_s: 660, kind: grasp, skin_c: 34.9}]\n"
    skin, events, _ = run_skin(text + grasp, 300.0)
    wait_until(lambda: len(safety_events(True)) >= 1)
    trip = safety_events(True)
    assert trip[0].reason.startswith("contact limit: patch 'held', whose contacts its observer does not time")
    assert 60.0 < trip[0].t < 300.0  # within the grasp's first four minutes, not after its tenth
    skin.close()
