"""``skinframe bench restart``'s run: a daemon killed mid-burst and restarted under a follower
that reconnects by itself."""

from __future__ import annotations

import pytest

from skinframe.lab.bench.restart import run_once


@pytest.mark.realtime
@pytest.mark.faults
@pytest.mark.parametrize("with_store", [True, False])
def test_a_reconnecting_follower_loses_nothing_stored_and_gets_nothing_twice(with_store):
    r = run_once(with_store, 1.5)
    assert r["runs"] == 2 and r["duplicates"] == 0 and r["in_order"]
    if with_store:
        assert r["stored_not_received"] == 0 and r["received"] == r["stored"] > 1000
    else:
        assert r["lost_notices"] > 0  # told, not skipped silently
