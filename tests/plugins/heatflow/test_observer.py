"""The ``heatflow`` observer: against the model's analytic response, and on simulated runs
whose truth the simulator knows (contact heat, energy, onset)."""

from __future__ import annotations

import dataclasses
import math
import re
from functools import lru_cache

import numpy as np
import pytest

from skinframe.config.reader import load_layout, parse_layout
from skinframe.config.scenario import TOUCH_RESISTANCE_K_W, load_scenario
from skinframe.engine.skin import Skin
from skinframe.events.bus import ContactEvent
from skinframe.lab.bench.detect import pipe_only_rest
from skinframe.lab.bench.replay import Recording, Replay, build_observer, record, replay, without_surface
from skinframe.lab.bench.scoring import generate
from skinframe.records import LoopCommand, LoopState
from skinframe.spec import FaultInjection, Layout, Scenario, TargetChange, Touch
from skinframe_plugins.heatflow.network import PatchNetwork
from skinframe_plugins.sim.presets import PRESETS
from tests.helpers.common import CONFIGS, ONE_PATCH


@lru_cache(maxsize=None)
def forearm():
    layout = load_layout(CONFIGS / "forearm.yaml")
    return layout, next(iter(layout.loops.values())), Skin(layout).plugins.registry


def touch(patch: str, onset: float, duration: float, kind: str = "grasp", skin_c: float = 34.0) -> Touch:
    return Touch(patch, onset, duration, skin_c, TOUCH_RESISTANCE_K_W[kind], 0.3, kind)


@lru_cache(maxsize=None)
def forearm_run(touches: tuple[Touch, ...], duration_s: float, seed: int = 5) -> Recording:
    """A simulated forearm run with bang-bang control and setpoint changes (pumps and valves switch)."""
    layout, loop, _ = forearm()
    changes = generate(loop, seed, duration_s, touches=False).targets
    return record(layout, Scenario(touches, (), changes), duration_s)


def starts(events: list[ContactEvent], patch: str | None = None) -> list[ContactEvent]:
    return [e for e in events if e.phase == "start" and (patch is None or e.patch == patch)]


def ends(events: list[ContactEvent], patch: str | None = None) -> list[ContactEvent]:
    return [e for e in events if e.phase == "end" and (patch is None or e.patch == patch)]


def observe(rec: Recording, patches=None, **options):
    _, loop, registry = forearm()
    obs = build_observer(registry, "heatflow", rec.loop, patches or rec.loop.patches, options, rec.layout.tick_s)
    return obs, replay(rec, obs)


# --- against the model's analytic response ---------------------------------------------


def one_patch_states(q_w: float, onset_s: float, duration_s: float, noise_c: float, seed: int = 1,
                     q_duration_s: float = math.inf):
    """Loop states of one patch whose cover follows the network exactly (analytic solution)
    with the pipe held at 30 degC and q_w into the cover from onset_s for q_duration_s."""
    net = PatchNetwork.from_params(PRESETS["default"])
    g = net.g_cover[0] + net.g_cover_amb
    pipe_c = 30.0
    rest = (net.g_cover[0] * pipe_c + net.g_cover_amb * net.ambient_c) / g
    rng = np.random.default_rng(seed)
    dt = 0.1
    states = []
    for k in range(int(duration_s / dt) + 1):
        t = k * dt
        cover = rest
        for start, sign in ((onset_s, 1.0), (onset_s + q_duration_s, -1.0)):  # a pulse: a step on, a step off
            if t > start:
                cover += sign * (q_w / g) * (1 - math.exp(-(t - start) * g / net.c_cover))
        states.append(LoopState(
            t=t, tank_c=31.0, peltier_c=32.0, pump_duty_pct=100.0, flow_ml_min=300.0, fault_flags=0,
            pipe_c=np.array([pipe_c + rng.normal(0, noise_c)]), surface_c=np.array([cover + rng.normal(0, noise_c)]),
            inlet_c=np.array([np.nan]), target_c=np.array([30.0]), controlled_c=np.array([cover]),
            valid=np.array([True]), heat_flow_w=np.zeros(1), contact=np.zeros(1, dtype=bool),
            last_command=LoopCommand.safe(1), valve_open=np.array([True])))
    return states


def one_patch_observer(**options):
    layout = parse_layout(ONE_PATCH, "<one patch>")
    loop = next(iter(layout.loops.values()))
    registry = Skin(layout).plugins.registry
    return build_observer(registry, "heatflow", loop, loop.patches, {"noise_c": 0.01, "quantum_c": 0.0, **options},
                          0.1)


def test_heat_flow_estimate_follows_a_known_step_in_amplitude_and_delay():
    q, onset = 3.0, 60.0
    states = one_patch_states(q, onset, 120.0, noise_c=0.01)
    obs = one_patch_observer()
    flow, events = [], []
    for s in states:
        out = obs.update(s)
        flow.append(out.heat_flow_w[0])
        events += out.events
    t, flow = np.array([s.t for s in states]), np.array(flow)
    before = flow[(t > 35) & (t < onset)]
    after = flow[(t > onset + 10) & (t < onset + 50)]
    assert abs(before.mean()) < 0.1 and abs(after.mean() - q) < 0.05 * q
    # the estimate's bandwidth (0.25 Hz) sets how soon it shows the step: half of it within a second
    smooth = np.convolve(flow, np.ones(5) / 5, mode="same")
    half = t[(t > onset) & (smooth > q / 2)][0]
    assert half - onset < 1.0
    start = starts(events)
    assert len(start) == 1 and start[0].t - onset < 2.0 and abs(start[0].onset_s - onset) < 0.5


@pytest.mark.slow
def test_no_contact_on_the_analytic_model_gives_no_event():
    obs = one_patch_observer(false_alarms_per_h=0.01)  # random alarms made negligible: what is left is the model's
    events = [e for s in one_patch_states(0.0, 1e9, 600.0, noise_c=0.01, seed=4) for e in obs.update(s).events]
    assert events == []


def test_a_reading_that_jumps_is_not_a_contact_but_a_grasp_after_it_is():
    """A jump of 0.3 degC within a tick (water changing at a switch, a reading knocked off)
    would take hundreds of watts: no skin gives that, so it is no contact. The twin restarts
    from the fast filter and finds the grasp that follows."""
    states = one_patch_states(3.0, 120.0, 180.0, noise_c=0.01)
    for s in states:
        if s.t >= 60.0:
            s.surface_c[0] += 0.3
    obs = one_patch_observer(false_alarms_per_h=0.01)
    events = [e for s in states for e in obs.update(s).events]
    (start,) = starts(events)
    assert 120.0 < start.t < 123.0 and 0.5 * 3.0 < start.peak_w < 2.0 * 3.0


# --- simulated runs ---------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.xdist_group("forearm-quiet-20min")  # one worker records the run once
def test_pump_and_valve_switching_without_contact_gives_no_event():
    rec = forearm_run((), 1200.0)
    switches = rec.switch_times()
    assert len(switches) >= 5  # bang-bang with setpoint changes: the pump and the valves switch
    water = rec.water_switch_times()  # what bench detect blames a patch's false alarm on
    for branch in rec.loop.branches:
        times = water[branch.patches[0]]
        assert all(np.array_equal(water[p], times) for p in branch.patches) and set(times) <= set(switches)
    assert any(len(times) < len(switches) for times in water.values())  # a closed branch's water stays still
    _, r = observe(rec, false_alarms_per_h=0.01)  # random false alarms made negligible: what is left is the model's
    assert starts(r.events) == []


@pytest.mark.slow
@pytest.mark.xdist_group("forearm-quiet-20min")  # one worker records the run once
def test_valves_closing_for_minutes_give_no_event_with_the_pipe_sensor_alone():
    """Behind a closed valve the pipe relaxes to a cover the twin could not see while water
    flowed, and what the model misses differs from when it flows: neither is a contact. Nor
    is the start (after the default warm-up), where the water warms from ambient and the
    cover is a guess: its error's shape runs from the warm-up's end."""
    rec = forearm_run((), 1200.0)
    closed = ~np.array([s.valve_open for s in rec.states], dtype=bool)
    assert closed.any(axis=0).all() and closed.mean() > 0.3  # every branch stands still a while
    _, r = observe(rec, without_surface(rec.loop), false_alarms_per_h=0.01)
    assert starts(r.events) == []


@pytest.mark.slow
@pytest.mark.parametrize("seed", [31, 44, 45])
def test_a_pipe_only_patch_raises_no_contact_as_its_warm_up_ends(seed):
    """At start the water warms from ambient and the twin's cover is a guess: an error of
    unknown size whose shape is a switch's, which the test projects out. Aligned with the
    start, that shape was fitted to a window the warm-up's end had cleared of most of it, and
    its tail was a contact on most patches seconds later (5 of 6 board seeds, at a tenth of
    the default rate); aligned with the warm-up's end, it is none."""
    layout, _, _ = forearm()
    devices = {k: dataclasses.replace(v, options={**v.options, "seed": seed}) for k, v in layout.devices.items()}
    rec = record(dataclasses.replace(layout, devices=devices), Scenario(), 150.0)
    _, r = observe(rec, without_surface(rec.loop), false_alarms_per_h=0.1)
    assert starts(r.events) == []


@pytest.mark.slow
def test_valves_switching_seconds_apart_raise_no_contact_through_the_pipe_alone():
    """Bang-bang near its targets switches valves a second or a few apart. Each switch's cover
    error is projected out until the next one; what it left in the window is then taken out
    for good. Left in, it read as a contact on several patches at once as the switches'
    readings settled: the shipped forearm (its own board seed) without its surface sensors,
    which bang-bang then runs on the pipes, gave 5 contacts in its first 400 s at rest, 2 of
    them at the same tick (at a tenth of the default rate: 3 in its first 200 s)."""
    text = re.sub(r", surface: board1/ch\d+", "", (CONFIGS / "forearm.yaml").read_text())
    layout = parse_layout(text, "<the forearm, pipe sensors only>")
    rec = record(layout, Scenario(), 200.0)
    opened = np.array([s.valve_open for s in rec.states], dtype=bool)
    switches = np.flatnonzero((opened[1:] != opened[:-1]).any(axis=1)) * layout.tick_s
    assert np.count_nonzero(np.diff(switches) <= 2.0) >= 5  # switches seconds apart, many times
    _, r = observe(rec, rec.loop.patches, false_alarms_per_h=0.1)
    assert starts(r.events) == []


@pytest.mark.slow
def test_pump_switching_with_the_pipe_sensor_alone_gives_no_event():
    layout = load_layout(CONFIGS / "paper-pipe.yaml")
    loop = next(iter(layout.loops.values()))
    changes = tuple(TargetChange(t, "*", c) for t, c in ((0, 23), (300, 25), (600, 23.5), (900, 24.5)))
    rec = record(layout, Scenario((), (), changes), 1200.0)
    pump = np.array([s.pump_duty_pct > 0 for s in rec.states])
    assert np.count_nonzero(pump[1:] != pump[:-1]) >= 4
    obs = build_observer(Skin(layout).plugins.registry, "heatflow", loop, loop.patches,
                         {"params": "paper", "false_alarms_per_h": 0.01}, layout.tick_s)
    assert starts(replay(rec, obs).events) == []



@pytest.mark.slow
def test_the_pipe_only_forearm_an_hour_at_rest_holds_the_false_alarm_rate_it_is_set_for():
    """The forearm seen through its pipes alone, an hour without a contact, its setpoints
    changed every 2 to 4 minutes: bang-bang then switches valves hundreds of times an hour,
    and the water model's misfit at each switch must not be told as contacts. At the default
    setting (1 per patch-hour) the false alarms stay within twice it (the bench's seeds 3 to 6
    gave 6.9 per patch-hour before switches were modelled), and nothing is told as a lasting
    heat flow where nothing touches (before the twin kept its water baselines only once
    settled, one patch was told 3 W for ten minutes)."""
    _, _, registry = forearm()
    got = pipe_only_rest(registry, seed=7, noise_c=0.01)
    assert got.switches > 200
    assert got.false_alarms_per_patch_hour <= 2.0
    assert got.flow.worst_median_w < 0.5
    assert got.flow.late_w < 0.2
@pytest.mark.slow
def test_a_long_contact_is_not_absorbed_into_the_baseline():
    onset, duration = 300.0, 120.0
    rec = forearm_run((touch("arm.wrist.top", onset, duration),), 600.0)
    obs, r = observe(rec)
    i = [p.name for p in rec.loop.patches].index("arm.wrist.top")
    assert len(starts(r.events, "arm.wrist.top")) == 1 and len(ends(r.events, "arm.wrist.top")) == 1
    t = rec.t
    during = (t > onset + 3) & (t < onset + duration)
    assert r.contact[during, i].mean() > 0.99
    flows = r.heat_flow_w[:, i]
    true = np.array(rec.contact_w)[:, i]
    assert flows[during].mean() == pytest.approx(true[during].mean(), rel=0.1)  # still all there after 2 minutes
    end = ends(r.events, "arm.wrist.top")[0]
    assert abs(end.end_s - (onset + duration)) < 2.0
    assert abs(obs.baseline[i]) < 0.1  # the baseline did not take the contact in


@pytest.mark.slow
def test_a_touch_upstream_is_not_reported_downstream():
    rec = forearm_run((touch("arm.upper.front", 300.0, 20.0),), 600.0)
    _, r = observe(rec, false_alarms_per_h=0.01)  # so that a start downstream is an echo, not a random alarm
    assert len(starts(r.events, "arm.upper.front")) == 1
    assert starts(r.events, "arm.upper.side") == [] and starts(r.events, "arm.upper.back") == []


@pytest.mark.slow
@pytest.mark.xdist_group("forearm-three-touches")  # one worker records the run once
def test_event_fields_match_the_simulated_truth():
    grasp, soft = touch("arm.lower.front", 300.0, 5.0), touch("arm.lower.side", 400.0, 12.0, "touch")
    short = touch("arm.wrist.top", 500.0, 2.5, "touch")
    rec = forearm_run((grasp, soft, short), 600.0)
    # a random alarm on these patches (one an hour each at the default) is not what is asked here
    _, r = observe(rec, false_alarms_per_h=0.1)
    index = {p.name: p.index for p in rec.loop.patches}
    # a light touch gives a tenth of a grasp's heat: its change points are found later and
    # less sharply (documented tolerances of the README)
    for truth, onset_tol, end_tol, energy_tol in ((grasp, 0.5, 1.5, 0.25), (soft, 2.0, 6.0, 0.6),
                                                  (short, 2.0, 6.0, 0.6)):
        (start,), (end,) = starts(r.events, truth.patch), ends(r.events, truth.patch)
        assert abs(start.onset_s - truth.onset_s) < onset_tol
        assert start.t > truth.onset_s and start.end_s is None
        assert abs(end.end_s - (truth.onset_s + truth.duration_s)) < end_tol
        energy = rec.touch_energy_j(index[truth.patch], truth.onset_s, truth.onset_s + truth.duration_s + 1)
        assert end.energy_j == pytest.approx(energy, rel=energy_tol)
        assert end.mean_w == pytest.approx(end.energy_j / (end.end_s - end.onset_s), rel=1e-3)
        assert end.label == truth.label and 0.5 <= end.confidence <= 1.0
        assert end.peak_w >= end.mean_w * 0.8 > 0
    # a short light touch's level, fitted since its onset, falls slowly after it: its end is
    # told once that level is less than any contact gives (it used to take 47 s here)
    assert ends(r.events, short.patch)[0].t < short.onset_s + short.duration_s + 35.0


@pytest.mark.xdist_group("forearm-three-touches")  # one worker records the run once
def test_bench_bounds_the_delay_of_a_runs_grasps_by_an_oracles(capsys):
    """bench detect's least delay possible, on the 5 s grasp of the event-field run: the
    oracle, told everything but the onset, is quicker than heatflow's test on the same noise,
    and both see a 4 W class grasp through the 200 J/K cover within a few seconds."""
    from skinframe.lab.bench.detect import delay_bound

    grasp, soft = touch("arm.lower.front", 300.0, 5.0), touch("arm.lower.side", 400.0, 12.0, "touch")
    short = touch("arm.wrist.top", 500.0, 2.5, "touch")
    _, _, registry = forearm()
    got = delay_bound(registry, forearm_run((grasp, soft, short), 600.0), "default", draws=40)
    assert "least delay possible on the 1 grasps >= 3 s" in capsys.readouterr().out
    oracle, heatflow = got["oracle"], got["heatflow"]
    assert len(oracle) == len(heatflow) == 40
    assert 0.3 < oracle.mean() < heatflow.mean() < 1.1 * oracle.mean() < 4.0


@pytest.mark.slow
@pytest.mark.xdist_group("forearm-quiet-20min")  # one worker records the run once
def test_false_alarm_rate_follows_its_setting_on_a_no_contact_run():
    rec = forearm_run((), 1200.0)
    setting = 30.0
    _, r = observe(rec, false_alarms_per_h=setting)
    patch_hours = (rec.hours - 30 / 3600) * len(rec.loop.patches)  # detection is off for the 30 s warm-up
    rate = len(starts(r.events)) / patch_hours
    # steps of the wrong sign for skin warmer than the cover are set aside as no contact; the
    # test's threshold for those patches is set for that, so the rate is still the setting
    assert setting / 2 <= rate <= setting * 1.5


@pytest.mark.slow
def test_a_sensor_fault_during_a_contact_ends_it_without_confidence():
    layout, loop, _ = forearm()
    fault = FaultInjection("board1", 17, "open", 310.0, 30.0)  # arm.wrist.top's surface channel
    rec = record(layout, Scenario((touch("arm.wrist.top", 300.0, 30.0),), (fault,), ()), 400.0)
    _, r = observe(rec)
    (end,) = ends(r.events, "arm.wrist.top")[:1]
    assert end.confidence == 0.0 and 309.0 < end.t < 312.0


@pytest.mark.slow
def test_the_pipe_sensor_alone_finds_a_grasp_on_the_paper_network_and_does_not_vouch_for_its_label():
    """Found, but through the pipe alone the heat flow is the water model's view of the contact,
    whose error is no noise (the bench's pipe-only labels were right 44 to 52 % of the time, told
    at 0.9): the label is told as the guess it is."""
    layout = load_layout(CONFIGS / "paper-pipe.yaml")
    loop = next(iter(layout.loops.values()))
    rec = record(layout, Scenario((touch("cover", 60.0, 10.0),), (), ()), 200.0)
    obs = build_observer(Skin(layout).plugins.registry, "heatflow", loop, loop.patches, {"params": "paper"},
                         layout.tick_s)
    events = replay(rec, obs).events
    found = starts(events)
    assert len(found) == 1 and 60.0 < found[0].t < 100.0
    assert [e.confidence for e in events] == [0.5, 0.5]


@pytest.mark.slow
def test_experiment_2_both_contacts_are_found_with_the_pipe_sensor_alone():
    """The prototype's Experiment 2: a 5 s grasp and a 5 s soft touch while the pipe is
    stepped 23, 24, 25 degC and the pump switches; the paper's observer missed both."""
    layout = load_layout(CONFIGS / "paper-pipe.yaml")
    scenario = load_scenario(CONFIGS / "scenarios" / "experiment2.yaml", layout)
    loop = next(iter(layout.loops.values()))
    rec = record(layout, scenario, 330.0)
    obs = build_observer(Skin(layout).plugins.registry, "heatflow", loop, loop.patches, {"params": "paper"},
                         layout.tick_s)
    found = starts(replay(rec, obs).events)
    assert len(found) == len(scenario.touches) == 2
    for start, truth in zip(found, scenario.touches):  # through the pipe, onsets are known to tens of seconds
        assert truth.onset_s < start.t < truth.onset_s + 60.0 and abs(start.onset_s - truth.onset_s) < 30.0


def test_contact_events_reach_subscribers_and_hooks_in_a_run():
    layout, _, _ = forearm()
    layout = dataclasses.replace(layout, scenario=Scenario((touch("arm.upper.back", 60.0, 4.0),), (), ()))
    skin = Skin(layout)
    got = []
    skin.subscribe(got.append, phase="start")
    skin.run(90.0)
    contacts = [e for e in got if isinstance(e, ContactEvent)]
    assert [e.patch for e in contacts] == ["arm.upper.back"] and contacts[0].seq > 0


def test_a_layout_names_no_observer_and_gets_heatflow_unless_it_says_none():
    layout = parse_layout(ONE_PATCH, "<one patch>")
    assert next(layout.patches()).observer.kind == "heatflow"
    off = parse_layout(ONE_PATCH.replace("    sensors: {tank: board1/ch0}\n",
                                         "    sensors: {tank: board1/ch0}\n    observer: none\n"), "<off>")
    assert next(off.patches()).observer is None


@pytest.mark.slow
def test_pipe_only_patches_use_the_pipe_model():
    rec = forearm_run((), 60.0)
    obs, _ = observe(rec, patches=without_surface(rec.loop))
    assert [b.filters.model for b in obs.banks] == ["pipe"]


def test_a_misspelt_observer_option_is_a_located_error():
    from skinframe.errors import ConfigError
    bad = ONE_PATCH.replace("    sensors: {tank: board1/ch0}\n",
                            "    sensors: {tank: board1/ch0}\n    observer: {kind: heatflow, bandwith_hz: 1}\n")
    with pytest.raises(ConfigError) as err:
        parse_layout(bad, "bad.yaml")
    text = str(err.value)
    assert "bad.yaml:" in text and "bandwith_hz" in text and "bandwidth_hz" in text


# --- off the home ground: noise other than stated, contacts of minutes ---------------------


@pytest.mark.slow
def test_readings_noisier_than_stated_leave_the_energy_and_the_false_alarm_rate_as_set():
    """Twice the noise the observer is told: it learns the spread within seconds of its
    warm-up (with its thresholds raised while it does), so a 3 W contact of 20 s is told
    with its energy, and false alarms stay at the rate set: 10 an hour here, so that an hour
    shows it (before, the energy came out halved and the first minutes brought a burst)."""
    states = one_patch_states(3.0, 300.0, 3600.0, noise_c=0.02, seed=2, q_duration_s=20.0)
    obs = one_patch_observer(false_alarms_per_h=10.0)
    events = [e for s in states for e in obs.update(s).events]
    (end,) = [e for e in ends(events) if abs(e.onset_s - 300.0) < 2.0]
    assert end.energy_j == pytest.approx(60.0, rel=0.1) and abs(end.end_s - 320.0) < 2.0
    assert end.label == "grasp" and end.peak_w == pytest.approx(3.0, rel=0.2)
    false = [e for e in starts(events) if abs(e.onset_s - 300.0) >= 2.0]
    assert len(false) <= 20  # within twice the rate set
    assert len([e for e in false if e.t < 300.0]) <= 2  # nor a burst while the spread is learnt
    assert obs.noise.variance[0] == pytest.approx(4.0, rel=0.1)


def paper_forearm() -> Layout:
    """The forearm on the prototype's network: the simulator's ``paper`` preset, the observer told it."""
    text = (CONFIGS / "forearm.yaml").read_text().split("\nscenario:")[0]
    text = text.replace("board1: {kind: sim, seed: 7}", "board1: {kind: sim, seed: 11, preset: paper}").replace(
        "peltier: {min_c: 10, max_c: 40, rate_c_s: 0.5}",
        "peltier: {min_c: 0, max_c: 55, rate_c_s: 0.5}\n    model: sim-paper\n    observer: {kind: heatflow, params: paper}")
    return parse_layout(text, "<forearm on the paper network>")


def observe_layout(layout: Layout, rec: Recording, **options) -> Replay:
    loop = next(iter(layout.loops.values()))
    told = loop.patches[0].observer
    obs = build_observer(Skin(layout).plugins.registry, "heatflow", loop, loop.patches,
                         {**(told.options if told is not None else {}), **options}, layout.tick_s)
    return replay(rec, obs)


def assert_one_contact(rec: Recording, r: Replay, truth: Touch, energy_rel: float = 0.1) -> ContactEvent:
    """The touch came out as one contact over its whole length, with its energy; its end event."""
    stop = truth.onset_s + truth.duration_s

    def near(events: list[ContactEvent]) -> list[ContactEvent]:
        return [e for e in events if truth.onset_s - 5.0 <= e.onset_s <= stop + 5.0]

    (start,), (end,) = near(starts(r.events, truth.patch)), near(ends(r.events, truth.patch))
    assert abs(start.onset_s - truth.onset_s) < 2.0 and abs(end.end_s - stop) < 10.0, (start, end)
    i = [p.name for p in rec.loop.patches].index(truth.patch)
    during = (rec.t > truth.onset_s + 3.0) & (rec.t < stop)
    assert r.contact[during, i].all()  # what the guard's contact limits time, unbroken
    assert end.energy_j == pytest.approx(rec.touch_energy_j(i, truth.onset_s, stop + 30.0), rel=energy_rel)
    return end


@pytest.mark.slow
def test_ten_minute_grasps_on_the_paper_network_are_one_contact_each_and_a_later_grasp_is_sized_as_if_first():
    """On the prototype's network a cover warms to skin temperature under a long grasp: its
    heat flow falls to a fraction of a watt. It was told ended after 1 to 2 minutes, with a
    tenth of its energy, and a grasp after it came out as a touch of a fifth of its energy."""
    layout = load_layout(CONFIGS / "paper.yaml")
    first, long, later = (touch("cover", 100.0, 10.0, skin_c=34.3), touch("cover", 200.0, 600.0, skin_c=34.3),
                          touch("cover", 900.0, 10.0, skin_c=34.3))
    light = touch("cover", 950.0, 15.0, "touch")
    rec = record(layout, Scenario((first, long, later, light), (), ()), 1000.0)
    r = observe_layout(layout, rec)
    # labelled by its peak across the difference at its onset: its mean, across the difference
    # at its end (the cover at skin temperature), made it a touch
    assert assert_one_contact(rec, r, long).label == "grasp"
    assert assert_one_contact(rec, r, light, energy_rel=0.2).label == "touch"
    (before,), (after,) = ([e for e in ends(r.events) if abs(e.onset_s - t.onset_s) < 2.0] for t in (first, later))
    for end, truth in ((before, first), (after, later)):
        assert end.energy_j == pytest.approx(rec.touch_energy_j(0, truth.onset_s, truth.onset_s + 40.0), rel=0.1)
    assert after.label == before.label == "grasp"
    # the forearm on the same network: two long grasps on two branches, overlapping
    forearm_layout = paper_forearm()
    grasps = (touch("arm.lower.front", 100.0, 600.0, skin_c=33.5), touch("arm.upper.side", 150.0, 600.0, skin_c=35.0))
    rec = record(forearm_layout, Scenario(grasps, (), ()), 800.0)
    r = observe_layout(forearm_layout, rec)
    for truth in grasps:
        assert assert_one_contact(rec, r, truth).label == "grasp"


@pytest.mark.slow
def test_a_decaying_ten_minute_grasp_is_not_ended_by_a_level_fitted_long_before():
    """A case where holding the end for confirm_s is not enough (bench detect's third seed):
    late in the grasp "ended 4 s ago" beat "unchanged" for seconds on end, while a change of
    level 19 s before explained the data better still (its own test over twice the
    threshold). The end, tested again after that change, no longer holds: the segment is
    re-anchored there, and the grasp stays one contact (it was told as two, 568 s and 36 s).
    Its onset at 1200 s, with the twin's baseline settled, is also the second case of the
    test below."""
    layout, loop, _ = forearm()
    grasp = touch("arm.lower.side", 1200.0, 600.0, skin_c=33.6)
    changes = generate(loop, 43, 2000.0, touches=False).targets
    rec = record(layout, Scenario((grasp,), (), changes), 2000.0)
    _, r = observe(rec)
    assert_a_grasp_and_peaks_a_skin_can_give(rec, r, grasp)


@pytest.mark.slow
def test_a_ten_minute_grasp_on_the_default_network_is_one_contact_with_its_energy_and_a_peak_a_skin_can_give():
    """A long grasp on the default cover: its heat flow decays as the cover warms, and a level
    fitted since long before runs high for the last seconds. It came out as up to four
    contacts, each end a few noisy readings or that lag taken for the heat flow gone; and
    its pieces carried energies of the segments' first ticks (peaks of 80 to 300 W, over
    the observer's own bound). At 300 s the twin's baseline is still settling (a grasp at
    1200 s, with it settled, is the test above)."""
    grasp = touch("arm.lower.front", 300.0, 600.0, skin_c=34.3)
    rec = forearm_run((grasp,), 1000.0)
    _, r = observe(rec)
    assert_a_grasp_and_peaks_a_skin_can_give(rec, r, grasp)


def assert_a_grasp_and_peaks_a_skin_can_give(rec: Recording, r: Replay, grasp: Touch) -> None:
    """One contact labelled a grasp, and every event's peak within max_contact_w and, at an
    end, no less than its mean."""
    assert assert_one_contact(rec, r, grasp).label == "grasp"
    for e in r.events:
        assert abs(e.peak_w) <= 20.0  # max_contact_w
        if e.phase == "end":
            assert abs(e.peak_w) >= abs(e.mean_w) * 0.999  # the peak is the largest of the levels the mean averages
