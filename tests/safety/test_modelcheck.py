"""The run-time model check: a patch that no longer answers as its model says is warned
about (once, naming it, suggesting ``skinframe tune``), and a plant that does is not."""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Callable

import numpy as np
import pytest

from skinframe.config.reader import parse_layout
from skinframe.engine.skin import Skin
from skinframe.errors import ConfigError
from skinframe.lab.bench.identify import reference_fits
from skinframe.lab.bench.modelcheck import (
    LEAKY_COVER,
    grasps,
    model_warnings,
    run_checked,
    target_steps,
    with_device_options,
)
from skinframe.lab.bench.tune import two_patch_layout
from skinframe.records import FaultEvent, LoopCommand, LoopState
from skinframe.safety.modelcheck import LoopModelCheck
from skinframe.spec import ModelCheckSpec, Scenario
from tests.helpers.common import ONE_PATCH


def run(text: str, duration_s: float, scenario: Scenario) -> tuple[Skin, list[FaultEvent]]:
    skin, events = run_checked(text, duration_s, scenario)
    assert skin.guard.trips == {}
    return skin, events


@pytest.mark.slow
def test_a_cover_whose_gain_fell_30_percent_is_warned_about_once_by_name():
    text = with_device_options(two_patch_layout("default"), LEAKY_COVER)
    truth = reference_fits(parse_layout(with_device_options(two_patch_layout("default", noise_c=0.0), LEAKY_COVER)),
                           "l", 4.0)["cover"]
    assert truth.gain / 0.932 - 1.0 == pytest.approx(-0.3, abs=0.05)  # the plant is what this test says
    skin, events = run(text, 2400.0, Scenario((), (), target_steps(3, 2400.0, 24.0, 34.0)))
    found = model_warnings(events)
    assert found and {e.patches for e in found} == {("cover",)}  # the pipe-only patch still fits its model
    heating = [e for e in found if "(heating)" in e.reason]
    assert len(heating) == 1 and not heating[0].latched and heating[0].loop == "l"
    assert "a gain of" in heating[0].reason and "against its model's 0.932" in heating[0].reason
    assert "skinframe tune LAYOUT --patch cover" in heating[0].reason
    check = skin.loops[0].model_check
    assert check is not None
    est, enough = check.estimates("heat")
    assert enough[0] and est.gain[0] == pytest.approx(truth.gain, rel=0.1)
    assert est.tau_s[0] == pytest.approx(truth.tau_s, rel=0.2)


@pytest.mark.slow
def test_the_nominal_plant_touched_now_and_then_gives_no_warning_in_an_hour():
    """With the observer's contacts left out, grasps up to five minutes long do not move the
    estimates: no warning in the hour, gains within 10 % of the model."""
    text = two_patch_layout("default").replace("observer: none", "observer: {kind: heatflow}")
    assert_nominal(*run(text, 3600.0, Scenario(grasps(), (), target_steps(4, 3600.0, 24.0, 34.0))))


@pytest.mark.slow
def test_the_prototype_network_gives_no_warning_in_an_hour():
    """The prototype's conductive network, whose FOPDT is far from the default one (a gain of
    0.26, the pipe as slow as the cover)."""
    assert_nominal(*run(two_patch_layout("paper"), 3600.0, Scenario((), (), target_steps(4, 3600.0, 23.0, 27.0))))


def assert_nominal(skin: Skin, events: list[FaultEvent]) -> None:
    assert model_warnings(events) == []
    check = skin.loops[0].model_check
    assert check is not None
    est, enough = check.estimates("heat")
    assert enough.any()  # the hour was enough to judge
    for j, patch in enumerate(skin.layout.loops["l"].patches):
        assert est.gain[j] == pytest.approx(patch.model.heat.gain, rel=0.1), patch.name


def synthetic_states(gain: float | Callable[[float], float], tau_s: float, seconds: float, tick_s: float = 0.5):
    """A pipe-only patch that is exactly first order from its water (``gain``, or its gain at
    each time, and ``tau_s``), its valve switching every 40 s, the tank stepping between two
    temperatures."""
    gain_at = gain if callable(gain) else (lambda t: gain)
    y, amb = 8.0, 22.0
    rng = np.random.default_rng(0)
    for k in range(int(seconds / tick_s)):
        t = k * tick_s
        alpha, beta = gain_at(t) / tau_s, (1.0 - gain_at(t)) / tau_s
        tank = 34.0 if (t // 600) % 2 == 0 else 26.0
        valve = (t // 40) % 2 == 0
        pipe = amb + y + rng.normal(0.0, 0.01)
        yield LoopState(t=t, tank_c=tank, peltier_c=tank, pump_duty_pct=100.0, flow_ml_min=300.0, fault_flags=0,
                        pipe_c=np.array([pipe]), surface_c=np.array([math.nan]), inlet_c=np.array([math.nan]),
                        target_c=np.array([30.0]), controlled_c=np.array([pipe]), valid=np.array([True]),
                        heat_flow_w=np.zeros(1), contact=np.zeros(1, dtype=bool),
                        last_command=LoopCommand.safe(1), valve_open=np.array([valve]))
        drive = alpha * (tank - amb - y) if valve else 0.0
        y += tick_s * (drive - beta * y)


def pipe_only_loop(tau_s: float, gain: float):
    text = ONE_PATCH.replace(", surface: board1/ch2", "")
    layout = parse_layout(text)
    loop = layout.loops["arm"]
    patch = loop.patches[0]
    model = dataclasses.replace(patch.model, heat=dataclasses.replace(patch.model.heat, tau_s=tau_s, gain=gain),
                                cool=dataclasses.replace(patch.model.cool, tau_s=tau_s, gain=gain))
    return dataclasses.replace(loop, patches=(dataclasses.replace(patch, model=model),))


def test_the_estimates_recover_a_first_order_patch_and_a_pause_leaves_no_row_across_it():
    loop = pipe_only_loop(200.0, 0.8)
    check = LoopModelCheck(loop, ModelCheckSpec(memory_s=1800.0))
    for state in synthetic_states(0.8, 200.0, 3600.0):
        assert check.update(state, held=1200.0 <= state.t < 1500.0) == []
    for mode in ("heat", "cool"):
        est, enough = check.estimates(mode)
        assert enough[0], mode
        assert est.gain[0] == pytest.approx(0.8, rel=0.02) and est.tau_s[0] == pytest.approx(200.0, rel=0.05)
        assert est.gain_se[0] < 0.02 and est.tau_se[0] < 10.0


def test_a_model_off_by_more_than_the_fraction_is_warned_about_once_and_again_only_after_it_came_back():
    model = pipe_only_loop(200.0, 0.5)
    check = LoopModelCheck(model, ModelCheckSpec(memory_s=900.0, drift_fraction=0.2))

    def plant_gain(t: float) -> float:  # off the model, then on it for an hour, then off again
        return 0.5 if 3600.0 <= t < 7200.0 else 0.8

    found = [e for state in synthetic_states(plant_gain, 200.0, 10800.0) for e in check.update(state, held=False)]
    first = [e for e in found if e.t < 3600.0]
    assert [e.patches for e in first] == [("arm.front",)] * 2  # heating and cooling, once each
    assert all(re.search(r"a gain of 0\.(79|8)\d* \+- 0\.0\d+ against its model's 0\.5 \(\+6\d%\)", e.reason)
               for e in first)
    assert not [e for e in found if 3600.0 <= e.t < 7200.0]
    again = [e for e in found if e.t >= 7200.0]
    assert {e.patches for e in again} == {("arm.front",)} and any("(heating)" in e.reason for e in again)


def test_the_model_check_section_is_read_checked_and_can_be_turned_off():
    off = parse_layout(ONE_PATCH + "safety: {model_check: {enabled: false}}\n")
    assert Skin(off).loops[0].model_check is None
    tuned = parse_layout(ONE_PATCH + "safety: {model_check: {drift_fraction: 0.3, memory_s: 3600}}\n")
    assert tuned.safety.model_check == ModelCheckSpec(drift_fraction=0.3, memory_s=3600.0)
    assert Skin(tuned).loops[0].model_check is not None
    with pytest.raises(ConfigError, match=r"safety\.model_check\.drift_fraction"):
        parse_layout(ONE_PATCH + "safety: {model_check: {drift_fraction: 0}}\n")


@pytest.mark.slow
def test_an_observer_whose_network_does_not_fit_its_cover_is_warned_about_once_per_patch():
    """The thick cover watched by an observer with the default network: its innovations at rest
    are several times the noise it was told, which makes it blind to light touches. The
    pipe-only patch's spread is learnt over its pipe baseline (ten minutes of rest), so its
    warning comes later: at its end, not within the surface sensor's first minutes."""
    text = two_patch_layout("thick").replace("observer: none", "observer: {kind: heatflow}")
    _, events = run(text, 1200.0, Scenario((), (), target_steps(5, 1200.0, 24.0, 34.0)))
    found = [e for e in model_warnings(events) if "observer's innovations" in e.reason]
    assert [e.patches for e in found] == [("cover",), ("pipe-only",)]
    assert found[0].t < 600.0 <= found[1].t
    for e in found:
        times = float(re.search(r"are (\d+\.\d) times as wide", e.reason).group(1))
        assert times >= 3.0 and not e.latched and "noise_c" in e.reason


def test_an_observer_that_does_not_say_or_fails_to_gives_no_misfit():
    class Silent:
        def misfit(self):
            return None

    class Broken:
        def misfit(self):
            raise RuntimeError("no")

    from skinframe.engine.skin import ObserverGroup
    from skinframe.engine.stages import observer_misfit
    skin = Skin(parse_layout(two_patch_layout("default")))
    lr = skin.loops[0]
    lr.observers = [ObserverGroup(Silent(), np.array([0]), "silent", "test"),
                    ObserverGroup(Broken(), np.array([1]), "broken", "test")]
    assert np.isnan(observer_misfit(lr)).all()


def test_a_model_check_that_fails_is_turned_off_with_one_event_and_the_loop_runs_on(monkeypatch):
    def broken(self, state, held, misfit=None):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(LoopModelCheck, "update", broken)
    skin, events = run(two_patch_layout("default"), 60.0, Scenario())
    said = model_warnings(events)
    assert len(said) == 1 and "failed (ZeroDivisionError: a bug)" in said[0].reason and not said[0].latched
    assert skin.loops[0].model_check is None and skin.guard.trips == {}
