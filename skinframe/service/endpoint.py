"""The daemon's endpoint: events as JSON lines for other processes, and a small control API.

One request per line, a JSON object with an ``op``. Every reply is one JSON line: ``{"ok":
true, ...}`` or ``{"ok": false, "error": "..."}``. The ops:

- ``{"op": "events", "since": N, "patch": GLOB, "phase": [...], "label": [...], "kinds": [...],
  "follow": true}`` streams events, one per line (their ``kind`` is ``contact``, ``fault`` or
  ``lost``). It sends the stored events after ``since`` first, then the live ones, with no gap
  and no duplicate. Without ``follow`` it ends with ``{"ok": true, "end": true, "last_seq": N}``;
  a followed stream ends so when the daemon stops, with ``"stopped": REASON`` (a stream that
  ends without that line lost its daemon).
- ``{"op": "status"}``: per loop and patch, temperatures, target, estimate, contact, faults.
- ``{"op": "set", "patch": NAME_OR_GLOB, "target_c": T}``: refused outside the safety limits.
- ``{"op": "pause", "loop": L}`` and ``{"op": "resume", "loop": L}``: hold a loop in its safe
  state, and let it run again.
- ``{"op": "clear", "loop": L}``: clear a latched trip (refused while the readings are unhealthy).
- ``{"op": "auth", "token": T}``: the first request on TCP.

Malformed requests get an error reply, and so do requests longer than 64 KiB (the
rest of such a line is skipped); the connection stays usable, and other clients never
notice them.

An event is streamed once the durable store (a ``sqlite`` sink) holds it. Without a store,
events come from the bus and from a ring of the latest 100 000. A subscriber too slow for
its queue catches up from the store, or is told how many events it lost.
"""

from __future__ import annotations

import asyncio
import grp
import hmac
import json
import logging
import os
import threading
from collections import deque
from concurrent.futures import Future
from pathlib import Path
from typing import Any, NamedTuple

from skinframe.errors import SkinframeError
from skinframe.events.bus import PHASES, Delivered, EventFilter, EventsLost
from skinframe.events.store import Stored
from skinframe.events.wire import event_line
from skinframe.plugin.durable import DurableSink

from .control import Submit, perform

log = logging.getLogger("skinframe.service.endpoint")

MAX_REQUEST = 64 * 1024
STREAM_QUEUE = 10000
STREAM_BUFFER = 2 * 1024 * 1024
"""Bytes a live stream's connection may hold unsent before it catches up from the store instead."""
RING = 100_000
FEED_QUEUE = 100_000
REPLAY_BATCH = 1000
CLIENT_TASK = "skinframe-client"  # the name of each connection's task
STOP_WAIT_S = 1.0  # how long a stopping endpoint waits for its followers to take their last line


def _dump(obj: dict[str, Any]) -> bytes:
    return (json.dumps(obj, separators=(",", ":"), allow_nan=False, default=str) + "\n").encode()


def _after(items: Stored, last: int) -> tuple[bytes, int]:
    """The lines of ``items`` newer than event ``last`` (notices of lost events always), joined,
    and the last event number among them."""
    lines = []
    for event, line in items:
        if isinstance(event, EventsLost):
            lines.append(line)
        elif event.seq > last:
            lines.append(line)
            last = event.seq
    return b"".join(lines), last


class Replayed(NamedTuple):
    """One line of a replay: an event's (or, with ``lost``, the last number a notice covers)."""

    seq: int
    line: bytes
    lost: bool = False


class Matching:
    """What of a stored chunk one filter lets through, and its lines joined once."""

    def __init__(self, items: Stored) -> None:
        self.items = items
        clean = bool(items) and all(type(e) is not EventsLost for e, _ in items)
        # first_seq 0 stands for "has a notice of lost events": it is never newer than a stream
        self.first_seq = items[0][0].seq if clean else 0  # type: ignore[union-attr]
        self.last_seq = items[-1][0].seq if clean else 0  # type: ignore[union-attr]
        self._joined: bytes | None = None

    @property
    def joined(self) -> bytes:
        if self._joined is None:
            self._joined = b"".join(line for _, line in self.items)
        return self._joined


class Stream:
    """One subscriber's events, handled on the endpoint's event loop only.

    While the subscriber is caught up, each stored chunk is written straight to its
    connection the moment it is stored (:attr:`writer` is set: the stream is live). Before
    that, while the stored events after its ``since`` are sent, and after it fell behind,
    events wait in a bounded queue for the stream's task.
    """

    def __init__(self, flt: EventFilter, maxsize: int | None = None) -> None:
        self.filter = flt
        self.maxsize = maxsize or STREAM_QUEUE
        self.ready = asyncio.Event()
        self.queue: list[tuple[Delivered, bytes]] = []
        self.overflowed = False
        self.writer: asyncio.StreamWriter | None = None
        self.last = 0

    def go_live(self, writer: asyncio.StreamWriter, last: int) -> None:
        """From now on write events after ``last`` straight to ``writer`` (the queue is empty)."""
        self.writer, self.last = writer, last

    def push(self, batch: Stored, matching: dict[EventFilter, Matching]) -> None:
        """Write or queue what of ``batch`` this stream wants (``matching`` caches that per
        filter: most subscribers share one)."""
        wanted = matching.get(self.filter)
        if wanted is None:
            wanted = matching[self.filter] = Matching(
                [(e, line) for e, line in batch if isinstance(e, EventsLost) or self.filter.matches(e)])
        if not wanted.items:
            return
        writer = self.writer
        if writer is None:
            items = wanted.items
            room = self.maxsize - len(self.queue)
            if room < len(items):
                self.overflowed = True  # dropped here; the stream catches up from the store
                items = items[:max(room, 0)]
            self.queue.extend(items)
            self.ready.set()
            return
        if writer.transport.is_closing():  # the subscriber went away: its task ends
            self.writer = None
            self.ready.set()
            return
        if wanted.first_seq > self.last:  # all of it is new: the lines joined once for every stream
            writer.write(wanted.joined)
            self.last = wanted.last_seq
        else:
            data, self.last = _after(wanted.items, self.last)
            writer.write(data)
        if writer.transport.get_write_buffer_size() > STREAM_BUFFER:
            self.writer = None  # it does not read fast enough: it catches up from the store
            self.overflowed = True
            self.ready.set()

    def take(self) -> tuple[list[tuple[Delivered, bytes]], bool]:
        """Everything queued, and whether anything was dropped since the last take."""
        items, self.queue = self.queue, []
        overflowed, self.overflowed = self.overflowed, False
        return items, overflowed


class EventFeed:
    """What the endpoint streams, on its event loop: every event once stored (or from the
    bus without a store), a ring of the latest for replay without a store, and the fan-out
    to every stream.

    When the skin handed the durable sink over (:attr:`Skin.driven`), this feed delivers its
    events on the event loop, and each stored chunk goes out to live streams at once.
    Otherwise the sink's thread stores, and each chunk is passed to the loop.
    """

    def __init__(self, skin: Any, loop: asyncio.AbstractEventLoop, ring: int | None = None) -> None:
        self.loop = loop
        self._lock = threading.Lock()  # the ring and last_seq, which replays read from other threads
        self._ring: deque[Delivered] = deque(maxlen=ring or RING)
        self._streams: set[Stream] = set()
        self.last_seq = skin.bus.last_seq
        self.run_first_seq = self.last_seq + 1
        """The number of this run's first event (the bus numbers on from the last run's)."""
        self.stored = 0
        """Events of this run the durable store has taken (0 without a store)."""
        name = skin.durable_sink
        self.durable: DurableSink | None = skin.sinks[name] if name else None
        self.store = self.durable.store if self.durable else None
        self._driven = skin.driven.get(name) if name else None
        self._source = None
        if self.durable is not None:
            self.durable.add_listener(self.take)
        else:
            self._source = skin.bus.subscribe(maxsize=FEED_QUEUE, name="endpoint")
        self._pump: asyncio.Task | None = None
        self._loop_thread: int | None = None
        self._listeners: list[Any] = []

    def add_listener(self, listener: Any) -> None:
        """Call ``listener(batch)`` with every chunk as it is streamed, on the event loop
        (it must not block: the transports queue it for a thread of their own)."""
        self._listeners.append(listener)

    def start(self) -> None:
        """Start delivering (call on the event loop)."""
        self._loop_thread = threading.get_ident()
        if self._driven is not None or self._source is not None:
            self._pump = self.loop.create_task(self._deliver())

    async def _deliver(self) -> None:
        source = self._driven.subscription if self._driven is not None else self._source
        assert source is not None
        while await source.wait_async():
            try:
                if self._driven is not None:
                    self._driven.deliver_pending()  # stores chunk by chunk; take() streams each
                else:
                    self.take([(e, event_line(e)) for e in source.take_all()])
            except Exception:
                log.exception("event feed: delivery failed")
            await asyncio.sleep(0)  # let clients' requests in between bursts

    def take(self, batch: Stored) -> None:
        """Events, stored: streamed at once on the event loop, else passed to it."""
        if threading.get_ident() == self._loop_thread:
            self._push(batch)
            return
        try:
            self.loop.call_soon_threadsafe(self._push, batch)
        except RuntimeError:  # the loop is closed: nobody is streaming any more
            pass

    def _push(self, batch: Stored) -> None:
        with self._lock:
            for event, _ in batch:
                if not isinstance(event, EventsLost):
                    if self.store is None:
                        self._ring.append(event)
                    else:
                        self.stored += 1
                    self.last_seq = event.seq
        matching: dict[EventFilter, Matching] = {}
        for s in list(self._streams):
            try:
                s.push(batch, matching)
            except Exception:
                log.exception("event stream: push failed")
        for listener in self._listeners:
            try:
                listener(batch)
            except Exception:
                log.exception("event listener failed")

    @property
    def streams(self) -> set[Stream]:
        """The streams being fed."""
        return self._streams

    def register(self, stream: Stream) -> int:
        """Start offering events to ``stream`` (on the event loop); returns the last sequence
        number before them."""
        self._streams.add(stream)
        return self.last_seq

    def unregister(self, stream: Stream) -> None:
        self._streams.discard(stream)

    def replay(self, after: int, flt: EventFilter, limit: int = REPLAY_BATCH) -> list[Replayed]:
        """Events after ``after`` matching ``flt``, as lines: from the store as stored, else
        from the ring, with a notice for what the ring no longer holds."""
        if self.store is not None:
            return [Replayed(seq, line) for seq, line in self.store.lines(after, flt, limit)]
        with self._lock:
            ring = list(self._ring)
            last_seq = self.last_seq
        out: list[Replayed] = []
        # what was numbered but is held neither by the ring nor a store: lost (also before a
        # restarted daemon's first event, when its ring is still empty but its numbering goes on)
        first = ring[0].seq if ring else last_seq + 1  # type: ignore[union-attr]
        if first > after + 1 and after < last_seq:
            out.append(Replayed(first - 1, event_line(EventsLost(first - after - 1, after + 1, first - 1)), True))
        out += [Replayed(e.seq, event_line(e)) for e in ring  # type: ignore[union-attr]
                if e.seq > after and flt.matches(e)][:limit]  # type: ignore[union-attr,arg-type]
        return out

    def seq_before(self, wall_t: float) -> int:
        """The number of the last event stored (or held, without a store) before Unix time ``wall_t``."""
        if self.store is not None:
            return self.store.seq_before(wall_t)
        with self._lock:
            before = [e.seq for e in self._ring if e.wall_t < wall_t]  # type: ignore[union-attr]
            first = self._ring[0].seq if self._ring else self.last_seq + 1  # type: ignore[union-attr]
        return before[-1] if before else first - 1

    def close(self) -> None:
        if self.durable is not None:
            self.durable.remove_listener(self.take)
        if self._source is not None:
            self._source.close(0.5)
        if self._pump is not None:
            try:
                self.loop.call_soon_threadsafe(self._pump.cancel)
            except RuntimeError:  # the loop is closed already
                pass


EVENT_KINDS = ("contact", "fault", "control", "lost")


def _filter(req: dict[str, Any]) -> EventFilter:
    """The filter an ``events`` request asks for; ``ValueError`` naming what is wrong."""
    def names(key: str, allowed: tuple[str, ...] | None = None) -> frozenset[str] | None:
        value = req.get(key)
        if value is None:
            return None
        if isinstance(value, str):
            value = [value]
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ValueError(f"'{key}' must be a name or a list of names")
        unknown = sorted(set(value) - set(allowed or value))
        if unknown:
            raise ValueError(f"'{key}': no {key} {', '.join(map(repr, unknown))} (expected {', '.join(allowed or ())})")
        return frozenset(value)
    patch = req.get("patch", "*")
    if not isinstance(patch, str):
        raise ValueError("'patch' must be a glob such as 'arm.*'")
    if not isinstance(req.get("follow", False), bool):
        raise ValueError("'follow' must be true or false")
    return EventFilter(patch, names("phase", PHASES), names("label"), names("kinds", EVENT_KINDS))


class Endpoint:
    """Serves events and the control API on a Unix socket (and optionally TCP), in a thread
    of its own running an asyncio loop. ``submit`` runs a call on the tick thread."""

    def __init__(self, skin: Any, submit: Submit, *, socket_path: str | Path | None, socket_mode: int | None = None,
                 socket_group: str | None = None, tcp: tuple[str, int] | None = None,
                 token: str | None = None) -> None:
        if tcp is not None and not token:
            raise ValueError("a TCP endpoint needs a token (--token-file)")
        self.skin = skin
        self.submit = submit
        self.socket_path = Path(socket_path) if socket_path else None
        # private by default; a group's members may connect when a group is named
        self.socket_mode = socket_mode if socket_mode is not None else 0o660 if socket_group else 0o600
        self.socket_group = socket_group
        self.tcp = tcp
        self.token = token
        self._loop = asyncio.new_event_loop()
        self.feed = EventFeed(skin, self._loop)
        self.tcp_port: int | None = None
        self.catch_ups = 0
        """How many times a subscriber fell behind and was caught up from the store (or the ring)."""
        self._thread: threading.Thread | None = None
        self._servers: list[asyncio.AbstractServer] = []
        self._started: Future = Future()
        self._stopping: str | None = None  # why the daemon stops, once it does
        self._services: list[Any] = []

    def attach(self, service: Any) -> None:
        """Run ``service`` on this endpoint's event loop (before :meth:`start`): its ``start()``
        coroutine once the endpoint listens, its ``stop(reason)`` before the streams end."""
        self._services.append(service)

    @property
    def loop(self) -> asyncio.AbstractEventLoop:
        """The event loop the endpoint (and what is attached to it) runs on."""
        return self._loop

    # --- life -----------------------------------------------------------------------------

    def start(self) -> None:
        """Listen; raises what prevented it (a path in use, a port taken, an unknown group)."""
        self._thread = threading.Thread(target=self._run, name="skinframe-endpoint", daemon=True)
        self._thread.start()
        self._started.result(timeout=10)

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._listen())
        except Exception as exc:
            pending = asyncio.all_tasks(self._loop)  # the event feed, if it started: end it cleanly
            for task in pending:
                task.cancel()
            if pending:
                self._loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
            self._started.set_exception(exc)
            return
        self._started.set_result(None)
        self._loop.run_forever()

    async def _listen(self) -> None:
        if self.socket_path is not None:
            path = self.socket_path
            if not path.is_socket() and (path.exists() or path.is_symlink()):
                raise SkinframeError(f"--socket {path}: there is a {_file_kind(path)} at that path, not a "
                                     "socket a daemon left; not removing it (choose another path)")
        self.feed.start()
        if self.socket_path is not None:
            path = self.socket_path
            path.parent.mkdir(parents=True, exist_ok=True)
            if path.is_socket():
                path.unlink()  # left by a daemon that died (the caller holds the skin's lock)
            old = os.umask(0o177)  # the socket is born 0600: no moment where others may connect
            try:
                server = await asyncio.start_unix_server(lambda r, w: self._client(r, w, False), str(path),
                                                         limit=MAX_REQUEST)
            finally:
                os.umask(old)
            if self.socket_group is not None:
                try:
                    gid = grp.getgrnam(self.socket_group).gr_gid
                except KeyError:
                    server.close()
                    raise SkinframeError(f"socket group '{self.socket_group}' does not exist") from None
                os.chown(path, -1, gid)
            os.chmod(path, self.socket_mode)
            self._servers.append(server)
        if self.tcp is not None:
            server = await asyncio.start_server(lambda r, w: self._client(r, w, True), self.tcp[0], self.tcp[1],
                                                limit=MAX_REQUEST)
            self.tcp_port = server.sockets[0].getsockname()[1]
            self._servers.append(server)
        for service in self._services:
            await service.start()

    def drain(self, timeout_s: float = 2.0) -> None:
        """Wait until what was handed to the event loop so far has run (the last chunks the
        store took, at the skin's close, have been streamed and offered to the transports)."""
        if self._thread is None or not self._loop.is_running():
            return

        async def nothing() -> None:
            await asyncio.sleep(0)
        try:
            asyncio.run_coroutine_threadsafe(nothing(), self._loop).result(timeout=timeout_s)
        except Exception as exc:  # a loop that does not answer: stopping goes on
            log.warning("the endpoint's loop did not drain within %g s: %s", timeout_s, exc)

    def stop(self, reason: str = "stopped") -> None:
        """Stop listening, end every stream (a follower's last line says the daemon stopped,
        and why), remove the socket file."""
        self.feed.close()
        if self._thread is None:
            self._loop.close()
            return

        async def shutdown() -> None:
            for server in self._servers:
                server.close()
            self._stopping = reason
            for service in self._services:
                try:
                    await service.stop(reason)
                except Exception:
                    log.exception("stopping %s failed", type(service).__name__)
            for stream in list(self.feed.streams):
                stream.ready.set()
            others = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
            clients = [t for t in others if t.get_name().startswith(CLIENT_TASK)]
            if clients:  # followers write their last line; one that does not read is not waited for
                await asyncio.wait(clients, timeout=STOP_WAIT_S)
            for task in others:
                task.cancel()

        if self._loop.is_running():
            asyncio.run_coroutine_threadsafe(shutdown(), self._loop).result(timeout=5)
            self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=5)
        if not self._thread.is_alive():
            # closed here, not left to the collector: a loop collected unclosed finds its own
            # sockets already finalised and raises in __del__
            self._loop.close()
        if self.socket_path is not None and self.socket_path.is_socket():
            self.socket_path.unlink()

    # --- one client -------------------------------------------------------------------------

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, tcp: bool) -> None:
        task = asyncio.current_task()
        if task is not None:
            task.set_name(CLIENT_TASK)
        authed = not tcp
        try:
            while True:
                try:
                    line = await reader.readuntil(b"\n")
                except asyncio.IncompleteReadError as exc:  # the client closed, maybe mid-line
                    line = exc.partial
                except asyncio.LimitOverrunError as exc:
                    await self._skip_line(reader, exc.consumed)
                    await self._send(writer, {"ok": False, "error": f"request longer than {MAX_REQUEST} bytes "
                                                                    "(skipped)"})
                    continue
                if not line:
                    return
                try:
                    req = json.loads(line)
                    if not isinstance(req, dict) or not isinstance(req.get("op"), str):
                        raise ValueError("expected an object with an 'op'")
                except (ValueError, RecursionError) as exc:
                    why = "nested too deeply" if isinstance(exc, RecursionError) else str(exc)
                    await self._send(writer, {"ok": False, "error": f"malformed request: {why}"})
                    continue
                if not authed:
                    if req["op"] == "auth" and isinstance(req.get("token"), str) and \
                            hmac.compare_digest(req["token"].encode(), self.token.encode()):  # type: ignore[union-attr]
                        authed = True
                        await self._send(writer, {"ok": True})
                        continue
                    await self._send(writer, {"ok": False, "error": "not authorised: the first request on TCP is "
                                                                    "{\"op\": \"auth\", \"token\": ...}"})
                    return
                if req["op"] == "events":
                    if await self._events(req, writer):
                        return
                    continue
                await self._send(writer, await self._control(req))
        except (ConnectionError, asyncio.CancelledError):
            return
        finally:
            writer.close()

    @staticmethod
    async def _skip_line(reader: asyncio.StreamReader, consumed: int) -> None:
        """Drop the rest of an overlong line, so the next request is read from its start."""
        while True:
            await reader.readexactly(consumed)
            try:
                await reader.readuntil(b"\n")
                return
            except asyncio.LimitOverrunError as exc:
                consumed = exc.consumed
            except asyncio.IncompleteReadError:
                return

    @staticmethod
    async def _send(writer: asyncio.StreamWriter, obj: dict[str, Any]) -> None:
        writer.write(_dump(obj))
        await writer.drain()

    async def _events(self, req: dict[str, Any], writer: asyncio.StreamWriter) -> bool:
        """Stream events; True when the stream ran until the client went away (follow)."""
        try:
            flt = _filter(req)
            since = req.get("since")
            if since is not None and (isinstance(since, bool) or not isinstance(since, int) or not 0 <= since < 2 ** 63):
                raise ValueError("'since' must be a sequence number, 0 up to 2^63 - 1")
        except ValueError as exc:
            await self._send(writer, {"ok": False, "error": str(exc)})
            return False
        follow = bool(req.get("follow", False))
        stream = Stream(flt)
        live_from = self.feed.register(stream)
        last = live_from if since is None else since
        try:
            last = await self._replay(last, live_from if not follow else None, flt, writer)
            if not follow:
                await self._send(writer, {"ok": True, "end": True, "last_seq": last})
                return False
            while True:
                stream.ready.clear()
                items, overflowed = stream.take()
                data, last = _after(items, last)
                if data:
                    writer.write(data)
                    await writer.drain()
                if overflowed:  # this client fell behind: what it missed comes from the store
                    self.catch_ups += 1
                    log.info("a subscriber fell behind after event %d: catching it up from the %s", last,
                             "store" if self.feed.store is not None else "latest events")
                    last = await self._replay(last, None, flt, writer)
                    continue
                if stream.queue:  # more came while this was written
                    continue
                if self._stopping is not None:
                    await self._send(writer, {"ok": True, "end": True, "last_seq": last, "stopped": self._stopping})
                    return True
                stream.go_live(writer, last)
                await stream.ready.wait()  # it fell behind, the client went away, or the daemon stops
                last = stream.last
                stream.writer = None
                if writer.transport.is_closing():
                    return True
        finally:
            self.feed.unregister(stream)

    async def _replay(self, last: int, until: int | None, flt: EventFilter, writer: asyncio.StreamWriter) -> int:
        """Send stored events after ``last`` (up to ``until``, or all); returns the last sent."""
        loop = asyncio.get_running_loop()
        while True:
            batch = await loop.run_in_executor(None, self.feed.replay, last, flt, REPLAY_BATCH)
            lines = []
            done = False
            for item in batch:
                if not item.lost and until is not None and item.seq > until:
                    done = True
                    break
                lines.append(item.line)
                last = max(last, item.seq)
            writer.write(b"".join(lines))
            await writer.drain()
            if done:
                return last
            if len(batch) < REPLAY_BATCH:
                return last

    async def _control(self, req: dict[str, Any]) -> dict[str, Any]:
        return await perform(self.skin, self.submit, req)


def _file_kind(path: Path) -> str:
    """What is at ``path``, in words (for refusing to remove it)."""
    if path.is_symlink():
        return "symbolic link"
    if path.is_dir():
        return "directory"
    return "regular file" if path.is_file() else "file"
