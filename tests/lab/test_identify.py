"""Step-test identification (FOPDT fit)."""

from __future__ import annotations

import numpy as np
import pytest

from skinframe.lab.bench.identify import fit_fopdt, fopdt_response


def test_fopdt_fit_recovers_known_parameters():
    t = np.arange(0, 3000, 1.0)
    y = fopdt_response(t, 22.0, 5.0, 10.0, 0.8, 450.0, 42.0) + np.random.default_rng(0).normal(0, 0.01, t.size)
    fit = fit_fopdt(t, y, 5.0, 10.0)
    assert fit.gain == pytest.approx(0.8, rel=0.01)
    assert fit.tau_s == pytest.approx(450.0, rel=0.03)
    assert fit.dead_time_s == pytest.approx(42.0, abs=3.0)
