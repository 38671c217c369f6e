"""How soon a patch's contacts can be found, and the start-up warning for patches seen poorly."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from skinframe.engine.skin import Skin
from skinframe.lab.bench.modelcheck import run_checked
from skinframe.lab.bench.replay import record
from skinframe.records import FaultEvent
from skinframe.spec import Scenario
from skinframe_plugins.heatflow.detectability import (
    GRASP_W_K,
    TOUCH_W_K,
    contact_heat_w,
    expected_delay_s,
    poor_patch_warnings,
)
from skinframe_plugins.heatflow.network import PatchNetwork
from skinframe_plugins.heatflow.observer import HeatFlowObserver
from skinframe_plugins.sim.presets import PRESETS
from tests.helpers.common import ONE_PATCH
from tests.plugins.heatflow.test_observer import (
    forearm,
    one_patch_observer,
    one_patch_states,
    paper_forearm,
    touch,
)

TWO_BRANCHES = """\
skin: test
tick_s: 0.1
devices:
  d: {kind: sim, seed: 2}
loops:
  l:
    actuator: d
    peltier: {min_c: 10, max_c: 40}
    pump: {flow_ml_min: 300}
    controller: {kind: bangbang, period_s: 1.0}
    sensors: {tank: d/ch0}
    observer: {kind: heatflow%s}
    branches:
      - valve: 0
        patches:
          - {name: seen, sensors: {pipe: d/ch1, surface: d/ch2}, target_c: 30}
      - valve: 1
        patches:
          - {name: through.pipe.a, sensors: {pipe: d/ch3}, target_c: 30}
          - {name: through.pipe.b, sensors: {pipe: d/ch4}, target_c: 29}
"""


def run_events(text: str, duration_s: float) -> tuple[Skin, list[FaultEvent]]:
    """A run of the layout's text that trips nothing, and the fault events it published."""
    skin, events = run_checked(text, duration_s, Scenario())
    assert skin.guard.trips == {}
    return skin, events


@pytest.mark.parametrize("preset", ["default", "paper"])
def test_a_contacts_heat_is_what_the_simulator_gives_a_cover_at_rest(preset):
    """A grasp's and a touch's heat flow by the module's model against the simulator's own
    (the prototype's small cover saturates within a second: most of its heat comes first)."""
    layout = forearm()[0] if preset == "default" else paper_forearm()
    loop = next(iter(layout.loops.values()))
    grasped, touched = loop.patches[6], loop.patches[4]
    rec = record(layout, Scenario((touch(grasped.name, 60.0, 20.0, "grasp"), touch(touched.name, 60.0, 20.0, "touch")),
                                  (), ()), 76.0)
    k0 = int(np.searchsorted(rec.t, 60.0))
    net = PatchNetwork.from_params(PRESETS[preset])
    for patch, conductance in ((grasped, GRASP_W_K), (touched, TOUCH_W_K)):
        across = 34.0 - rec.states[k0 - 1].surface_c[patch.index]
        true = np.array([q[patch.index] for q in rec.contact_w[k0:k0 + 150]])
        model = contact_heat_w(net, conductance, across, 0.1, len(true))
        for seconds in (2.0, 5.0, 15.0):  # the energy it brings, over its first seconds
            n = int(seconds / 0.1)
            assert model[:n].sum() == pytest.approx(true[:n].sum(), rel=0.2), (patch.name, seconds)
        if preset == "paper" and patch is grasped:
            assert true[-1] < 0.05 * true[:10].max() and model[-1] < 0.05 * model[0]  # what the model is for


def test_the_expected_delay_is_the_median_delay_of_a_step_of_heat_in_noise():
    """A step of 1.5 W into a cover read at 0.04 degC of noise: the delay the module expects
    is the median of what the observer takes (12 noise draws, each found within 20 s)."""
    observer = one_patch_observer(noise_c=0.04)
    bank = observer.banks[0]
    expected = expected_delay_s(bank.test, np.full(bank.test.m, 1.5), 0.1)
    assert 2.0 < expected < 10.0  # a case where the noise shows: well above a tick
    delays = []
    for seed in range(12):
        obs = one_patch_observer(noise_c=0.04)
        for state in one_patch_states(1.5, 60.0, 80.0, 0.04, seed=seed):
            found = [e for e in obs.update(state).events if e.phase == "start"]
            if found:
                assert state.t >= 60.0  # not before the step: no false alarm in this minute
                delays.append(state.t - 60.0)
                break
    assert len(delays) == 12
    assert float(np.median(delays)) == pytest.approx(expected, rel=0.25)


def test_a_contact_without_heat_is_never_expected_to_be_found():
    observer = one_patch_observer()
    test = observer.banks[0].test
    net = PatchNetwork.from_params(PRESETS["default"])
    assert expected_delay_s(test, contact_heat_w(net, GRASP_W_K, 0.0, 0.1, test.m), 0.1) == np.inf
    [(name, text)] = poor_patch_warnings(["p"], "surface sensor", test, net, 0.1, np.array([34.0]), 34.0, 5.0)
    assert name == "p" and "is not expected to be found within the test's window of 15 s" in text
    assert "a light touch not at all" in text and "surface sensor on the patch" not in text
    assert "contact_limits" not in text  # a surface-sensed contact is followed whole


def test_patches_seen_through_the_pipe_alone_are_warned_about_once_at_start_each_by_name():
    skin, events = run_events(TWO_BRANCHES % "", 5.0)
    warned = [e for e in events if "firm grasp" in e.reason]
    assert [e.patches for e in warned] == [("through.pipe.a",), ("through.pipe.b",)]  # once each, not 'seen'
    for e in warned:
        assert e.t == 0.0 and not e.latched and e.loop == "l" and e.source.startswith("plugin ")
        assert f"patch '{e.patches[0]}' (pipe sensor only): a firm grasp" in e.reason
        assert "is expected to be found about" in e.reason and "s after it begins" in e.reason
        assert "A surface sensor on the patch" in e.reason
        # what a user relying on duration-aware limits must know: they hold here at all times
        assert "so the safety guard does not time this patch's contacts: it holds it to every " \
            "safety.contact_limits row at all times" in e.reason
    assert skin.guard.trips == {}  # a warning: the loop runs on
    assert skin.guard.untimed["l"].tolist() == [False, True, True]  # the surface-sensed patch's contacts are timed
    _, events = run_events(TWO_BRANCHES % ", poor_delay_s: 120", 1.0)
    assert not [e for e in events if "firm grasp" in e.reason]  # the user's bound: none is that slow


def test_the_shipped_surface_layout_is_not_warned_about():
    _, events = run_events(ONE_PATCH, 1.0)
    assert not [e for e in events if "firm grasp" in e.reason]


def test_warnings_that_fail_are_logged_and_the_run_goes_on(monkeypatch, caplog):
    def broken(self):
        raise RuntimeError("no signature")

    monkeypatch.setattr(HeatFlowObserver, "startup_warnings", broken)
    with caplog.at_level(logging.INFO, logger="skinframe.engine.stages"):
        skin, events = run_events(TWO_BRANCHES % "", 2.0)
    assert not [e for e in events if "firm grasp" in e.reason]
    assert "startup_warnings() failed: no signature" in caplog.text
    assert skin.loops[0].state is not None and np.isfinite(skin.loops[0].state.heat_flow_w).all()

