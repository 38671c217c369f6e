"""Contact events' labels and how sure they are (``plugins/heatflow/events.py``)."""

from __future__ import annotations

import math

import pytest

from skinframe_plugins.heatflow.events import UNKNOWN_SPREAD, conductance_spread, contact_event, label_of

GRASP_W_K = 0.25


def end_event(peak_w: float, peak_std_w: float, onset_cover_c: float, skin_spread_c: float = 1.0):
    return contact_event("p", "end", 20.0, 10.0, 15.0, peak_w, 0.5 * peak_w * 5.0, onset_cover_c + 5.0, 34.0,
                         GRASP_W_K, onset_cover_c=onset_cover_c, peak_std_w=peak_std_w,
                         skin_spread_c=skin_spread_c)


def test_a_conductance_of_unknown_precision_is_told_at_0_9_a_factor_3_from_the_boundary():
    assert label_of(3.0 * GRASP_W_K * 10.0, 24.0, 34.0, GRASP_W_K) == ("grasp", pytest.approx(0.9, abs=0.001))
    assert label_of(GRASP_W_K * 10.0 / 3.0, 24.0, 34.0, GRASP_W_K) == ("touch", pytest.approx(0.9, abs=0.001))
    assert label_of(GRASP_W_K * 10.0, 24.0, 34.0, GRASP_W_K)[1] == pytest.approx(0.5)


def test_a_peak_found_precisely_is_labelled_surely_even_near_the_boundary():
    """The prototype's grasps peak at 1.2 to 2.2 times the boundary's heat across the onset's
    difference, found to a few per cent: each was a grasp, but told at 0.73 to 0.85 from the
    distance alone. Known that well (and the skin to 1 K across 9 K), a factor 1.6 is sure."""
    event = end_event(peak_w=1.6 * GRASP_W_K * 9.0, peak_std_w=0.05, onset_cover_c=25.0)
    assert event.label == "grasp" and event.confidence > 0.99
    # the same peak told without its precision: the distance alone, as before
    assert label_of(1.6 * GRASP_W_K * 9.0, 25.0, 34.0, GRASP_W_K)[1] < 0.75


def test_a_peak_known_roughly_or_across_a_small_difference_is_told_less_surely():
    sure = end_event(peak_w=1.6 * GRASP_W_K * 9.0, peak_std_w=0.05, onset_cover_c=25.0).confidence
    rough = end_event(peak_w=1.6 * GRASP_W_K * 9.0, peak_std_w=2.5, onset_cover_c=25.0).confidence
    # 1.5 K across: the skin's own 1 K of spread is most of what the conductance is known to
    small = end_event(peak_w=1.6 * GRASP_W_K * 1.5, peak_std_w=0.001, onset_cover_c=32.5).confidence
    assert 0.5 < rough < 0.8 < sure and 0.5 < small < 0.8
    assert conductance_spread(1.0, 0.0, 1.5, 1.0) == pytest.approx(1.0 / 1.5)
    assert conductance_spread(2.0, 0.5, 10.0, 0.0) == pytest.approx(0.25)
    assert conductance_spread(2.0, None, 10.0, 0.0) == pytest.approx(UNKNOWN_SPREAD)
    assert conductance_spread(2.0, math.inf, 10.0, 1.0) == math.inf  # not known at all
