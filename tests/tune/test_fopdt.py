"""The tune's FOPDT fit and early stop on responses whose truth is known."""

from __future__ import annotations

import numpy as np
import pytest

from skinframe.tune.fopdt import StepInput, fit_step, step_response
from skinframe.tune.settle import StepWatch, three_point


@pytest.mark.parametrize("ramp_s", [0.0, 20.0])
def test_a_noisy_fopdt_response_is_recovered_with_its_ramp(ramp_s):
    step = StepInput(10.0, 5.0, ramp_s)
    t = np.arange(0, 3000, 1.0)
    y = step_response(t, step, 0.8, 450.0, 42.0) + np.random.default_rng(0).normal(0, 0.01, t.size)
    fit = fit_step(t, y, step, noise_c=0.01)
    assert fit.ok, fit.problems
    assert fit.gain == pytest.approx(0.8, rel=0.01)
    assert fit.tau_s == pytest.approx(450.0, rel=0.03)
    assert fit.dead_time_s == pytest.approx(42.0, abs=3.0)
    assert fit.gain_se < 0.01 and fit.tau_se < 20


def test_a_response_that_barely_started_is_rejected_with_the_reason():
    step = StepInput(10.0, 5.0)
    t = np.arange(0, 120, 1.0)
    y = step_response(t, step, 0.8, 2000.0, 30.0) + np.random.default_rng(1).normal(0, 0.01, t.size)
    fit = fit_step(t, y, step, noise_c=0.01)
    assert not fit.ok
    assert any("undetermined" in p or "bound" in p or "ten times" in p for p in fit.problems)


def test_a_patch_that_does_not_follow_is_rejected():
    step = StepInput(10.0, 5.0)
    t = np.arange(0, 1500, 1.0)
    y = -step_response(t, step, 0.5, 300.0, 20.0)  # it cools when the Peltier heats: wrong sensor or valve
    fit = fit_step(t, y, step, noise_c=0.01)
    assert not fit.ok and any("not positive" in p or "bound" in p for p in fit.problems)


def test_three_points_of_a_first_order_response_give_its_asymptote_and_tau():
    est = three_point(*(5.0 * (1 - np.exp(-s / 300.0)) for s in (100.0, 200.0, 300.0)), 100.0)
    assert est is not None
    assert est.final == pytest.approx(5.0, rel=1e-9) and est.tau_s == pytest.approx(300.0, rel=1e-9)
    assert three_point(1.0, 2.0, 3.5, 10.0) is None  # accelerating: not a settling response


def test_the_early_stop_waits_for_two_time_constants_and_agreeing_estimates():
    step = StepInput(0.0, 7.0)
    t = np.arange(0, 3000, 1.0)
    y = step_response(t, step, 0.9, 400.0, 35.0) + np.random.default_rng(2).normal(0, 0.003, t.size)
    watch = StepWatch(0.0, 0.0, 0.003)
    stopped = None
    for now in np.arange(10.0, 3000.0, 10.0):
        watch.update(t[t <= now], y[t <= now], float(now))
        if watch.settled:
            stopped = float(now)
            break
    assert stopped is not None
    assert 2.0 * 400 <= stopped - 35 <= 2.5 * 400
    assert watch.estimates[-1].final == pytest.approx(0.9 * 7.0, rel=0.02)
