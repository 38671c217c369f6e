"""Valve duty to on/off timing."""

from __future__ import annotations

import numpy as np
import pytest

from skinframe.engine.valves import ValveModulator


def test_valve_duty_becomes_on_off_timing():
    mod = ValveModulator(np.array([0, 3]), period_s=10.0)
    masks = [mod.mask(np.array([0.3, 1.0]), k * 0.1) for k in range(1000)]
    open0 = np.mean([m & 1 for m in masks])
    assert open0 == pytest.approx(0.3, abs=0.01)
    assert all(m & 0b1000 for m in masks)  # duty 1: always open, no switching
    assert mod.mask(np.array([0.0, 0.0]), 3.0) == 0
    wide = ValveModulator(np.array([5, 70, 500]))
    assert wide.mask(np.ones(3), 0.0) == (1 << 5) | (1 << 70) | (1 << 500)
