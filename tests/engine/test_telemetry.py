"""Telemetry files."""

from __future__ import annotations

import numpy as np
import pytest

from skinframe.config.reader import parse_layout
from skinframe.engine.skin import Skin
from skinframe.engine.telemetry import TelemetryRecorder
from tests.helpers.common import ONE_PATCH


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
