"""What the water's switches do to a pipe-only patch's twin and test."""

from __future__ import annotations

import numpy as np

from skinframe_plugins.heatflow.kalman import FilterDesign, KalmanBank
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
    assert switches.update(0, 0.0, flowing, twin).all()  # the first tick is a switch too
    assert not switches.update(50, 5.0, flowing, twin).any()
    twin.x[:, -1] = [-0.24, 0.1]  # what the twin learnt while water flowed
    settling = switches.update(51, 5.1, still, twin)  # the first patch's valve closes
    assert settling.tolist() == [True, False]
    assert twin.q.tolist() == [-0.24, 0.1]  # no still-water baseline yet: it starts from the one it had
    twin.x[0, -1] = 0.02  # learnt while the water stood still
    assert not switches.update(80, 8.0, still, twin).any()  # readings back 2 s after the switch
    switches.update(81, 8.1, flowing, twin)
    assert twin.q[0] == -0.24  # the water flows again: the flowing baseline is back
    switches.update(90, 9.0, still, twin)
    assert twin.q[0] == 0.02


def test_the_cover_error_is_projected_only_where_the_water_hides_the_cover():
    for preset, hidden in (("default", True), ("paper", False)):
        net, twin = pipe_twin(preset, 1)
        switches = WaterSwitches(net, 1, DT, settle_s=2.0)
        switches.update(0, 0.0, np.array([5.0]), twin)
        switches.update(1, 0.1, np.array([0.0]), twin)  # the valve closes
        nuisance = switches.nuisance(300, twin, True, 450)
        assert (nuisance is not None) == hidden
        if hidden:  # the shape of a cover error revealed 299 ticks ago, in the window's newest ticks
            assert nuisance.rows.tolist() == [0] and np.abs(nuisance.window[0, -300:]).max() > 1.0
            assert not nuisance.window[0, :-300].any()
