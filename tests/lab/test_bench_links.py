"""``skinframe bench links`` measures each transport's receive path on a pty it feeds."""

from __future__ import annotations

import pytest

from skinframe.lab.bench.links import KINDS, report_line, run_one
from skinframe_plugins.can.slcan import LineCodec
from skinframe_plugins.serial import lines as wire


def test_the_reports_fed_are_what_each_wire_carries():
    frame = LineCodec().decode(report_line("slcan", 5).rstrip(b"\r"))
    assert frame.arbitration_id == 0x201 and frame.data[0] == 5
    assert wire.parse_board_line(wire.unframe(report_line("serial", 5))) == wire.Channel(5, 0, 25.05)


@pytest.mark.realtime
@pytest.mark.parametrize("kind", KINDS)
def test_each_reader_runs_and_reports_its_cpu(kind):
    result = run_one(kind, rate=200, seconds=0.5)
    assert result["kind"] == kind and 0.0 < result["cpu_s"] < 0.5 * 2  # measured, and a process's CPU at most
