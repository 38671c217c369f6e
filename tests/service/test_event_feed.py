"""The endpoint's event feed without a store: what a replay tells a client."""

from __future__ import annotations

import asyncio
import json
import math

from skinframe.config.reader import parse_layout
from skinframe.engine.skin import Skin
from skinframe.service.endpoint import EventFeed, _filter
from tests.helpers.common import ONE_PATCH


def test_a_restarted_daemon_tells_a_client_the_last_runs_events_are_lost_before_its_own_first():
    """A daemon numbering after its last run (no store) holds none of that run's events; a
    client asking from 0 before the new run has published anything hears that they are lost,
    rather than nothing (it used to, only once the ring held an event)."""
    skin = Skin(parse_layout(ONE_PATCH))
    skin.bus.number_from(21, math.inf, None)
    loop = asyncio.new_event_loop()
    try:
        feed = EventFeed(skin, loop)
        (notice,) = feed.replay(0, _filter({}))
        assert notice.lost and notice.seq == 20
        assert json.loads(notice.line) == {"kind": "lost", "count": 20, "first_seq": 1, "last_seq": 20}
        assert feed.replay(20, _filter({})) == []  # from the last run's end: nothing is missing
        feed.close()
    finally:
        loop.close()
        skin.close()
