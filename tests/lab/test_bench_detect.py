"""What ``skinframe bench detect`` reports of the heat flow an observer tells at rest."""

from __future__ import annotations

import math

import numpy as np
import pytest

from skinframe.lab.bench.detect import RestFlow

DT = 0.1


def test_the_heat_flow_at_rest_is_split_at_the_baselines_settling_and_a_patchs_bias_is_found():
    t = np.arange(0.0, 3600.0, DT)
    rng = np.random.default_rng(5)
    flow = rng.normal(0.0, 0.1, (len(t), 3))
    # one patch told 2 W into its cover for ten minutes early in the run, with nothing there
    flow[(t >= 630.0) & (t < 1230.0), 1] += 2.0
    # a 20 s burst of 100 W later on another: it counts towards the mean size, not as a bias
    # (its window's mean would be 3.3 W)
    flow[(t >= 2500.0) & (t < 2520.0), 0] += 100.0
    # the warm-up's readings are the filters settling: never counted
    flow[t < 30.0] = 50.0
    got = RestFlow.of(t, flow, warmup_s=30.0)
    noise_size = 0.1 * math.sqrt(2.0 / math.pi)  # the mean size of N(0, 0.1)
    assert got.early_w == pytest.approx(noise_size + 2.0 * 600.0 / (3 * (1800.0 - 30.0)), rel=0.05)
    assert got.late_w == pytest.approx(noise_size + 100.0 * 20.0 / (3 * 1800.0), rel=0.05)
    # the windows start at the warm-up's end: the one from 630 s holds the 2 W whole
    assert got.worst_median_w == pytest.approx(2.0, abs=0.1)


def test_a_run_shorter_than_the_baselines_settling_has_no_late_figure():
    t = np.arange(0.0, 900.0, DT)
    got = RestFlow.of(t, np.full((len(t), 2), -0.3), warmup_s=30.0)
    assert got.early_w == pytest.approx(0.3)
    assert math.isnan(got.late_w)
    assert got.worst_median_w == pytest.approx(0.3)
