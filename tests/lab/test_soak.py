"""The soak benchmark's scenario: touches and target changes a user could make, over the whole run."""

from __future__ import annotations

from skinframe.config.reader import load_layout
from skinframe.engine.skin import Skin
from skinframe.lab.soak import random_scenario, resident_bytes
from tests.helpers.common import CONFIGS


def test_the_soak_scenario_spreads_touches_and_safe_targets_over_the_run():
    layout = load_layout(CONFIGS / "forearm.yaml")
    scenario = random_scenario(layout, 6 * 3600.0, seed=4)
    onsets = [t.onset_s for t in scenario.touches]
    assert len(scenario.touches) > 40 and onsets == sorted(onsets) and onsets[-1] > 5 * 3600
    assert all(1 <= t.duration_s <= 30 and t.label in ("grasp", "touch") for t in scenario.touches)
    assert all(o2 - o1 > 30 for o1, o2 in zip(onsets, onsets[1:]))  # one touch ends before the next
    assert {c.patch for c in scenario.targets} == {p.name for p in layout.patches()}
    assert all(26 <= c.target_c <= 34 for c in scenario.targets)
    assert random_scenario(layout, 6 * 3600.0, seed=4) == scenario  # reproducible
    guard = Skin(layout).guard
    for change in scenario.targets:
        guard.check_target(layout.patch(change.patch), change.target_c)  # each one accepted
    assert resident_bytes() > 10 * 2**20
