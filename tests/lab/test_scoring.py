"""Scoring a detector's events against a scenario's touches (what bench detect reports)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from skinframe.events.bus import ContactEvent
from skinframe.lab.bench.detect import long_contact
from skinframe.lab.bench.scoring import reliability, score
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


def test_label_reliability_tells_how_often_each_confidence_was_right():
    right = np.array([True, False, True, True, True, False])
    confidence = np.array([0.55, 0.58, 0.62, 0.95, 1.0, 0.91])
    assert reliability(right, confidence) == "0.5-0.6: 50% of 2, 0.6-0.7: 100% of 1, 0.9-1.0: 67% of 3"
    assert reliability(np.zeros(0, dtype=bool), np.zeros(0)) == "no label told"


def test_a_long_contact_is_scored_by_its_pieces_early_ends_and_longest_unbroken_stretch():
    """A 600 s grasp told as two contacts, the first ended 300 s early: two contacts, one
    early end, the longest stretch the flag held, and a false start before it left out."""
    dt = 0.1
    t = np.arange(0.0, 900.0, dt)
    contact = np.zeros((len(t), 2), dtype=bool)
    contact[(t >= 101.0) & (t < 400.0), 1] = True
    contact[(t >= 420.0) & (t < 701.0), 1] = True
    events = [ContactEvent("b", "start", 20.0, 19.0), ContactEvent("b", "end", 25.0, 19.0, 22.0),  # before: not it
              ContactEvent("b", "start", 101.0, 100.5), ContactEvent("b", "end", 401.5, 100.5, 400.0),
              ContactEvent("b", "start", 421.0, 419.0), ContactEvent("b", "end", 702.0, 419.0, 700.8),
              ContactEvent("a", "start", 300.0, 299.0)]  # another patch
    rec = SimpleNamespace(t=t, loop=SimpleNamespace(patches=(SimpleNamespace(name="a"), SimpleNamespace(name="b"))),
                          layout=SimpleNamespace(tick_s=dt))
    got = long_contact(rec, SimpleNamespace(events=events, contact=contact), Touch("b", 100.0, 600.0, 34.0, 1.5,
                                                                                    0.3, "grasp"))
    assert (got.contacts, got.early_ends) == (2, 1)
    assert got.longest_s == pytest.approx(299.0, abs=0.2)  # 101 to 400 s
    assert got.onset_error_s == pytest.approx(0.5) and got.end_error_s == pytest.approx(0.8)
