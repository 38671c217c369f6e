"""Valve modulation, FOPDT identification, telemetry files."""

from __future__ import annotations

import numpy as np
import pytest

from skinframe.config import parse_layout
from skinframe.identify import fit_fopdt, fopdt_response
from skinframe.session import Skin
from skinframe.telemetry import TelemetryRecorder
from skinframe.valves import ValveModulator

from conftest import ONE_PATCH


def test_valve_duty_becomes_on_off_timing():
    mod = ValveModulator(np.array([0, 3]), period_s=10.0)
    masks = [mod.mask(np.array([0.3, 1.0]), k * 0.1) for k in range(1000)]
    open0 = np.mean([m & 1 for m in masks])
    assert open0 == pytest.approx(0.3, abs=0.01)
    assert all(m & 0b1000 for m in masks)  # duty 1: always open, no switching
    assert mod.mask(np.array([0.0, 0.0]), 3.0) == 0
    wide = ValveModulator(np.array([5, 70, 500]))
    assert wide.mask(np.ones(3), 0.0) == (1 << 5) | (1 << 70) | (1 << 500)


def test_fopdt_fit_recovers_known_parameters():
    t = np.arange(0, 3000, 1.0)
    y = fopdt_response(t, 22.0, 5.0, 10.0, 0.8, 450.0, 42.0) + np.random.default_rng(0).normal(0, 0.01, t.size)
    fit = fit_fopdt(t, y, 5.0, 10.0)
    assert fit.gain == pytest.approx(0.8, rel=0.01)
    assert fit.tau_s == pytest.approx(450.0, rel=0.03)
    assert fit.dead_time_s == pytest.approx(42.0, abs=3.0)


def test_telemetry_loads_in_one_line(tmp_path):
    skin = Skin(parse_layout(ONE_PATCH))
    path = tmp_path / "run.csv"
    summary = skin.run(30.0, recorder=TelemetryRecorder(path, skin.loops))
    data = np.genfromtxt(path, delimiter=",", names=True, deletechars="")
    assert len(data) == summary.ticks == 301
    assert data["t_s"][-1] == pytest.approx(30.0)
    assert data["arm.front.target_c"][0] == 30.0
    assert np.all(data["arm.pump_duty_pct"][:50] == 100.0)  # below target: pump on
    assert data["arm.front.surface_c"][-1] > data["arm.front.surface_c"][0]
