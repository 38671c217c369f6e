"""The oracle's test that bounds the detection delay (bench detect's "least delay possible")."""

from __future__ import annotations

import numpy as np
import pytest

from skinframe.lab.bench.bound import cover_response, glr_delays, noisy_contacts, oracle_delays, oracle_threshold
from skinframe_plugins.heatflow.detector import alarm_count, calibrate_threshold, onset_lags, signature_matrix
from skinframe_plugins.heatflow.network import PatchNetwork
from skinframe_plugins.sim.presets import PRESETS

DT = 0.1
SIGMA_C = 0.0104  # 0.01 degC noise and resolution


def default_net() -> PatchNetwork:
    return PatchNetwork.from_params(PRESETS["default"])


def test_the_cover_response_is_the_first_order_rise_of_the_cover_node():
    net = default_net()
    g = net.g_cover[0] + net.g_cover_amb
    tau = net.c_cover / g
    ticks = np.arange(1, 3001)
    rise = cover_response(np.full(len(ticks), 2.0), net, True, DT, SIGMA_C) * SIGMA_C
    np.testing.assert_allclose(rise, 2.0 / g * (1 - np.exp(-ticks * DT / tau)), rtol=1e-9)
    # the first second is a ramp of q / C: what makes a grasp on a thick cover slow to see
    assert abs(rise[9] - 2.0 * 1.0 / net.c_cover) < 0.01 * rise[9]


@pytest.mark.slow
def test_the_oracle_keeps_the_false_alarm_rate_it_was_set_for():
    mu = cover_response(np.full(60, 2.5), default_net(), True, DT, SIGMA_C)
    setting = 30.0
    h = oracle_threshold(mu, setting, DT)
    assert oracle_threshold(mu, 1.0, DT) > h
    # fresh noise: the oracle's statistic, every onset up to the window, counted as bench and test do
    lags = np.arange(1, len(mu) + 1)
    w = signature_matrix(mu, lags)
    noise = np.random.default_rng(7).standard_normal((30000 + len(mu) - 1, 20))
    windows = np.lib.stride_tricks.sliding_window_view(noise, len(mu), axis=0)  # ticks x channels x window
    stat = (windows @ w - 0.5 * (w ** 2).sum(axis=0)).max(axis=2)
    rate = alarm_count(stat, h, 1, len(mu)) / (stat.size * DT / 3600.0)
    assert setting / 1.5 < rate < setting * 1.5


def test_no_test_is_quicker_than_the_oracle_and_heatflows_is_close_to_it():
    """The oracle is a bound: on the same noise, the GLR that must also find the contact's size
    is slower on average, but not by much (its threshold is higher by about the log of the
    lags' spread; a ramp's evidence grows as the cube of time)."""
    net, rng = default_net(), np.random.default_rng(3)
    lags = onset_lags(150)
    step = cover_response(np.ones(150), net, True, DT, SIGMA_C)
    h_glr = calibrate_threshold(tuple(np.round(step, 12)), tuple(int(j) for j in lags), 1, 2.0, DT)
    means = []
    for watts in (1.5, 4.0):
        mu = watts * step
        data = noisy_contacts(mu, 300, rng)
        oracle = oracle_delays(mu, oracle_threshold(mu, 1.0, DT), data)
        glr = glr_delays(step, lags, h_glr, 1, data)
        assert (oracle < 150).all() and (glr < 150).all()
        assert oracle.mean() < glr.mean() < 1.1 * oracle.mean()
        means.append((oracle.mean(), glr.mean()))
    # a stronger grasp is seen sooner, by both
    assert means[1][0] < means[0][0] and means[1][1] < means[0][1]
