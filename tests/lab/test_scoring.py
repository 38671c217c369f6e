"""Scoring a detector's events against a scenario's touches (what bench detect reports)."""

from __future__ import annotations

import numpy as np

from skinframe.events.bus import ContactEvent
from skinframe.lab.bench.scoring import score
from skinframe.spec import Scenario, Touch


def test_starts_match_touches_on_their_patch_and_the_rest_are_false_alarms():
    touches = (Touch("a", 100.0, 5.0, 34.0, 1.5, 0.3, "grasp"), Touch("b", 200.0, 1.0, 34.0, 12.0, 0.3, "touch"))
    events = [
        ContactEvent("a", "start", 101.5, 100.2), ContactEvent("a", "end", 108.0, 100.2, 105.1, energy_j=10.0,
                                                               label="grasp"),
        ContactEvent("c", "start", 102.0, 101.0),  # another patch while "a" is touched: an echo, false
        ContactEvent("a", "start", 160.0, 159.0),  # long after the touch ended: false
        ContactEvent("d", "start", 300.0, 299.9),  # right after a switch at 299.0
    ]
    s = score(events, Scenario(touches), hours=1.0, patches=4, switches=np.array([299.0]),
              true_energy=lambda touch: 8.0, water_switches={"c": np.array([299.0]), "d": np.array([10.0])})
    assert s.detected == [True, False]
    assert s.delays_s == [1.5] and abs(s.onset_errors_s[0] - 0.2) < 1e-9
    assert s.energy_ratio == [1.25] and s.labels_right == [True]
    assert s.false_alarms == 3 and s.false_after_switch == 1
    assert s.false_after_water_switch == 0  # the switch at 299 did not change the water of "d"
    assert s.recall(3.0, 5.1, "grasp") == (1.0, 1) and s.recall(0.5, 2.0, "touch") == (0.0, 1)
    assert s.shortest_detected("grasp") == 5.0 and s.shortest_detected("touch") == float("inf")
