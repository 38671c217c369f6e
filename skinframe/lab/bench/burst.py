"""The ``event-burst`` observer: a load of contact events for the event benchmark and the
service tests (not physics). Load it from a layout: ``plugins: [skinframe.lab.bench.burst]``.
It notes when each burst event leaves the bus (:data:`PUBLISHED`), so that the benchmark
can time its delivery to other processes."""

from __future__ import annotations

import time

import numpy as np

from skinframe.plugin import (
    ContactEvent,
    Field,
    KindRegistry,
    LoopState,
    Observer,
    ObserverContext,
    ObserverOutput,
    hookimpl,
)


class BurstObserver(Observer):
    """Publishes ``per_tick`` contact events each tick from ``start_s`` on (a load, not physics)."""

    def __init__(self, context: ObserverContext) -> None:
        super().__init__(context)
        self.made = 0

    def update(self, state: LoopState) -> ObserverOutput:
        o = self.context.options
        n = len(self.context.patches)
        events = []
        if state.t >= o["start_s"] and (o["total"] == 0 or self.made < o["total"]):
            count = o["per_tick"] if o["total"] == 0 else min(o["per_tick"], o["total"] - self.made)
            patch = self.context.patches[0].name
            events = [ContactEvent(patch, "start", state.t, state.t, label="burst") for _ in range(count)]
            self.made += count
        return ObserverOutput(np.zeros(n), np.zeros(n, dtype=bool), events)


BURST_SCHEMA = {
    "per_tick": Field(int, 100, min=1, max=100000, doc="events per tick"),
    "start_s": Field(float, 0.0, min=0, doc="run time of the first burst"),
    "total": Field(int, 0, min=0, doc="stop after this many events (0: never)"),
}


PUBLISHED: dict[int, float] = {}
"""Wall clock time at which each burst event left the bus (by sequence number)."""


@hookimpl
def skinframe_register_kinds(registry: KindRegistry) -> None:
    registry.add_observer("event-burst", BurstObserver, BURST_SCHEMA)


@hookimpl
def skinframe_contact(event: ContactEvent) -> None:
    if event.label == "burst":
        PUBLISHED[event.seq] = time.time()
