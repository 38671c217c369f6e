"""The durable event store: every event in a SQLite database under its sequence number.

The database runs in WAL mode. Events are committed in chunks of up to :data:`CHUNK` (a
burst's first events are streamed while the rest is written). How durable a commit is
follows SQLite's ``synchronous`` level:

- ``normal`` (the default): a commit survives a crash of the daemon (SIGKILL included).
  A power loss may lose the last commits, never the database.
- ``full``: a commit survives a power loss too. It costs an fsync per commit.
- ``off``: no fsync at all (tests, RAM disks).

A :class:`~skinframe.plugin.durable.DurableSink` is a sink that owns such a store. The skin resumes numbering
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
from typing import Any

from skinframe.errors import SkinframeError
from skinframe.locks import FileLock

from .bus import Delivered, Event, EventFilter
from .wire import event_from_dict, event_line

log = logging.getLogger("skinframe.events.store")

SYNC_LEVELS = ("off", "normal", "full")
CHUNK = 50
ROWS_PER_INSERT = 100  # 300 parameters: within every SQLite's limit (999 before 3.32)
TABLE = "event_log"
# The table holds only what the daemon needs: the number, when it was stored and the JSON
# line (the columns the first layout kept beside the line cost a third of every insert).
# The view ``events`` gives SQL readers the same columns as that first layout did.
_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS {TABLE} (
    seq INTEGER PRIMARY KEY,
    stored_at REAL NOT NULL,
    body BLOB NOT NULL
);
"""
_VIEW = f"""
CREATE VIEW IF NOT EXISTS events AS SELECT seq,
    json_extract(body, '$.t') AS t, json_extract(body, '$.kind') AS kind,
    json_extract(body, '$.patch') AS patch, json_extract(body, '$.loop') AS loop,
    json_extract(body, '$.phase') AS phase, json_extract(body, '$.label') AS label,
    stored_at, body FROM {TABLE};
"""
_LEGACY = "events"  # the first layout: a table with a column per field beside the line


class EventStore:
    """Events in one SQLite file. Thread-safe (one connection, one lock)."""

    def __init__(self, path: str | Path, synchronous: str = "normal", *, readonly: bool = False) -> None:
        if synchronous not in SYNC_LEVELS:
            raise ValueError(f"synchronous must be one of {', '.join(SYNC_LEVELS)} (got {synchronous!r})")
        self.path = Path(path)
        self._lock = threading.Lock()
        self._writer_lock: FileLock | None = None
        if readonly:
            if not self.path.is_file():
                raise FileNotFoundError(f"no event store at {self.path}")
            self._db = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True, isolation_level=None,
                                       check_same_thread=False)
            try:
                known = [name for name in (TABLE, _LEGACY) if self._has_table(name)]
            except sqlite3.DatabaseError as exc:
                self._db.close()
                raise SkinframeError(f"{self.path} is not an event store: {exc}") from None
            if not known:
                self._db.close()
                raise SkinframeError(f"{self.path} is not an event store (an SQLite file without skinframe's "
                                     "events)")
            self._table = known[0]
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # one writer per store, whoever it is (a daemon, a --speed max run of the same layout)
            self._writer_lock = FileLock(self.path.with_name(self.path.name + ".lock"), f"event store {self.path}",
                                         taken="is written by another process already")
            self._writer_lock.acquire()
            try:
                self._db = sqlite3.connect(str(self.path), isolation_level=None, check_same_thread=False)
                self._db.execute("PRAGMA busy_timeout=5000")
                self._db.execute("PRAGMA journal_mode=WAL")
                self._db.execute(f"PRAGMA synchronous={synchronous.upper()}")
                self._migrate_and_create()
            except BaseException:
                self._writer_lock.release()
                raise
            self._table = TABLE
        self._db.execute("PRAGMA busy_timeout=5000")
        self._insert: dict[int, str] = {}
        # Queries (a subscriber catching up) read on a connection of their own: in WAL mode
        # they then never hold up the writer, and the writer never them.
        self._read_lock = threading.Lock()
        self._reader = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True, isolation_level=None,
                                       check_same_thread=False)
        self._reader.execute("PRAGMA busy_timeout=5000")

    def _has_table(self, name: str) -> bool:
        return self._db.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?",
                                (name,)).fetchone() is not None

    def _migrate_and_create(self) -> None:
        self._db.execute("BEGIN IMMEDIATE")
        try:
            self._db.execute(_SCHEMA)
            if self._has_table(_LEGACY):  # a store of the first layout: its events move over
                moved = self._db.execute(f"INSERT INTO {TABLE} SELECT seq, stored_at, body FROM {_LEGACY}").rowcount
                self._db.execute(f"DROP TABLE {_LEGACY}")
                log.info("event store %s: %d events moved to its current layout", self.path, moved)
            try:
                self._db.execute(_VIEW)
            except sqlite3.OperationalError as exc:  # an SQLite built without its JSON functions
                log.warning("event store %s: no 'events' view for SQL readers (%s)", self.path, exc)
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        self._db.execute("COMMIT")

    def append(self, events: list[Event], lines: list[bytes] | None = None) -> None:
        """Store numbered events in one transaction (committed before this returns);
        ``lines`` are their :func:`~skinframe.events.bus.event_line` if already made."""
        lines = lines if lines is not None else [event_line(e) for e in events]
        now = time.time()
        values: list[Any] = []
        for event, line in zip(events, lines):
            values += (event.seq, now, line)
        # One statement per ROWS_PER_INSERT events, not one per event: SQLite takes many rows
        # in one step, and Python's module lets other threads run once per step.
        statements = [(self._insert_sql(min(ROWS_PER_INSERT, len(events) - i)), values[3 * i:3 * (i + ROWS_PER_INSERT)])
                      for i in range(0, len(events), ROWS_PER_INSERT)]
        with self._lock:
            if len(statements) == 1:
                self._db.execute(*statements[0])  # a transaction of its own
                return
            self._db.execute("BEGIN")
            try:
                for sql, chunk in statements:
                    self._db.execute(sql, chunk)
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

    def _insert_sql(self, rows: int) -> str:
        sql = self._insert.get(rows)
        if sql is None:
            sql = self._insert[rows] = f"INSERT INTO {TABLE} VALUES " + ",".join(["(?, ?, ?)"] * rows)
        return sql

    def last_seq(self) -> int:
        """The highest sequence number stored (0 if none)."""
        with self._lock:
            (seq,) = self._db.execute(f"SELECT COALESCE(MAX(seq), 0) FROM {self._table}").fetchone()
        return int(seq)

    def seq_before(self, wall_t: float) -> int:
        """The number of the last event stored before Unix time ``wall_t`` (0 if none)."""
        with self._read_lock:
            (seq,) = self._reader.execute(f"SELECT COALESCE(MAX(seq), 0) FROM {self._table} WHERE stored_at < ?",
                                          (wall_t,)).fetchone()
        return int(seq)

    def count(self) -> int:
        with self._lock:
            (n,) = self._db.execute(f"SELECT COUNT(*) FROM {self._table}").fetchone()
        return int(n)

    def query(self, since: int = 0, flt: EventFilter | None = None, limit: int = 10000) -> list[Delivered]:
        """Stored events after ``since`` matching ``flt``, in order, at most ``limit`` of them
        (read on from the last one's ``seq`` for more)."""
        return [event for event, _ in self._matching(since, flt, limit, decode=True)]

    def lines(self, since: int = 0, flt: EventFilter | None = None, limit: int = 10000) -> list[tuple[int, bytes]]:
        """As :meth:`query`, the events' numbers and JSON lines as stored (decoded only when
        ``flt`` has to look at them). Reads do not wait for the writer (WAL)."""
        return [(seq, line) for seq, line in self._matching(since, flt, limit, decode=False)]

    def _matching(self, since: int, flt: EventFilter | None, limit: int, decode: bool) -> list[tuple[Any, bytes]]:
        flt = None if flt is None or flt.everything else flt
        out: list[tuple[Any, bytes]] = []
        after = since
        while len(out) < limit:
            with self._read_lock:
                rows = self._reader.execute(f"SELECT seq, body FROM {self._table} WHERE seq > ? ORDER BY seq LIMIT ?",
                                            (after, min(2000, limit - len(out)) if flt is None else 2000)).fetchall()
            if not rows:
                break
            for seq, body in rows:
                after = seq
                if flt is None and not decode:
                    out.append((seq, body))
                    continue
                event = event_from_dict(json.loads(body))
                if flt is None or flt.matches(event):  # type: ignore[arg-type]
                    out.append((event if decode else seq, body))
                    if len(out) >= limit:
                        break
        return out

    def prune(self, max_age_s: float | None = None, max_events: int | None = None) -> int:
        """Delete events older than ``max_age_s`` (wall clock) and beyond the newest
        ``max_events``; returns how many were deleted. The last event is always kept, so
        numbering resumes after it."""
        deleted = 0
        with self._lock:
            (last,) = self._db.execute(f"SELECT COALESCE(MAX(seq), 0) FROM {self._table}").fetchone()
            if max_age_s is not None:
                # The first event young enough, walking from the oldest (rows are stored in seq
                # order, so this reads only what is deleted); everything before it goes.
                young = self._db.execute(f"SELECT seq FROM {self._table} WHERE stored_at >= ? ORDER BY seq LIMIT 1",
                                         (time.time() - max_age_s,)).fetchone()
                keep_from = min(young[0], last) if young else last
                deleted += self._db.execute(f"DELETE FROM {self._table} WHERE seq < ?", (keep_from,)).rowcount
            if max_events is not None:
                deleted += self._db.execute(f"DELETE FROM {self._table} WHERE seq <= ? AND seq < ?",
                                            (last - max(max_events, 1), last)).rowcount
        return deleted

    def integrity(self) -> str:
        """``PRAGMA integrity_check``: ``'ok'`` for a sound database."""
        with self._lock:
            return str(self._db.execute("PRAGMA integrity_check").fetchone()[0])

    def close(self) -> None:
        with self._read_lock:
            self._reader.close()
        with self._lock:
            self._db.close()
        if self._writer_lock is not None:
            self._writer_lock.release()


Stored = list[tuple[Delivered, bytes]]
"""Events as stored, each with its JSON line (an :class:`EventsLost` notice too)."""
