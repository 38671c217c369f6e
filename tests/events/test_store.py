"""The durable event store: order, filters, retention, numbering across runs, offline queries."""

from __future__ import annotations

import dataclasses
import json
import time

import pytest

from skinframe.cli.main import main
from skinframe.config.reader import parse_layout
from skinframe.engine.skin import Skin
from skinframe.events.bus import ContactEvent, EventFilter, FaultEvent
from skinframe.events.store import EventStore
from tests.helpers.daemons import burst_layout


def numbered(events):
    return [dataclasses.replace(e, seq=i + 1) for i, e in enumerate(events)]


def sample_events():
    return numbered([ContactEvent("arm.a", "start", 1.0, 0.5, label="grasp"),
                     FaultEvent(2.0, "safety", "stale", "arm", ("arm.a", "arm.b"), True),
                     ContactEvent("leg.b", "start", 3.0, 2.5),
                     ContactEvent("arm.a", "end", 4.0, 0.5, 3.5, 1.0, 0.8, 2.4, "grasp", 0.9)])


def test_events_come_back_in_order_whole_and_filtered(tmp_path):
    store = EventStore(tmp_path / "e.db")
    events = sample_events()
    store.append(events[:2])
    store.append(events[2:])
    assert store.last_seq() == 4 and store.count() == 4
    assert store.query() == events  # every field, faults' patches included
    assert [e.seq for e in store.query(since=2)] == [3, 4]
    assert [e.seq for e in store.query(flt=EventFilter("arm.*"))] == [1, 2, 4]  # the fault names arm.a
    assert [e.seq for e in store.query(flt=EventFilter(phases=frozenset({"end"})))] == [2, 4]  # faults too
    assert [e.seq for e in store.query(flt=EventFilter(kinds=frozenset({"contact"})), limit=2)] == [1, 3]
    from skinframe.events.wire import event_line  # what a catching-up subscriber is sent: the lines as stored
    assert store.lines(since=1, limit=2) == [(2, event_line(events[1])), (3, event_line(events[2]))]
    assert store.lines(flt=EventFilter("leg.*")) == [(3, event_line(events[2]))]
    assert store.integrity() == "ok"
    store.close()


def test_retention_by_count_and_age_keeps_the_newest_and_always_the_last(tmp_path):
    store = EventStore(tmp_path / "e.db")
    store.append(numbered([ContactEvent("p", "start", float(i), 0.0) for i in range(10)]))
    assert store.prune(max_events=3) == 7 and [e.seq for e in store.query()] == [8, 9, 10]
    time.sleep(0.05)
    assert store.prune(max_age_s=0.01) == 2 and [e.seq for e in store.query()] == [10]
    assert store.last_seq() == 10  # numbering resumes after it
    young = [dataclasses.replace(ContactEvent("p", "start", 0.0, 0.0), seq=11 + i) for i in range(3)]
    time.sleep(0.3)
    store.append(young)  # stored 0.3 s after #10
    assert store.prune(max_age_s=0.2) == 1 and [e.seq for e in store.query()] == [11, 12, 13]


def test_a_sync_level_that_does_not_exist_is_refused(tmp_path):
    with pytest.raises(ValueError, match="synchronous must be one of off, normal, full"):
        EventStore(tmp_path / "e.db", "sometimes")


def test_numbering_goes_on_after_a_restart(tmp_path):
    db = tmp_path / "events.db"
    layout = parse_layout(burst_layout(db, per_tick=3, total=9))
    for _ in range(2):
        Skin(layout).run(1.0)
    store = EventStore(db, readonly=True)
    assert [e.seq for e in store.query()] == list(range(1, 19))


def test_skinframe_events_reads_a_store_offline(tmp_path, capsys):
    store = EventStore(tmp_path / "e.db")
    store.append(sample_events())
    store.close()
    assert main(["events", "--db", str(tmp_path / "e.db"), "--patch", "arm.*", "--kind", "contact"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [(d["seq"], d["phase"]) for d in lines] == [(1, "start"), (4, "end")]
    assert main(["events", "--db", str(tmp_path / "e.db"), "--since", "1", "--text"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "#2 [2.0 s] fault loop arm: stale (safety) LATCHED" and out[1].startswith("#3 [3.0 s] contact")
    assert main(["events", "--db", str(tmp_path / "missing.db")]) == 1
    assert "no event store at" in capsys.readouterr().err


def test_a_store_of_the_first_layout_moves_over_and_sql_readers_keep_their_columns(tmp_path):
    import sqlite3
    path = tmp_path / "old.db"
    db = sqlite3.connect(path)  # the layout before this one: a column per field beside the line
    db.execute("CREATE TABLE events (seq INTEGER PRIMARY KEY, t REAL NOT NULL, kind TEXT NOT NULL, patch TEXT, "
               "loop TEXT, phase TEXT, label TEXT, stored_at REAL NOT NULL, body BLOB NOT NULL)")
    from skinframe.events.wire import event_line
    for e in sample_events():
        db.execute("INSERT INTO events VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                   (e.seq, e.t, e.kind, getattr(e, "patch", None), getattr(e, "loop", None),
                    getattr(e, "phase", None), getattr(e, "label", None), time.time(), event_line(e)))
    db.commit()
    db.close()
    assert EventStore(path, readonly=True).query() == sample_events()  # read as it is, offline
    store = EventStore(path)
    assert store.query() == sample_events() and store.last_seq() == 4
    store.append(numbered([ContactEvent("p", "start", 0.0, 0.0)] * 5)[4:])
    assert [e.seq for e in store.query()] == [1, 2, 3, 4, 5] and store.integrity() == "ok"
    store.close()
    rows = sqlite3.connect(path).execute("SELECT seq, kind, patch, loop, phase, label FROM events").fetchall()
    assert rows == [(1, "contact", "arm.a", None, "start", "grasp"), (2, "fault", None, "arm", None, None),
                    (3, "contact", "leg.b", None, "start", "touch"), (4, "contact", "arm.a", None, "end", "grasp"),
                    (5, "contact", "p", None, "start", "touch")]


def test_a_burst_bigger_than_one_insert_is_stored_whole_or_not_at_all(tmp_path, monkeypatch):
    from skinframe.events import store as store_module
    monkeypatch.setattr(store_module, "ROWS_PER_INSERT", 7)
    store = EventStore(tmp_path / "e.db")
    store.append(numbered([ContactEvent("p", "start", float(i), 0.0) for i in range(30)]))
    assert [e.seq for e in store.query()] == list(range(1, 31))
    clash = [dataclasses.replace(ContactEvent("p", "start", 0.0, 0.0), seq=31 + i) for i in range(20)] + \
        [dataclasses.replace(ContactEvent("p", "start", 0.0, 0.0), seq=5)]  # #5 is there: the whole burst fails
    with pytest.raises(Exception, match="UNIQUE"):
        store.append(clash)
    assert store.last_seq() == 30 and store.count() == 30


def test_a_sink_handed_over_to_a_driver_gets_what_the_driver_left_when_the_skin_closes(tmp_path):
    layout = parse_layout(burst_layout(tmp_path / "e.db", per_tick=7, total=70))
    skin = Skin(layout)
    with pytest.raises(ValueError, match="no sink named nope"):
        skin.open(driven_sinks=["nope"])
    skin.close()  # it holds the store (one writer at a time)
    skin = Skin(layout)
    skin.open(driven_sinks=["store"])
    skin.scheduler().run(1.0)
    assert skin.driven["store"].deliver_pending() > 0  # a driver's delivery, on its own schedule
    skin.scheduler().run(1.0)
    skin.close()  # nobody drove the rest: the skin stores it on its way out
    store = EventStore(tmp_path / "e.db", readonly=True)
    assert [e.seq for e in store.query()] == list(range(1, 71))


def test_a_second_writer_of_a_store_is_refused_with_the_first_ones_pid(tmp_path):
    import os
    import subprocess
    import sys

    from skinframe.errors import AlreadyRunning
    db = tmp_path / "events.db"
    first = EventStore(db)
    try:
        with pytest.raises(AlreadyRunning, match=rf"event store {db} is written by another process already "
                                                 rf"\(pid {os.getpid()}"):
            EventStore(db)
        # a --speed max run of a layout with that store, while the daemon writes it
        layout = tmp_path / "layout.yaml"
        layout.write_text(burst_layout(db, per_tick=1, total=3))
        run = subprocess.run([sys.executable, "-m", "skinframe.cli", "run", str(layout), "--speed", "max",
                              "--duration", "1"], capture_output=True, text=True, timeout=60)
        assert run.returncode == 1 and "is written by another process already" in run.stderr
        reader = EventStore(db, readonly=True)  # readers are welcome
        assert reader.query() == []  # the refused run wrote nothing
        reader.close()
    finally:
        first.close()
    EventStore(db).close()  # free again once the first one closed
