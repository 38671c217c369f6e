"""What the water's switches do to a pipe-only patch's twin and test."""

from __future__ import annotations

import numpy as np
import pytest

from skinframe_plugins.heatflow.kalman import FROZEN_TICKS, FilterDesign, KalmanBank
from skinframe_plugins.heatflow.network import PatchNetwork
from skinframe_plugins.heatflow.switches import WaterSwitches
from skinframe_plugins.sim.presets import PRESETS

DT = 0.1


def pipe_twin(preset: str, count: int) -> tuple[PatchNetwork, KalmanBank]:
    net = PatchNetwork.from_params(PRESETS[preset])
    return net, KalmanBank("pipe", net, FilterDesign(0.0104, 1e-3, 1e-4, DT), count, 22.0)


def test_each_water_state_keeps_its_own_baseline_and_readings_settle_after_a_switch():
    net, twin = pipe_twin("default", 2)
    switches = WaterSwitches(net, 2, DT, settle_s=2.0)
    flowing, still = np.array([5.0, 5.0]), np.array([0.0, 5.0])
    assert switches.update(0, 0.0, flowing, twin, settled=True).all()  # the first tick is a switch too
    assert not switches.update(50, 5.0, flowing, twin, settled=True).any()
    twin.x[:, -1] = [-0.24, 0.1]  # what the twin learnt while water flowed
    settling = switches.update(51, 5.1, still, twin, settled=True)  # the first patch's valve closes
    assert settling.tolist() == [True, False]
    assert twin.q.tolist() == [-0.24, 0.1]  # no still-water baseline yet: it starts from the one it had
    twin.x[0, -1] = 0.02  # learnt while the water stood still
    assert not switches.update(80, 8.0, still, twin, settled=True).any()  # readings back 2 s after the switch
    switches.update(81, 8.1, flowing, twin, settled=True)
    assert twin.q[0] == -0.24  # the water flows again: the flowing baseline is back
    switches.update(90, 9.0, still, twin, settled=True)
    assert twin.q[0] == 0.02


def test_until_the_twins_baseline_has_settled_it_carries_its_q_over_switches_and_keeps_none():
    """The start's cover errors are in the twin's q while it still learns at its first gain:
    kept as one water's baseline, that error came back at every switch to it."""
    net, twin = pipe_twin("default", 1)
    switches = WaterSwitches(net, 1, DT, settle_s=2.0)
    flowing, still = np.array([5.0]), np.array([0.0])
    switches.update(0, 0.0, flowing, twin, settled=False)
    twin.x[0, -1] = -4.0  # the start's cover error, taken up while the water flowed
    switches.update(100, 10.0, still, twin, settled=False)
    assert twin.q[0] == -4.0 and np.isnan(switches.baselines).all()  # carried over, kept for neither
    twin.x[0, -1] = 0.3  # learnt while the water stood still
    switches.update(200, 20.0, flowing, twin, settled=False)
    assert twin.q[0] == 0.3  # not the -4 W of the start
    switches.update(300, 30.0, still, twin, settled=True)  # settled: the water it leaves keeps its baseline
    twin.x[0, -1] = 0.1
    switches.update(400, 40.0, flowing, twin, settled=True)
    assert twin.q[0] == 0.3


def test_the_cover_error_is_projected_only_where_the_water_hides_the_cover():
    for preset, hidden in (("default", True), ("paper", False)):
        net, twin = pipe_twin(preset, 1)
        switches = WaterSwitches(net, 1, DT, settle_s=2.0)
        switches.update(0, 0.0, np.array([5.0]), twin, settled=True)
        switches.update(1, 0.1, np.array([0.0]), twin, settled=True)  # the valve closes
        nuisance = switches.nuisance(300, twin, True, FILTERS)
        assert (nuisance is not None) == hidden
        if hidden:  # the shape of a cover error revealed 299 ticks ago, in the window's newest ticks
            assert nuisance.rows.tolist() == [0] and np.abs(nuisance.window[0, -300:]).max() > 1.0
            assert not nuisance.window[0, :-300].any()
            assert_tabled(nuisance)


FILTERS = np.random.default_rng(3).standard_normal((450, 18)).astype(np.float32)  # a test's window x lags
FILTERS[:400, 0] = 0.0  # a short lag's filter: nonzero on its newest ticks only


def assert_tabled(nuisance) -> None:
    """What the tables hand the test is what it would compute from the windows itself."""
    assert nuisance.energy == pytest.approx((nuisance.window ** 2).sum(axis=1), rel=1e-9, abs=1e-12)
    exact = nuisance.window @ FILTERS.astype(np.float64)  # the tables keep them in the test's single precision
    np.testing.assert_allclose(nuisance.filtered, exact, rtol=1e-6, atol=1e-6 * np.abs(exact).max())


def test_the_rows_a_switch_reaches_are_kept_between_switches_and_dropped_when_it_leaves_the_window():
    """Patches on two couplings, switched at different ticks: each tick's nuisance is the one
    worked out afresh (rows, windows by age), until the older switch leaves the window."""
    net, twin = pipe_twin("default", 3)
    switches = WaterSwitches(net, 3, DT, settle_s=2.0)
    switches.update(0, 0.0, np.array([5.0, 5.0, 5.0]), twin, settled=True)
    switches.update(10, 1.0, np.array([0.0, 5.0, 5.0]), twin, settled=True)  # the first patch's valve closes
    switches.update(20, 2.0, np.array([0.0, 2.5, 5.0]), twin, settled=True)  # the second's flow halves
    switched_at = {2: 0, 0: 10, 1: 20}  # the first tick is a switch too
    leaves = {row: tick + FROZEN_TICKS + 450 - 1 for row, tick in switched_at.items()}  # the first tick it is out
    for k in (21, 22, 500, *[t + d for t in leaves.values() for d in (-1, 0)]):
        kept = switches.nuisance(k, twin, True, FILTERS)
        fresh = WaterSwitches(net, 3, DT, settle_s=2.0)
        fresh.coupling, fresh.switch_tick = switches.coupling.copy(), switches.switch_tick.copy()
        again = fresh.nuisance(k, twin, True, FILTERS)
        expected = sorted(row for row, out in leaves.items() if k < out)
        if not expected:
            assert kept is None and again is None
            continue
        assert sorted(kept.rows.tolist()) == expected and kept.rows.tolist() == again.rows.tolist()
        np.testing.assert_array_equal(kept.window, again.window)
        assert_tabled(kept)
        for j, row in enumerate(kept.rows):  # each row's window is its signature's at its switch's age
            table = switches.table(twin, True, float(np.round(switches.coupling[row], 6)), FILTERS)
            np.testing.assert_array_equal(kept.window[j], table.windows[k - switched_at[row] + 1])
    # a switch after all had left: the third's valve
    switches.update(4000, 400.0, np.array([0.0, 2.5, 0.0]), twin, settled=True)
    after = switches.nuisance(4001, twin, True, FILTERS)
    assert after is not None and after.rows.tolist() == [2]


def test_a_restarted_test_takes_the_cover_error_from_its_restart_and_a_switch_after_it_from_the_switch():
    """The warm-up's end restarts a pipe-only test: the twin's cover error is then of unknown
    size, its shape a switch's from that tick, with no readings ignored; the next switch of
    the water is a switch again."""
    net, twin = pipe_twin("default", 2)
    switches = WaterSwitches(net, 2, DT, settle_s=2.0)
    switches.update(0, 0.0, np.array([5.0, 5.0]), twin, settled=True)  # the start: a switch of both
    switches.restart(np.array([True, False]), 300)  # the first patch's test starts at 30 s
    nuisance = switches.nuisance(310, twin, True, FILTERS)
    assert sorted(nuisance.rows.tolist()) == [0, 1]
    restarted = switches.table(twin, True, 5.0, FILTERS, blind=0)
    switched = switches.table(twin, True, 5.0, FILTERS)
    by_row = {int(r): nuisance.window[j] for j, r in enumerate(nuisance.rows)}
    np.testing.assert_array_equal(by_row[0], restarted.windows[310 - 300 + 1])
    np.testing.assert_array_equal(by_row[1], switched.windows[310 + 1])
    assert restarted.windows[1 + 5, -1] != 0.0 and switched.windows[1 + 5, -1] == 0.0  # 0.5 s in: read, or not yet
    assert_tabled(nuisance)
    switches.update(400, 40.0, np.array([0.0, 5.0]), twin, settled=True)  # the first patch's valve closes
    again = switches.nuisance(401, twin, True, FILTERS)
    row = list(again.rows).index(0)
    np.testing.assert_array_equal(again.window[row], switches.table(twin, True, 0.0, FILTERS).windows[2])
