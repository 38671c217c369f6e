"""Every daemon on a Zenoh network, seen as one: their events merged (in order per skin,
each naming its skin and host), their status, and control with a daemon's token.

    from skinframe import Client
    with Client.zenoh(connect=["tcp/127.0.0.1:7447"]) as body:
        for item in body.events(since=0):        # every skin's stored events, then live ones
            print(item.skin, item.host, item.event.patch, item.event.link, item.event.position_m)

Nothing is lost or repeated: per skin, events are delivered in their numbers' order; one
that skips a number, and a daemon that (re)appears, have the gap filled from the daemon's
``@history`` first. A number the daemon no longer holds (an earlier run's, without a store)
is skipped, as the socket's ``since`` does.
"""

from __future__ import annotations

import fnmatch
import json
import queue
import secrets
import threading
import time
from dataclasses import dataclass
from typing import Any, Iterator, Mapping

from skinframe.errors import ClientError
from skinframe.events.bus import EventFilter
from skinframe.events.wire import event_from_dict
from skinframe.records import Event, EventsLost

from .keys import DAEMON, DEFAULT_PREFIX, PUBLISHED_KINDS, control_key, history_key, split_key
from .session import open_session, require_zenoh, session_config

HISTORY_PAGE = 1000
EVENT_CHANNEL = 100_000
"""Events Zenoh holds for a reader that is busy (beyond it, Zenoh holds the publisher back)."""
IDLE_CHECK_S = 0.25


@dataclass(frozen=True)
class SkinEvent:
    """One event of one skin: ``host`` is the daemon's (``<hostname>-<pid>``; empty if unknown)."""

    skin: str
    host: str
    event: Event


class ZenohClient:
    """A Zenoh session that sees every skinframe daemon reachable from it.

    ``connect``/``listen`` are Zenoh endpoints; ``mode``, ``scouting`` and ``config_file``
    as for the ``zenoh`` transport (default: peer, no scouting). ``skin`` is a glob of skin
    names; ``token`` the daemons' control token.
    """

    def __init__(self, *, connect: tuple[str, ...] | list[str] = (), listen: tuple[str, ...] | list[str] = (),
                 mode: str | None = None, scouting: bool | None = None, config_file: str | None = None,
                 prefix: str = DEFAULT_PREFIX, skin: str = "*", token: str | None = None,
                 timeout_s: float = 2.0) -> None:
        require_zenoh()
        if not (connect or listen or config_file or scouting):
            raise ClientError("a Zenoh client reaching nothing: give endpoints to connect to (--zenoh-connect "
                              "tcp/HOST:PORT), one to listen on, a Zenoh config file, or turn scouting on")
        self.prefix = prefix
        self.skin_glob = skin
        self.token = token
        self.timeout_s = timeout_s
        config = session_config(mode=mode, listen=listen, connect=connect, scouting=scouting,
                                config_file=config_file)
        self.session = open_session(config, "the Zenoh client")

    def __enter__(self) -> "ZenohClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """End the session; safe to call more than once."""
        session, self.session = self.session, None
        if session is not None:
            session.close()

    # --- who is there -----------------------------------------------------------------

    def _key_glob(self) -> str:
        """The skin glob as a key chunk (Zenoh's ``*`` where the glob has wildcards)."""
        return self.skin_glob if not set(self.skin_glob) & set("*?[") else "*"

    def daemons(self, wait_s: float | None = None) -> dict[str, list[str]]:
        """The daemons present now: skin -> hosts (``<hostname>-<pid>``)."""
        out: dict[str, list[str]] = {}
        replies = self.session.liveliness().get(f"{self.prefix}/{self._key_glob()}/{DAEMON}/*",
                                                timeout=wait_s or self.timeout_s)
        for reply in replies:
            if reply.ok is None:
                continue
            skin, rest = split_key(str(reply.ok.key_expr), self.prefix)
            if fnmatch.fnmatchcase(skin, self.skin_glob):
                out.setdefault(skin, []).append(rest[-1])
        return {skin: sorted(hosts) for skin, hosts in sorted(out.items())}

    # --- control ------------------------------------------------------------------------

    def request(self, skin: str, op: str, **fields: Any) -> dict[str, Any]:
        """One control request to ``skin``'s daemon; its reply, or ``ClientError`` with the refusal."""
        body = dict(fields)
        if self.token is not None and op != "status":
            body["token"] = self.token
        replies = list(self.session.get(control_key(self.prefix, skin, op), payload=json.dumps(body),
                                        timeout=self.timeout_s))
        for reply in replies:
            if reply.ok is not None:
                answer = json.loads(reply.ok.payload.to_bytes())
                if not answer.get("ok"):
                    raise ClientError(f"skin '{skin}': {answer.get('error', 'refused')}")
                return dict(answer)
        raise ClientError(f"skin '{skin}': no daemon answered {op} within {self.timeout_s:g} s")

    def status(self) -> dict[str, dict[str, Any]]:
        """Every present daemon's status, by skin."""
        return {skin: self.request(skin, "status")["status"] for skin in self.daemons()}

    def set_target(self, skin: str, patch: str, target_c: float) -> None:
        self.request(skin, "set", patch=patch, target_c=target_c)

    def pause(self, skin: str, loop: str) -> None:
        self.request(skin, "pause", loop=loop)

    def resume(self, skin: str, loop: str) -> None:
        self.request(skin, "resume", loop=loop)

    def clear(self, skin: str, loop: str) -> None:
        self.request(skin, "clear", loop=loop)

    # --- events -------------------------------------------------------------------------

    def history(self, skin: str, since: int = 0, limit: int = HISTORY_PAGE) -> tuple[list[Event], bool]:
        """Stored events of ``skin`` after ``since`` (one page), and whether more are stored."""
        replies = list(self.session.get(f"{history_key(self.prefix, skin)}?since={since};limit={limit}",
                                        timeout=self.timeout_s))
        for reply in replies:
            if reply.ok is None:
                raise ClientError(f"skin '{skin}': history refused: {reply.err.payload.to_bytes().decode()}")
            lines = reply.ok.payload.to_bytes().splitlines()
            end = json.loads(lines[-1])
            return [_event(line) for line in lines[:-1]], bool(end["more"])
        raise ClientError(f"skin '{skin}': no daemon answered a history query within {self.timeout_s:g} s")

    def events(self, since: int | Mapping[str, int] | None = None, *, follow: bool = True, patch: str = "*",
               kinds: tuple[str, ...] | None = None, idle_s: float | None = None) -> Iterator[SkinEvent]:
        """Events of every matching skin, merged; in order and without repeats per skin.

        ``since``: an event number for every skin, or one per skin (a skin not named: only
        new events), or None (only new events). Without ``follow``, what the present daemons
        hold after ``since`` (default 0: everything), then the iterator ends. With ``follow``
        it goes on (``idle_s``: end after that long without an event)."""
        flt = EventFilter(patch, None, None, frozenset(kinds) if kinds else None)
        if not follow:
            yield from self._stored(since if since is not None else 0, flt)
            return
        yield from _Merge(self, since, flt).run(idle_s)

    def _stored(self, since: int | Mapping[str, int], flt: EventFilter) -> Iterator[SkinEvent]:
        for skin, hosts in self.daemons().items():
            after = since if isinstance(since, int) else since.get(skin, 0)
            host = hosts[-1] if hosts else ""
            while True:
                page, more = self.history(skin, after)
                for event in page:
                    after = max(after, event.seq)
                    if flt.matches(event):
                        yield SkinEvent(skin, host, event)
                if not more or not page:
                    break


def _event(line: bytes) -> Event:
    """A published or stored event's line, decoded (a ``lost`` notice is neither)."""
    event = event_from_dict(json.loads(line))
    if isinstance(event, EventsLost):
        raise ClientError(f"not a numbered event: {line[:80]!r}")
    return event


class _Merge:
    """The followed stream. Events come through a Zenoh FIFO channel that this thread reads
    (it blocks in Zenoh without the GIL: no Python thread sits between the network and the
    iterator); daemons' comings and goings come through a callback and a queue, and wake the
    reader with a put that only this session sees."""

    def __init__(self, client: ZenohClient, since: int | Mapping[str, int] | None, flt: EventFilter) -> None:
        self.client = client
        self.flt = flt
        self.since = since
        self.last: dict[str, int] = {}
        self.hosts: dict[str, str] = {}
        self.inbox: queue.Queue[tuple[str, str, Any]] = queue.Queue()
        self._closed = threading.Event()
        glob = client._key_glob()
        # no skin or patch name starts with '.': this key is never an event
        self._wake_key = f"{client.prefix}/{'.wake' if glob == '*' else glob}/.wake-{secrets.token_hex(4)}"

    def _start_of(self, skin: str) -> int | None:
        if isinstance(self.since, int):
            return self.since
        if isinstance(self.since, Mapping):
            return self.since.get(skin)
        return None

    def _wake(self) -> None:
        zenoh = require_zenoh()
        try:
            self.client.session.put(self._wake_key, b"", allowed_destination=zenoh.Locality.SESSION_LOCAL)
        except Exception:  # the session is closing
            pass

    def _on_daemon(self, sample: Any) -> None:
        if self._closed.is_set():
            return
        skin, rest = split_key(str(sample.key_expr), self.client.prefix)
        zenoh = require_zenoh()
        self.inbox.put(("up" if sample.kind == zenoh.SampleKind.PUT else "down", skin, rest[-1]))
        self._wake()

    def _ticker(self) -> None:
        """Wake the reader now and then (for ``idle_s``), until the stream ends."""
        while not self._closed.wait(IDLE_CHECK_S):
            self._wake()

    def run(self, idle_s: float | None) -> Iterator[SkinEvent]:
        c = self.client
        zenoh = require_zenoh()
        glob = c._key_glob()
        events = c.session.declare_subscriber(f"{c.prefix}/{glob}/**", zenoh.handlers.FifoChannel(EVENT_CHANNEL))
        watcher = c.session.liveliness().declare_subscriber(f"{c.prefix}/{glob}/{DAEMON}/*", self._on_daemon,
                                                            history=True)
        if idle_s is not None:
            threading.Thread(target=self._ticker, name="skinframe-zenoh-idle", daemon=True).start()
        deadline = time.monotonic() + idle_s if idle_s is not None else None
        try:
            while True:
                try:
                    samples = [events.recv()]
                except Exception:  # the session was closed
                    return
                while len(samples) < EVENT_CHANNEL:
                    more = events.try_recv()
                    if more is None:
                        break
                    samples.append(more)
                delivered = False
                for what, skin, data in self._taken(samples):
                    if fnmatch.fnmatchcase(skin, c.skin_glob):
                        for item in self._handle(what, skin, data):
                            delivered = True
                            yield item
                if deadline is not None:
                    if delivered:
                        deadline = time.monotonic() + idle_s  # type: ignore[operator]
                    elif time.monotonic() >= deadline:
                        return
        finally:
            self._closed.set()
            for declared in (events, watcher):
                try:
                    declared.undeclare()
                except Exception:  # the session was closed under us
                    pass

    def _taken(self, samples: list[Any]) -> Iterator[tuple[str, str, Any]]:
        """Daemons that came or went first, then the events of ``samples`` (wakes dropped)."""
        while True:
            try:
                yield self.inbox.get_nowait()
            except queue.Empty:
                break
        prefix = self.client.prefix
        for sample in samples:
            key = str(sample.key_expr)
            if key.rsplit("/", 1)[-1] in PUBLISHED_KINDS:
                skin, _ = split_key(key, prefix)
                yield "event", skin, sample.payload.to_bytes()

    def _handle(self, what: str, skin: str, data: Any) -> Iterator[SkinEvent]:
        if what == "down":
            return
        if what == "up":
            self.hosts[skin] = data
            if skin not in self.last:
                start = self._start_of(skin)
                if start is None:
                    return
                self.last[skin] = start
            yield from self._fill(skin, None)  # a daemon (re)appeared: what it stored meanwhile
            return
        event = _event(data)
        last = self.last.get(skin)
        if last is None:
            start = self._start_of(skin)
            self.last[skin] = last = start if start is not None else event.seq - 1
        if event.seq <= last:
            return  # delivered already (from the history)
        if event.seq > last + 1:
            yield from self._fill(skin, event.seq)
        if event.seq > self.last[skin]:
            yield from self._emit(skin, event)

    def _fill(self, skin: str, before: int | None) -> Iterator[SkinEvent]:
        """The stored events after the last delivered one (up to ``before``, if given)."""
        while True:
            try:
                page, more = self.client.history(skin, self.last[skin])
            except ClientError:
                return  # the daemon is gone again: its next appearance fills the gap
            for event in page:
                if before is not None and event.seq >= before:
                    return
                if event.seq > self.last[skin]:
                    yield from self._emit(skin, event)
            if not more or not page:
                return

    def _emit(self, skin: str, event: Event) -> Iterator[SkinEvent]:
        self.last[skin] = event.seq
        if self.flt.matches(event):
            yield SkinEvent(skin, self.hosts.get(skin, ""), event)
