"""The durable event store: every event in a SQLite database under its sequence number.

The database runs in WAL mode, and each event is committed on its own. How durable a
commit is follows SQLite's ``synchronous`` level:

- ``normal`` (the default): a commit survives a crash of the daemon (SIGKILL included).
  A power loss may lose the last commits, never the database.
- ``full``: a commit survives a power loss too. It costs an fsync per event, about
  0.15 ms here against 0.015 ms.
- ``off``: no fsync at all (tests, RAM disks).

A :class:`DurableSink` is a sink that owns such a store. The session resumes numbering
after the store's last event, so numbers are never reused across restarts. The daemon
streams an event to other processes only once it is stored, and a subscriber that
reconnects with ``since`` is served from the store.
"""

from __future__ import annotations

import json
import logging
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any, Callable

from .bus import Delivered, Event, EventFilter, EventsLost, event_from_dict, event_line
from .interfaces import Sink

log = logging.getLogger("skinframe.store")

SYNC_LEVELS = ("off", "normal", "full")
CHUNK = 25
_SCHEMA = """
CREATE TABLE IF NOT EXISTS events (
    seq INTEGER PRIMARY KEY,
    t REAL NOT NULL,
    kind TEXT NOT NULL,
    patch TEXT,
    loop TEXT,
    phase TEXT,
    label TEXT,
    stored_at REAL NOT NULL,
    body BLOB NOT NULL
);
-- No index on stored_at: it cost a third of every insert, and events are stored in seq
-- order, so pruning by age walks the oldest rows by seq instead.
DROP INDEX IF EXISTS events_stored_at;
"""


class EventStore:
    """Events in one SQLite file. Thread-safe (one connection, one lock)."""

    def __init__(self, path: str | Path, synchronous: str = "normal", *, readonly: bool = False) -> None:
        if synchronous not in SYNC_LEVELS:
            raise ValueError(f"synchronous must be one of {', '.join(SYNC_LEVELS)} (got {synchronous!r})")
        self.path = Path(path)
        self._lock = threading.Lock()
        if readonly:
            if not self.path.is_file():
                raise FileNotFoundError(f"no event store at {self.path}")
            self._db = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True, isolation_level=None,
                                       check_same_thread=False)
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(str(self.path), isolation_level=None, check_same_thread=False)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute(f"PRAGMA synchronous={synchronous.upper()}")
            self._db.executescript(_SCHEMA)
        self._db.execute("PRAGMA busy_timeout=5000")

    def append(self, events: list[Event], lines: list[bytes] | None = None) -> None:
        """Store numbered events in one transaction (committed before this returns);
        ``lines`` are their :func:`~skinframe.bus.event_line` if already made."""
        now = time.time()
        lines = lines if lines is not None else [event_line(e) for e in events]
        rows = [(e.seq, e.t, e.kind, getattr(e, "patch", None), getattr(e, "loop", None), getattr(e, "phase", None),
                 getattr(e, "label", None), now, line) for e, line in zip(events, lines)]
        with self._lock:
            self._db.execute("BEGIN")
            try:
                self._db.executemany("INSERT INTO events VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)", rows)
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

    def last_seq(self) -> int:
        """The highest sequence number stored (0 if none)."""
        with self._lock:
            (seq,) = self._db.execute("SELECT COALESCE(MAX(seq), 0) FROM events").fetchone()
        return int(seq)

    def count(self) -> int:
        with self._lock:
            (n,) = self._db.execute("SELECT COUNT(*) FROM events").fetchone()
        return int(n)

    def query(self, since: int = 0, flt: EventFilter | None = None, limit: int = 10000) -> list[Delivered]:
        """Stored events after ``since`` matching ``flt``, in order, at most ``limit`` of them
        (read on from the last one's ``seq`` for more)."""
        out: list[Delivered] = []
        after = since
        while len(out) < limit:
            with self._lock:
                rows = self._db.execute("SELECT seq, body FROM events WHERE seq > ? ORDER BY seq LIMIT ?",
                                        (after, 2000)).fetchall()
            if not rows:
                break
            for seq, body in rows:
                after = seq
                event = event_from_dict(json.loads(body))
                if flt is None or flt.matches(event):  # type: ignore[arg-type]
                    out.append(event)
                    if len(out) >= limit:
                        break
        return out

    def prune(self, max_age_s: float | None = None, max_events: int | None = None) -> int:
        """Delete events older than ``max_age_s`` (wall clock) and beyond the newest
        ``max_events``; returns how many were deleted. The last event is always kept, so
        numbering resumes after it."""
        deleted = 0
        with self._lock:
            (last,) = self._db.execute("SELECT COALESCE(MAX(seq), 0) FROM events").fetchone()
            if max_age_s is not None:
                # The first event young enough, walking from the oldest (rows are stored in seq
                # order, so this reads only what is deleted); everything before it goes.
                young = self._db.execute("SELECT seq FROM events WHERE stored_at >= ? ORDER BY seq LIMIT 1",
                                         (time.time() - max_age_s,)).fetchone()
                keep_from = min(young[0], last) if young else last
                deleted += self._db.execute("DELETE FROM events WHERE seq < ?", (keep_from,)).rowcount
            if max_events is not None:
                deleted += self._db.execute("DELETE FROM events WHERE seq <= ? AND seq < ?",
                                            (last - max(max_events, 1), last)).rowcount
        return deleted

    def integrity(self) -> str:
        """``PRAGMA integrity_check``: ``'ok'`` for a sound database."""
        with self._lock:
            return str(self._db.execute("PRAGMA integrity_check").fetchone()[0])

    def close(self) -> None:
        with self._lock:
            self._db.close()


Stored = list[tuple[Delivered, bytes]]
"""Events as stored, each with its JSON line (an :class:`EventsLost` notice too)."""


class DurableSink(Sink):
    """A sink that keeps every event under its number in :attr:`store`.

    Listeners added with :meth:`add_listener` are called with each batch once it is
    stored (from the sink's thread): this is how the daemon streams only what is durable.
    """

    store: EventStore

    def __init__(self, context: Any) -> None:
        super().__init__(context)
        self._listeners: list[Callable[[Stored], None]] = []

    def add_listener(self, listener: Callable[[Stored], None]) -> None:
        self._listeners.append(listener)

    def remove_listener(self, listener: Callable[[Stored], None]) -> None:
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
        stored = [(e, event_line(e)) for e in events]
        real = [(e, line) for e, line in stored if not isinstance(e, EventsLost)]
        for e, _ in stored:
            if isinstance(e, EventsLost):
                log.error("event store %s missed events %d..%d (its queue was full)", self.store.path,
                          e.first_seq, e.last_seq)
        if real:
            self.store.append([e for e, _ in real], [line for _, line in real])  # type: ignore[misc]
        for listener in list(self._listeners):
            try:
                listener(stored)
            except Exception:
                log.exception("store listener failed on events %s..", getattr(events[0], "seq", "?"))
