"""The spread of the innovations at rest, learnt by each patch (:mod:`skinframe_plugins.heatflow.spread`)."""

from __future__ import annotations

import numpy as np
import pytest

from skinframe_plugins.heatflow.spread import NoiseSpread


def learn(spread: NoiseSpread, samples: np.ndarray) -> None:
    rows = np.arange(samples.shape[1])
    for e in samples:
        spread.learn(rows, np.ones(len(rows), dtype=bool), e)


def test_the_spread_is_learnt_within_seconds_and_the_thresholds_come_back_down():
    rng = np.random.default_rng(3)
    spread = NoiseSpread(2, prior_samples=20, samples_per_tau=np.array([1200.0, 20000.0]))
    assert spread.threshold_factor(np.arange(2)) == pytest.approx([1 + 3 * (np.sqrt(2 / 20) - np.sqrt(2 / 1200)),
                                                                   1 + 3 * (np.sqrt(2 / 20) - np.sqrt(2 / 20000))])
    learn(spread, rng.normal(0.0, 2.0, size=(300, 2)))  # 30 s at 10 Hz of twice the stated noise
    assert spread.variance == pytest.approx([4.0, 4.0], rel=0.2)
    assert np.all(spread.sigma(np.arange(2)) > 1.7)
    early = spread.threshold_factor(np.arange(2))
    assert np.all(early > 1.0)
    learn(spread, rng.normal(0.0, 2.0, size=(6000, 2)))
    assert spread.variance == pytest.approx([4.0, 4.0], rel=0.1)
    assert np.all(spread.threshold_factor(np.arange(2)) < early)
    assert spread.threshold_factor(np.arange(2))[0] == 1.0  # a time scale's worth: as calibrated
    assert spread.threshold_factor(np.arange(1)) is None


def test_one_outlier_does_not_set_the_spread_and_the_stated_noise_is_a_floor():
    spread = NoiseSpread(1, prior_samples=20, samples_per_tau=np.array([1200.0]))
    learn(spread, np.full((100, 1), 0.3))  # quieter than stated
    assert spread.variance[0] == pytest.approx((20 + 100 * 0.09) / 120) and spread.sigma(np.arange(1))[0] == 1.0
    spread.learn(np.arange(1), np.array([True]), np.array([1e6]))  # a reading knocked off
    assert spread.variance[0] < 1.0


def test_only_calm_patches_learn():
    spread = NoiseSpread(2, prior_samples=20, samples_per_tau=np.array([1200.0, 1200.0]))
    for _ in range(50):
        spread.learn(np.arange(2), np.array([True, False]), np.array([3.0, 3.0]))
    assert spread.variance[0] > 2.0 and spread.variance[1] == 1.0 and spread.samples[1] == 0
