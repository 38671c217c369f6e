"""``skinframe bench restart``'s run: a daemon killed mid-burst and restarted under a follower
that reconnects by itself."""

from __future__ import annotations

import pytest

from skinframe.lab.bench.restart import run_once


@pytest.mark.slow  # real time, but its own skin, socket and state: it needs no turn in the real-time group
@pytest.mark.faults
def test_a_reconnecting_follower_loses_nothing_stored_and_gets_nothing_twice():
    # (without a store: tests/service/test_daemon.py, a killed daemon's numbers are never reused)
    r = run_once(True, 1.5)
    assert r["runs"] == 2 and r["duplicates"] == 0 and r["in_order"]
    assert r["stored_not_received"] == 0 and r["received"] == r["stored"] > 1000
