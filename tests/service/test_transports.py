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


def test_without_the_zenoh_extra_a_zenoh_transport_says_how_to_get_it(monkeypatch):
    import pytest

    from skinframe.errors import SkinframeError
    from skinframe.service.zenoh.session import require_zenoh
    monkeypatch.setitem(__import__("sys").modules, "zenoh", None)  # as if eclipse-zenoh were not installed
    with pytest.raises(SkinframeError, match=r"pip install 'skinframe\[zenoh\]'"):
        require_zenoh()


def test_the_command_line_zenoh_options_go_over_the_layouts_and_a_bad_endpoint_is_refused(tmp_path, capsys):
    import argparse

    import pytest

    from skinframe.cli.main import main
    from skinframe.cli.run import _with_zenoh
    from skinframe.config.reader import parse_layout
    from skinframe.plugin.manager import load_plugins
    from tests.helpers.common import ONE_PATCH
    layout = parse_layout(ONE_PATCH + "transports:\n  bus: {kind: zenoh, listen: [tcp/127.0.0.1:7000], prefix: lab}\n")
    args = argparse.Namespace(zenoh=False, zenoh_listen=[], zenoh_connect=["tcp/127.0.0.1:7001"], zenoh_config=None)
    pytest.importorskip("zenoh")
    got = _with_zenoh(layout, load_plugins(), args).transports
    assert list(got) == ["bus"] and got["bus"].options["connect"] == ("tcp/127.0.0.1:7001",)
    assert got["bus"].options["listen"] == ("tcp/127.0.0.1:7000",) and got["bus"].options["prefix"] == "lab"
    path = tmp_path / "l.yaml"
    path.write_text(ONE_PATCH)
    assert main(["run", str(path), "--duration", "1s", "--zenoh-listen", "127.0.0.1:7447"]) == 2
    assert "Zenoh endpoint '127.0.0.1:7447': expected a Zenoh endpoint such as tcp/127.0.0.1:7447" in \
        capsys.readouterr().err


def test_a_zenoh_client_that_would_reach_nothing_is_refused_with_what_to_give():
    import pytest

    pytest.importorskip("zenoh")
    from skinframe.errors import ClientError
    from skinframe.service.zenoh.client import ZenohClient
    with pytest.raises(ClientError, match=r"give endpoints to connect to \(--zenoh-connect"):
        ZenohClient()
