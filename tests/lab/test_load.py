"""The forearm in real time over each real link, with two busy loops beside it and the host
stopped for 0.3 s now and then: nothing trips, and the link's counts are reported.

CI runs both links at once for 6 s; ``SKINFRAME_LOAD_S=600 pytest -m "" tests/lab/test_load.py`` is
the 10-minute target (``skinframe bench load`` prints the same figures)."""

from __future__ import annotations

import os
import re
from concurrent.futures import ThreadPoolExecutor

import pytest

from skinframe.lab.bench.load import TRANSPORTS, run_transport

SECONDS = float(os.environ.get("SKINFRAME_LOAD_S", "6"))


@pytest.mark.realtime
@pytest.mark.slow
def test_the_forearm_under_load_over_each_real_link_does_not_trip():
    # both links at once, each host with a busy loop beside it: two hosts and two busy loops on two cores
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda t: run_transport(t, SECONDS, busy=1, stall_every_s=2.0), TRANSPORTS))
    for result in results:
        # as text, whole: pytest shortens a list's repr, and a trip's reason is what one needs
        assert result.host_exit == 0, "\n".join([*result.trips, *result.host_summary])
        assert result.stalls >= 2
        assert result.trips == [] and result.watchdog_fired == 0, result.line()
        counts = result.links
        assert {"late writes", "reconnects", "host stalls caught up"} <= counts.keys(), counts
        assert counts["reconnects"] == 0
        # the summary's count is the run's last (the status was polled a little before the end)
        (final,) = [int(m.group(1)) for line in result.host_summary
                    if (m := re.match(r"link of board1: late writes (\d+)", line))]
        assert final >= counts["late writes"]
        assert any(line.startswith("tick time: p50 ") for line in result.host_summary)
