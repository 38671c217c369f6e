"""Link problems: the first of a kind reported at once, the rest counted and reported later,
even when no other problem of the kind follows."""

from __future__ import annotations

import logging

from skinframe_plugins._boards.problems import LinkProblems


def test_held_back_problems_are_reported_once_their_interval_has_passed():
    reports: list[str] = []
    clock = {"t": 0.0}
    problems = LinkProblems(reports.append, lambda: clock["t"], logging.getLogger("test"), every_s=10.0)
    problems.link = "loop://"
    for _ in range(5):
        problems.add("garbled lines", "garbled line 'x' from loop:// (dropped)")
    problems.add("unknown frames", "unknown frame 0x7FF")
    assert reports == ["garbled line 'x' from loop:// (dropped)", "unknown frame 0x7FF"]
    clock["t"] = 9.0
    problems.flush()
    assert len(reports) == 2  # not yet
    clock["t"] = 10.5
    problems.flush()
    assert reports[2:] == ["4 more garbled lines on loop:// in the last 10 s (counted, dropped)"]
    problems.flush()
    assert len(reports) == 3 and problems.counts == {"garbled lines": 5, "unknown frames": 1}
    problems.add("garbled lines", "garbled line 'y' from loop:// (dropped)")  # within 10 s of the flushed report
    clock["t"] = 21.0
    problems.flush()
    assert reports[3:] == ["1 more garbled lines on loop:// in the last 10 s (counted, dropped)"]
