"""The event bus: numbering, filters, bounded queues, slow and raising subscribers."""

from __future__ import annotations

import asyncio
import threading
import time

import pytest

from skinframe.events.bus import ContactEvent, EventBus, EventsLost, FaultEvent
from skinframe.events.wire import event_to_dict
from tests.helpers.common import wait_until


def contact(patch: str, phase: str = "start", label: str = "touch") -> ContactEvent:
    return ContactEvent(patch=patch, phase=phase, t=1.0, onset_s=0.5, label=label)


def drain(sub, n: int, timeout: float = 2.0) -> list:
    got = []
    deadline = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        item = sub.get(timeout=0.05)
        if item is not None:
            got.append(item)
    return got


def test_sequence_numbers_are_monotonic_and_never_reused():
    bus = EventBus(start_seq=41)
    seqs = [bus.publish(contact("a")).seq for _ in range(5)]
    assert seqs == [41, 42, 43, 44, 45] and bus.last_seq == 45


def test_filters_by_patch_glob_phase_label_and_kind():
    bus = EventBus()
    arm_starts = bus.subscribe(patch="arm.*", phase="start")
    grasps = bus.subscribe(label="grasp")
    faults = bus.subscribe(kinds=("fault",), patch="leg.*")
    bus.publish(contact("arm.upper", "start"))
    bus.publish(contact("arm.upper", "end"))
    bus.publish(contact("leg.front", "start", "grasp"))
    bus.publish(FaultEvent(2.0, "safety", "open circuit", "leg", ("leg.front",), True))
    bus.publish(FaultEvent(2.0, "safety", "other loop", "arm", ("arm.upper",), True))
    # phase and label narrow contact events; faults about matching patches still arrive
    assert [e.seq for e in drain(arm_starts, 2)] == [1, 5]
    assert [e.seq for e in drain(grasps, 3)] == [3, 4, 5]
    assert [e.reason for e in drain(faults, 1)] == ["open circuit"]
    assert arm_starts.get(timeout=0.01) is None and faults.get(timeout=0.01) is None
    contacts_only = bus.subscribe(kinds=("contact",))
    bus.publish(FaultEvent(3.0, "safety", "x", "arm", ("arm.upper",), True))
    assert contacts_only.get(timeout=0.01) is None
    with pytest.raises(ValueError, match="phase must be one of"):
        bus.subscribe(phase="middle")


def test_full_queue_loses_the_subscribers_own_events_and_tells_it_how_many():
    bus = EventBus()
    slow = bus.subscribe(maxsize=3)
    fast = bus.subscribe(maxsize=100)
    for _ in range(10):
        bus.publish(contact("a"))
    assert slow.lost == 7 and fast.lost == 0
    got = drain(slow, 3)
    assert [e.seq for e in got] == [1, 2, 3]
    bus.publish(contact("a"))  # room again: the gap is announced where it is
    notice, after = drain(slow, 2)
    assert isinstance(notice, EventsLost) and (notice.count, notice.first_seq, notice.last_seq) == (7, 4, 10)
    assert after.seq == 11
    assert [e.seq for e in drain(fast, 11)] == list(range(1, 12))


def test_a_stalled_callback_never_blocks_publish_and_a_raising_one_keeps_receiving():
    bus = EventBus()
    release = threading.Event()
    stalled_got = []

    def stalled(event):
        release.wait(5)
        stalled_got.append(event)

    raising_got = []

    def raising(event):
        raising_got.append(event)
        raise RuntimeError("subscriber bug")

    stall = bus.subscribe(stalled, maxsize=5)
    bad = bus.subscribe(raising, maxsize=1000)
    done = threading.Event()

    def producer():
        for _ in range(500):
            bus.publish(contact("a"))
        done.set()

    threading.Thread(target=producer).start()
    assert done.wait(2.0)  # publishing finished while one subscriber is stuck
    assert stall.lost >= 490
    for _ in range(200):
        if len(raising_got) == 500:
            break
        time.sleep(0.01)
    assert len(raising_got) == 500 and bad.callback_errors == 500
    release.set()
    stall.close()
    assert any(isinstance(e, EventsLost) for e in stalled_got)


def test_async_iteration():
    bus = EventBus()
    sub = bus.subscribe(patch="arm.*")

    async def consume():
        got = []
        async for event in sub:
            got.append(event.patch)
            if len(got) == 3:
                break
        return got

    async def main():
        task = asyncio.create_task(consume())
        await asyncio.sleep(0.01)
        for name in ("arm.a", "leg.b", "arm.b", "arm.c"):
            await asyncio.to_thread(bus.publish, contact(name))
        return await asyncio.wait_for(task, 2.0)

    assert asyncio.run(main()) == ["arm.a", "arm.b", "arm.c"]


def test_blocking_iteration_ends_when_closed():
    bus = EventBus()
    sub = bus.subscribe()
    bus.publish(contact("a"))
    bus.publish(contact("b"))
    threading.Timer(0.1, sub.close).start()
    assert [e.patch for e in sub] == ["a", "b"]


def test_events_serialise_to_json_ready_dicts():
    import time
    bus = EventBus(run_id="run-1")
    before = time.time()
    d = event_to_dict(bus.publish(FaultEvent(1.5, "safety", "stale", "arm", ("arm.a",), True)))
    wall_t = d.pop("wall_t")
    assert d == {"kind": "fault", "t": 1.5, "source": "safety", "reason": "stale", "loop": "arm",
                 "patches": ["arm.a"], "latched": True, "seq": 1, "run": "run-1"}
    assert before <= wall_t <= time.time()


def test_every_event_says_which_run_made_it_and_when_on_the_wall_clock():
    bus = EventBus()
    a, b = bus.publish_many([FaultEvent(0.0, "x", "a"), ContactEvent("p", "start", 0.0, 0.0)])
    assert a.run == b.run == bus.run_id and len(bus.run_id) >= 15 and a.wall_t > 1.7e9
    assert EventBus().run_id != bus.run_id


def test_the_bus_asks_for_more_numbers_before_it_goes_past_its_limit():
    asked = []

    def reserve(needed: int) -> int:
        asked.append(needed)
        return needed + 10
    bus = EventBus(start_seq=5, limit_seq=6, reserve=reserve)
    assert [e.seq for e in bus.publish_many([FaultEvent(0.0, "x", str(i)) for i in range(3)])] == [5, 6, 7]
    assert asked == [7]
    bus.publish(FaultEvent(0.0, "x", "within"))
    assert asked == [7]


def test_an_event_line_is_exactly_what_json_writes_and_reads_back_as_the_event():
    import json
    import math

    import numpy as np

    from skinframe.events.wire import event_from_dict, event_line
    events = [ContactEvent("arm.front", "start", 1.0, 0.5, seq=3),
              ContactEvent('ärm "x"\n', "end", np.float64(2.5), 0.1, 3.0, math.nan, -math.inf, 1e-300, "grasp",
                           0.123456789, seq=10**12),
              ContactEvent("p", "start", 1, 2, None, math.inf, 0, 5, "touch", 1, seq=1),
              ContactEvent("q", "end", 1.0, 0.5, 2.0, seq=4, run="20261218T100000-ab12", wall_t=1797600000.25),
              ContactEvent("g", "start", 1.0, 0.5, seq=5, link="l_forearm", position_m=(0.1, -0.0, 0.03),
                           normal=(0.0, 0.6, 0.8), area_m2=0.002, body_part="left_arm"),
              ContactEvent("h", "start", 1.0, 0.5, seq=6, link='l "hand"/ö', area_m2=np.float64(1e-4)),
              FaultEvent(1.5, "safety", "stale", "arm", ("arm.a", "arm.b"), True, seq=7),
              EventsLost(3, 10, 12)]
    for event in events:
        expected = json.dumps(event_to_dict(event), separators=(",", ":"), ensure_ascii=False) + "\n"
        assert event_line(event) == expected.encode()
        back = event_from_dict(json.loads(event_line(event)))
        assert type(back) is type(event) and event_line(back) == event_line(event)
        if type(event) is ContactEvent and event.label != "grasp":  # NaN is not equal to itself
            assert back == event
    assert b'"position_m":[0.1,-0.0,0.03]' in event_line(events[4]) and b"link" not in event_line(events[0])


def test_a_client_reads_the_events_of_a_newer_daemon_that_adds_fields():
    from skinframe.events.wire import event_from_dict
    line = {"kind": "contact", "patch": "arm.a", "phase": "start", "t": 1.0, "onset_s": 0.5, "seq": 4,
            "skin_region": "forearm"}
    event = event_from_dict(line)
    assert event == ContactEvent("arm.a", "start", 1.0, 0.5, seq=4) and not hasattr(event, "skin_region")
    with pytest.raises(ValueError, match="contact event without onset_s, t"):
        event_from_dict({"kind": "contact", "patch": "arm.a", "phase": "start"})


def test_held_wakes_deliver_nothing_until_released_then_everything_in_order():
    """The tick holds its consumers' wakes (their threads would take the GIL from it mid-tick):
    a callback and an asyncio subscriber get what was published while held once it is released,
    and an event published from another thread meanwhile is not left waiting after the release."""
    bus = EventBus()
    got: list[str] = []
    called = threading.Event()

    def callback(event):
        got.append(event.patch)
        if len(got) == 3:
            called.set()

    bus.subscribe(callback)
    waiting = bus.subscribe()

    async def main():
        woken = asyncio.create_task(waiting.wait_async())
        await asyncio.sleep(0.05)
        bus.hold_wakes()
        bus.publish(contact("a"))
        await asyncio.to_thread(bus.publish, contact("b"))  # another thread, while held
        await asyncio.sleep(0.3)
        held = (list(got), woken.done())
        bus.publish(contact("c"))
        bus.release_wakes()
        assert await asyncio.wait_for(woken, 2.0)
        return held

    assert asyncio.run(main()) == ([], False)  # nobody woken while held
    assert called.wait(2.0) and got == ["a", "b", "c"]
    assert [e.patch for e in waiting.take_all()] == ["a", "b", "c"]
    bus.publish(contact("d"))  # not held any more: woken at once
    assert [e.patch for e in drain(waiting, 1)] == ["d"] and wait_until(lambda: len(got) == 4, 2.0)
