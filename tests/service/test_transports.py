"""The daemon's side of a transport: fed every stored event once and in order, also after it
failed or fell behind (caught up from the store)."""

from __future__ import annotations

from skinframe.events.wire import event_line
from skinframe.plugin.interfaces import Transport, TransportContext
from skinframe.records import ContactEvent, EventsLost
from skinframe.service.transports import TransportFeed
from tests.helpers.common import wait_until


class Store:
    """What a DaemonHost offers a feed: the stored events."""

    def __init__(self) -> None:
        self.events: list[ContactEvent] = []

    def add(self, n: int) -> list[tuple[ContactEvent, bytes]]:
        new = [ContactEvent("p", "start", 1.0, 0.5, seq=len(self.events) + i + 1) for i in range(n)]
        self.events += new
        return [(e, event_line(e)) for e in new]

    def last_seq(self) -> int:
        return self.events[-1].seq if self.events else 0

    def replay(self, after, flt, limit):
        return [(e.seq, event_line(e)) for e in self.events if e.seq > after][:limit]


class Flaky(Transport):
    def __init__(self, fail_times: int) -> None:
        super().__init__(TransportContext("t", {}, None))  # type: ignore[arg-type]
        self.fail_times = fail_times
        self.got: list[int] = []

    def start(self, host) -> None:
        pass

    def deliver(self, batch) -> None:
        if self.fail_times:
            self.fail_times -= 1
            raise OSError("network down")
        self.got += [e.seq for e, _ in batch]


def test_a_transport_that_failed_or_fell_behind_gets_every_event_once_in_order():
    store, flaky = Store(), Flaky(fail_times=1)
    feed = TransportFeed("t", flaky, store)  # type: ignore[arg-type]
    feed.start()
    try:
        feed.offer(store.add(3))  # fails: caught up with the next chunk
        feed.offer(store.add(2) + [(EventsLost(1, 99, 99), b"")])
        store.add(4)  # stored while the transport was away (not offered: a gap)
        feed.offer(store.add(1))
        assert wait_until(lambda: flaky.got == list(range(1, 11)), 5), flaky.got
        assert feed.failures == 1
    finally:
        feed.stop()
