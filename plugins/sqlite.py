"""The ``sqlite`` sink: the durable event store (see :mod:`skinframe.events.store`).

``{kind: sqlite, path: events.db}`` keeps every event under its sequence number. The
daemon resumes numbering after the last stored event, serves reconnecting subscribers from
it, and streams only what is stored. Retention by age (``max_age_s``) and count
(``max_events``) runs every ``prune_every_s``.
"""

from __future__ import annotations

import time
from typing import Any

from skinframe import hookimpl
from skinframe.events.store import SYNC_LEVELS, EventStore
from skinframe.plugin.durable import DurableSink
from skinframe.plugin.interfaces import SinkContext
from skinframe.plugin.registry import KindRegistry
from skinframe.plugin.schema import Field

SCHEMA = {
    "path": Field(str, doc="the database file (relative to the layout)"),
    "synchronous": Field(str, "normal", choices=SYNC_LEVELS,
                         doc="normal: survives a daemon crash; full: a power loss too (an fsync per event); off"),
    "max_age_s": Field(float, None, min=1, nullable=True, doc="delete events stored longer ago than this"),
    "max_events": Field(int, None, min=1, nullable=True, doc="keep at most this many events"),
    "prune_every_s": Field(float, 60.0, min=0.1, max=86400, doc="how often retention runs"),
}


class SqliteSink(DurableSink):
    """Stores every event in a SQLite database (WAL), under its sequence number."""

    def __init__(self, context: SinkContext) -> None:
        super().__init__(context)
        o = context.options
        self.store = EventStore(context.path(), o["synchronous"])
        self._next_prune = time.monotonic()
        self._prune()

    def handle_batch(self, events: list[Any]) -> None:
        super().handle_batch(events)
        if time.monotonic() >= self._next_prune:
            self._prune()

    def _prune(self) -> None:
        o = self.context.options
        if o["max_age_s"] is not None or o["max_events"] is not None:
            self.store.prune(o["max_age_s"], o["max_events"])
        self._next_prune = time.monotonic() + o["prune_every_s"]

    def close(self) -> None:
        self.store.close()


@hookimpl
def skinframe_register_kinds(registry: KindRegistry) -> None:
    registry.add_sink("sqlite", SqliteSink, SCHEMA)
