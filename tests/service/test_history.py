"""The recent past the dashboard and the metrics read: one row a second, a ring of a window."""

from __future__ import annotations

import math

import numpy as np
import pytest

from skinframe.config.reader import parse_layout
from skinframe.engine.skin import Skin
from skinframe.service.history import SkinHistory
from tests.helpers.common import ONE_PATCH

TWO_BRANCHES = ONE_PATCH.replace("""    patches:
      - name: arm.front
        valve: 0
        sensors: {pipe: board1/ch1, surface: board1/ch2}
        target_c: 30
""", """    branches:
      - name: upper
        valve: 0
        patches:
          - {name: arm.front, sensors: {pipe: board1/ch1, surface: board1/ch2}, target_c: 30}
          - {name: arm.back, sensors: {pipe: board1/ch3}, target_c: 28}
      - name: lower
        valve: 1
        patches:
          - {name: arm.low, sensors: {pipe: board1/ch4}, target_c: 29}
""")


def sampled_run(seconds: float, **options) -> tuple[Skin, SkinHistory]:
    skin = Skin(parse_layout(TWO_BRANCHES))
    history = SkinHistory(skin, **options)
    skin.run(seconds, on_tick=lambda info: history.sample(info.t))
    return skin, history


def test_a_row_a_step_of_run_time_whatever_the_tick():
    skin, history = sampled_run(30.0)
    assert history.count == 31  # t = 0, 1, ..., 30 s (ticks of 0.1 s)
    last, rows = history.rows_since(-1)
    assert last == 30
    arm = rows["arm"]
    hist = history.loops[0]
    assert arm.shape == (31, len(hist.columns))
    assert np.allclose(arm[:, hist.columns.index("t_s")], np.arange(31.0))
    assert hist.columns[:6] == ("t_s", "wall_t", "peltier_c", "tank_c", "peltier_setpoint_c", "pump_duty_pct")
    assert "upper.valve_duty" in hist.columns and "arm.low.contact" in hist.columns


def test_the_last_row_is_what_the_skin_reports():
    skin, history = sampled_run(12.0)
    rows, flags = history.latest()
    status = skin.status()["loops"]["arm"]
    hist = history.loops[0]
    row = rows["arm"]
    for name, patch in status["patches"].items():
        k = hist.patches.index(name)
        assert row[hist.column("controlled_c")][k] == patch["controlled_c"]
        assert row[hist.column("target_c")][k] == patch["target_c"]
        assert row[hist.column("heat_flow_w")][k] == patch["heat_flow_w"] or math.isnan(patch["heat_flow_w"])
    assert row[hist.columns.index("tank_c")] == status["tank_c"]
    assert row[hist.columns.index("pump_duty_pct")] == status["pump_duty_pct"]
    assert flags["arm"].tripped is None and flags["arm"].paused is False and flags["arm"].trips == 0


def test_the_ring_keeps_the_window_and_rows_since_skips_what_was_seen():
    _, history = sampled_run(25.0, window_s=10.0, step_s=1.0)
    assert history.count == 26
    last, rows = history.rows_since(-1)  # only the window is left: rows 16..25
    t = rows["arm"][:, 0]
    assert last == 25 and np.allclose(t, np.arange(16.0, 26.0))
    last, rows = history.rows_since(22)
    assert np.allclose(rows["arm"][:, 0], [23.0, 24.0, 25.0])
    last, rows = history.rows_since(25)
    assert rows["arm"].shape[0] == 0 and last == 25


def test_a_trip_and_a_pause_show_in_the_flags():
    skin = Skin(parse_layout(TWO_BRANCHES))
    history = SkinHistory(skin)

    def on_tick(info):
        if info.index == 10:
            skin.trip_all(info.t, "test", "tripped by the test")
        if info.index == 30:
            skin.reset("arm")
            skin.pause("arm")
        history.sample(info.t)
    skin.run(5.0, on_tick=on_tick)
    _, flags = history.latest()
    assert flags["arm"].paused is True and flags["arm"].tripped is None and flags["arm"].trips == 1


def test_a_step_or_window_that_cannot_be_is_refused():
    skin = Skin(parse_layout(TWO_BRANCHES))
    with pytest.raises(ValueError, match="step_s must be > 0"):
        SkinHistory(skin, step_s=0)
    with pytest.raises(ValueError, match="window_s >= step_s"):
        SkinHistory(skin, window_s=0.5, step_s=1.0)
