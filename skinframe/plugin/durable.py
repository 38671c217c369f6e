"""The base of sinks that keep every event: a sink owning an :class:`EventStore`.

The skin resumes numbering after the store's last event (:meth:`DurableSink.last_seq`),
and the daemon streams an event to other processes only once such a sink has stored it.
"""

from __future__ import annotations

import logging
from typing import Any, Callable

from skinframe.events.store import CHUNK, EventStore, Stored
from skinframe.events.wire import event_line
from skinframe.records import EventsLost

from .interfaces import Sink

log = logging.getLogger("skinframe.plugin.durable")


class DurableSink(Sink):
    """A sink that keeps every event under its number in :attr:`store`.

    Listeners added with :meth:`add_listener` are called with each chunk once it is
    stored (from the thread that delivers the sink's events): this is how the daemon
    streams only what is durable.
    """

    store: EventStore

    def __init__(self, context: Any) -> None:
        super().__init__(context)
        self._listeners: list[Callable[[Stored], None]] = []

    def last_seq(self) -> int:
        """The highest number in the store (0 when it is empty)."""
        return self.store.last_seq()

    def add_listener(self, listener: Callable[[Stored], None]) -> None:
        """Call ``listener`` with every chunk of events once it is stored."""
        self._listeners.append(listener)

    def remove_listener(self, listener: Callable[[Stored], None]) -> None:
        """Stop calling ``listener`` (a listener never added is ignored)."""
        if listener in self._listeners:
            self._listeners.remove(listener)

    def handle(self, event: Any) -> None:
        self.handle_batch([event])

    def handle_batch(self, events: list[Any]) -> None:
        # A burst is stored and passed on in chunks: the first events of a burst of hundreds
        # reach subscribers while the rest is still being written.
        for start in range(0, len(events), CHUNK):
            self._store_chunk(events[start:start + CHUNK])

    def _store_chunk(self, events: list[Any]) -> None:
        stored = []
        real: list[Any] = []
        lines = []
        for e in events:
            line = event_line(e)
            stored.append((e, line))
            if type(e) is EventsLost:
                log.error("event store %s missed events %d..%d (its queue was full)", self.store.path,
                          e.first_seq, e.last_seq)
            else:
                real.append(e)
                lines.append(line)
        if real:
            self.store.append(real, lines)
        for listener in list(self._listeners):
            try:
                listener(stored)
            except Exception:
                log.exception("store listener failed on events %s..", getattr(events[0], "seq", "?"))
