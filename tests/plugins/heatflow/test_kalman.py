"""The Kalman banks: missing readings and feeds, patch by patch, in both of their modes."""

from __future__ import annotations

import numpy as np
import pytest

from skinframe_plugins.heatflow.kalman import FilterDesign, KalmanBank
from skinframe_plugins.heatflow.network import PatchNetwork
from skinframe_plugins.sim.presets import PRESETS

DT = 0.1
NET = PatchNetwork.from_params(PRESETS["default"])
DESIGN = FilterDesign(0.0104, 0.05, 1e-4, DT)


def bank(model: str, count: int) -> KalmanBank:
    return KalmanBank(model, NET, DESIGN, count, 22.0)


def drive(banks: list[KalmanBank], ticks: int, rng: np.random.Generator, steady: bool, model: str,
          gap: tuple[int, int, str] | None = None) -> None:
    """The same readings into a bank of three patches and into one bank per patch; ``gap``
    (tick, patch, what) takes that patch's reading ("reading") or feed ("feed") away at that tick."""
    joint, *alone = banks
    coupling = np.array([8.0, 8.0, 4.0]) if model == "pipe" else None
    for k in range(ticks):
        feed = 30.0 + 0.2 * rng.standard_normal(3)
        measured = 25.0 + 0.1 * np.sin(k / 20) + 0.01 * rng.standard_normal(3)
        if gap is not None and k == gap[0]:
            (measured if gap[2] == "reading" else feed)[gap[1]] = np.nan
        frozen = np.array([False, k % 7 == 0, False])
        joint.step(feed, 22.0, measured, True, coupling, frozen=frozen, steady=steady)
        for j, single in enumerate(alone):
            single.step(feed[j:j + 1], 22.0, measured[j:j + 1], True, None if coupling is None else coupling[j:j + 1],
                        frozen=frozen[j:j + 1], steady=steady)


@pytest.mark.parametrize("model", ["cover", "pipe"])
@pytest.mark.parametrize("steady", [True, False])
def test_a_patch_without_a_reading_only_predicts_and_its_neighbours_go_on_as_if_alone(model, steady):
    rng = np.random.default_rng(3)
    banks = [bank(model, 3)] + [bank(model, 1) for _ in range(3)]
    drive(banks, 40, rng, steady, model)
    joint = banks[0]
    before = joint.x.copy()
    drive(banks, 1, rng, steady, model, gap=(0, 1, "reading"))
    assert joint.innovation[1] == 0.0  # nothing measured: no correction
    assert joint.x[1, -1] == before[1, -1]  # q is only corrected by a reading (its walk predicts no change)
    drive(banks, 30, rng, steady, model)
    for j in range(3):
        np.testing.assert_allclose(joint.x[j], banks[1 + j].x[0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(joint.P[j], banks[1 + j].P[0], rtol=0, atol=1e-12)
        assert np.isfinite(joint.x).all() and np.isfinite(joint.innovation).all()


@pytest.mark.parametrize("steady", [True, False])
def test_a_patch_whose_feed_is_missing_holds_its_estimate_and_the_others_go_on(steady):
    rng = np.random.default_rng(4)
    banks = [bank("pipe", 3)] + [bank("pipe", 1) for _ in range(3)]
    drive(banks, 40, rng, steady, "pipe")
    joint = banks[0]
    x, p = joint.x.copy(), joint.P.copy()
    drive(banks, 1, rng, steady, "pipe", gap=(0, 2, "feed"))
    np.testing.assert_array_equal(joint.x[2], x[2])  # held, not NaN
    np.testing.assert_array_equal(joint.P[2], p[2])
    assert not np.array_equal(joint.x[0], x[0])  # the others stepped
    drive(banks, 30, rng, steady, "pipe")
    assert np.isfinite(joint.x).all()
    for j in range(3):
        np.testing.assert_allclose(joint.x[j], banks[1 + j].x[0], rtol=0, atol=1e-9)


def test_banks_of_one_network_and_design_share_their_models_and_none_can_change_them():
    """Observers of one network are built often (a daemon's groups, every replay): their banks
    share one discretisation per model and coupling, which is read-only so that no bank can
    change another's."""
    net = PatchNetwork.from_params(PRESETS["default"])
    design = FilterDesign(0.0104, 1e-3, 1e-4, 0.1)
    first, second = (KalmanBank("pipe", net, design, n, 22.0).discrete(True, 2.5) for n in (1, 4))
    assert first is second
    other = KalmanBank("pipe", net, FilterDesign(0.02, 1e-3, 1e-4, 0.1), 1, 22.0).discrete(True, 2.5)
    assert other is not first and other.innovation_var > first.innovation_var  # noisier: its own filter
    for array in (first.phi, first.gain, first.signature, first.frozen_error):
        with pytest.raises(ValueError):
            array[0] = 0.0
