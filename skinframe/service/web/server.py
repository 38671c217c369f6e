"""The dashboard's server (``skinframe run --web``): one page, its assets, ``/metrics``, and a
WebSocket per open page, on the endpoint's event loop.

aiohttp serves it: one library for HTTP and WebSockets on asyncio, which the endpoint
already runs, with no build step and no other dependency of its own.

The WebSocket, one JSON object per message. The page sends ``{"op": "hello", "since": N,
"run": ID, "row": R, "token": T}`` first (each may be null): the server answers ``hello``
(the layout, the limits, whether the token was right), then the history rows after ``R``
(all of them when ``run`` is not this daemon's run), the events after ``N`` (from the store,
so a page that reconnects after a restart misses nothing the store holds), and from then
on, live:

- ``{"type": "events", "events": [...]}`` as soon as they are stored (the wire format of
  ``skinframe events``);
- ``{"type": "rows", "last": R, "loops": {loop: [row, ...]}}`` and ``{"type": "state",
  "loops": {loop: {...}}}`` at most ``rate_hz`` times a second, only what changed;
- ``{"type": "reply", "id": K, "ok": ..., "error": ...}`` for each control request
  ``{"op": "set" | "pause" | "resume" | "clear", "id": K, ...}``, which is refused without the
  token, and otherwise exactly as the socket API refuses it;
- ``{"type": "stopped", "reason": ...}`` when the daemon stops.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import logging
import math
import os
import socket
from importlib import resources
from typing import Any

import numpy as np

from skinframe.errors import SkinframeError
from skinframe.events.bus import EventFilter, EventsLost

from ..control import Submit, jsonable, perform
from ..history import SkinHistory

log = logging.getLogger("skinframe.service.web")

try:
    from aiohttp import WSMsgType, web
except ImportError:  # pragma: no cover - checked by require_aiohttp
    web = None  # type: ignore[assignment]

INSTALL_HINT = "install the extra: pip install 'skinframe[web]'"
STATIC = ("index.html", "app.js", "app.css")
CONTENT_TYPES = {".html": "text/html", ".js": "text/javascript", ".css": "text/css"}
RECENT_EVENTS = 500
"""Events a page gets on its first load (it asks for more with ``since``)."""
DEFAULT_RATE_HZ = 4.0
MAX_MESSAGE = 64 * 1024
ROWS_PER_MESSAGE = 60
"""Rows of history in one message (a minute at 1 s): a page opening late gets the ring in parts."""
EVENT_BATCH = 1000
PAGE_BUFFER = 1024 * 1024
"""Bytes a page's connection may hold unsent before it is closed (it reconnects and catches up)."""
PAGE_SOCKET_BUFFER = 256 * 1024
"""The kernel's send buffer of a page's socket (a dashboard needs a few kB a second)."""


def require_aiohttp() -> None:
    """Raise a clear error when aiohttp is not installed."""
    if web is None:
        raise RuntimeError(f"the dashboard needs aiohttp ({INSTALL_HINT})")


def _asset(name: str) -> bytes:
    return resources.files("skinframe.service.web").joinpath("static", name).read_bytes()


def _rows_json(rows: np.ndarray) -> list[list[float | None]]:
    """Rows with 3 decimals, NaN as null."""
    rounded = np.round(rows, 3)
    return [[None if not math.isfinite(v) else v for v in row] for row in rounded.tolist()]


def _number_of(event: Any) -> int:
    """An event's number; a notice of lost events stands at the last number it covers."""
    return event.last_seq if isinstance(event, EventsLost) else event.seq


def _events_message(lines: list[bytes]) -> bytes:
    return b'{"type":"events","events":[' + b",".join(_clean_line(x) for x in lines) + b"]}"


def _clean_line(line: bytes) -> bytes:
    """An event line as strict JSON (the wire format writes NaN, which browsers refuse)."""
    line = line.rstrip(b"\n")
    if b"NaN" in line or b"Infinity" in line:
        return json.dumps(jsonable(json.loads(line)), separators=(",", ":")).encode()
    return line


def layout_summary(skin: Any) -> dict[str, Any]:
    """The skin's loops, branches and patches as the page draws them, and the safety limits."""
    safety = skin.layout.safety
    loops = []
    for lr in skin.loops:
        spec = lr.spec
        loops.append({
            "name": spec.name,
            "branches": [{"name": b.name, "patches": list(b.patches)} for b in spec.branches],
            "patches": [{"name": p.name, "surface": p.surface is not None, "branch": p.branch} for p in spec.patches],
        })
    return {"skin": skin.layout.skin, "loops": loops,
            "limits": {"target_min_c": safety.target_min_c, "target_max_c": safety.target_max_c,
                       "cover_max_c": safety.cover_max_c, "cover_min_c": safety.cover_min_c}}


async def _until_closed(work: Any) -> None:
    """Run a page's feeding task until its connection closes (which ends it quietly)."""
    try:
        await work
    except ConnectionError:
        pass


class Page:
    """One open page: its WebSocket, what it has been sent, and the tasks feeding it."""

    def __init__(self, ws: Any, authed: bool, transport: Any) -> None:
        self.ws = ws
        self.authed = authed
        self.transport = transport
        self.row = -1
        self.state: dict[str, Any] = {}
        self.last = 0
        """The last event number sent to the page (or a lost notice's last number)."""
        self.catching: asyncio.Task | None = None
        """Set while the page is sent what the store holds after :attr:`last`; live events wait."""
        self.lock = asyncio.Lock()

    async def send(self, obj: dict[str, Any] | bytes) -> None:
        data = obj if isinstance(obj, bytes) else json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
        async with self.lock:  # bytes as a text frame: no decoding to str and encoding back
            await self.ws.send_frame(data, WSMsgType.TEXT)


class WebServer:
    """Serves the dashboard on ``host:port`` (port 0: any free one; :attr:`port` says which).

    :param feed: the endpoint's :class:`~skinframe.service.endpoint.EventFeed`.
    :param token: the daemon's token; without one every page is read-only.
    :param rate_hz: how often a page is sent new rows and state.
    :param metrics: a :class:`~skinframe.service.metrics.Metrics` to serve on ``/metrics``.
    """

    def __init__(self, skin: Any, submit: Submit, feed: Any, history: SkinHistory, *, host: str = "127.0.0.1",
                 port: int = 0, token: str | None = None, rate_hz: float = DEFAULT_RATE_HZ,
                 metrics: Any = None) -> None:
        require_aiohttp()
        if not rate_hz > 0:
            raise ValueError(f"--web-rate must be above 0 (got {rate_hz})")
        self.skin = skin
        self.submit = submit
        self.feed = feed
        self.history = history
        self.host = host
        self.requested_port = port
        self.port: int | None = None
        self.token = token
        self.rate_hz = rate_hz
        self.metrics = metrics
        self.page_buffer = PAGE_BUFFER
        self.pages: set[Page] = set()
        self._runner: Any = None
        self._live: Any = None
        self._rows_last = -1
        self._rows_messages: dict[int, bytes] = {}  # rows after row R, as sent: R -> message
        self._broadcaster: asyncio.Task | None = None
        self._stopping: str | None = None
        self._layout = layout_summary(skin)

    # --- life -------------------------------------------------------------------------

    async def start(self) -> None:
        app = web.Application(client_max_size=MAX_MESSAGE)
        app.router.add_get("/", self._index)
        app.router.add_get("/static/{name}", self._static)
        app.router.add_get("/ws", self._websocket)
        app.router.add_get("/metrics", self._metrics)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.requested_port)
        try:
            await site.start()
        except OSError as exc:
            await self._runner.cleanup()
            why = os.strerror(exc.errno) if exc.errno else str(exc)
            raise SkinframeError(f"--web {self.host}:{self.requested_port}: {why}") from None
        self.port = site._server.sockets[0].getsockname()[1]  # type: ignore[union-attr]
        from ..endpoint import Stream  # the socket's own subscriber queue, fed the same way
        self._live = Stream(EventFilter("*", None, None, None))
        self.feed.register(self._live)
        self._broadcaster = asyncio.create_task(self._broadcast())

    async def stop(self, reason: str) -> None:
        self._stopping = reason
        if self._broadcaster is not None:
            self._broadcaster.cancel()
            self.feed.unregister(self._live)
        await asyncio.gather(*(self._say_stopped(page, reason) for page in list(self.pages)))
        if self._runner is not None:
            await self._runner.cleanup()

    @staticmethod
    async def _say_stopped(page: Page, reason: str) -> None:
        """Tell ``page`` the daemon stops, and close it; a page that does not answer within a
        second is dropped."""
        try:
            await asyncio.wait_for(page.send({"type": "stopped", "reason": reason}), 1.0)
            await asyncio.wait_for(page.ws.close(), 1.0)
        except (asyncio.TimeoutError, ConnectionError):
            if page.transport is not None:
                page.transport.abort()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    # --- plain HTTP ---------------------------------------------------------------------

    async def _index(self, request: Any) -> Any:
        return web.Response(body=_asset("index.html"), content_type="text/html",
                            headers={"Cache-Control": "no-store"})

    async def _static(self, request: Any) -> Any:
        name = request.match_info["name"]
        if name not in STATIC:
            raise web.HTTPNotFound()
        suffix = name[name.rindex("."):]
        return web.Response(body=_asset(name), content_type=CONTENT_TYPES[suffix],
                            headers={"Cache-Control": "no-store"})

    async def _metrics(self, request: Any) -> Any:
        if self.metrics is None:
            raise web.HTTPNotFound(text="metrics are not served (skinframe[web] has prometheus-client)")
        body = await asyncio.get_running_loop().run_in_executor(None, self.metrics.text)
        return web.Response(body=body, headers={"Content-Type": "text/plain; version=0.0.4; charset=utf-8"})

    # --- one page ---------------------------------------------------------------------------

    def _same_origin(self, request: Any) -> bool:
        """A browser's WebSocket from another site's page carries that site's Origin: refused."""
        origin = request.headers.get("Origin")
        if origin is None:
            return True
        return origin.split("://", 1)[-1] == request.host

    async def _websocket(self, request: Any) -> Any:
        if not self._same_origin(request):
            raise web.HTTPForbidden(text="cross-origin WebSocket refused")
        # uncompressed: deflating every message for every page costs the daemon more than the
        # few kB a second it would save
        # writer_limit above PAGE_BUFFER: a send never waits for a page (one that lags is closed first)
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=MAX_MESSAGE, compress=False,
                                   writer_limit=4 * PAGE_BUFFER)
        await ws.prepare(request)
        raw = request.transport.get_extra_info("socket") if request.transport is not None else None
        if raw is not None:  # a page that stops reading shows soon, holding little of the kernel's memory
            raw.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, PAGE_SOCKET_BUFFER)
        tasks: list[asyncio.Task] = []
        page: Page | None = None
        try:
            hello = await ws.receive_json(timeout=10)
            if not isinstance(hello, dict) or hello.get("op") != "hello":
                await ws.send_json({"type": "error", "error": "the first message must be {\"op\": \"hello\"}"})
                return ws
            token = hello.get("token")
            authed = bool(self.token) and isinstance(token, str) and \
                hmac.compare_digest(token.encode(), self.token.encode())  # type: ignore[union-attr]
            page = Page(ws, authed, request.transport)
            run = self.skin.bus.run_id
            await page.send({"type": "hello", "run": run, "authed": authed, "controls": bool(self.token),
                             "layout": self._layout, "rate_hz": self.rate_hz, "step_s": self.history.step_s,
                             "window_s": self.history.window_s,
                             "columns": {h.name: list(h.columns) for h in self.history.loops},
                             **({"refused": "wrong token: the page is read-only"} if token and not authed else {})})
            if hello.get("run") == run and isinstance(hello.get("row"), int):
                page.row = hello["row"]
            since = hello.get("since")
            if isinstance(since, bool) or not isinstance(since, int) or not 0 <= since < 2 ** 63:
                # the recent past: from the store, or this run's own (a ring holds no earlier run)
                floor = 0 if self.feed.store is not None else self.feed.run_first_seq - 1
                since = max(self.feed.last_seq - RECENT_EVENTS, floor)
            await self._send_rows(page)
            page.last = since
            self._catch_up(page)  # then the live events, from the broadcast (from now on)
            self.pages.add(page)
            tasks = [asyncio.create_task(_until_closed(self._updates(page)))]
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                await self._request(page, msg.data)
        except (asyncio.TimeoutError, ValueError, TypeError):
            pass  # no hello, or no JSON: the page is closed
        except ConnectionError:
            pass
        finally:
            for task in tasks:
                task.cancel()
            if page is not None:
                self.pages.discard(page)
                if page.catching is not None:
                    page.catching.cancel()
            await ws.close()
        return ws

    async def _request(self, page: Page, data: str) -> None:
        try:
            req = json.loads(data)
            if not isinstance(req, dict) or not isinstance(req.get("op"), str):
                raise ValueError("expected an object with an 'op'")
        except (ValueError, RecursionError) as exc:
            await page.send({"type": "reply", "id": None, "ok": False, "error": f"malformed request: {exc}"})
            return
        rid = req.get("id")
        if not isinstance(rid, (int, str)) or isinstance(rid, bool):
            rid = None
        if req["op"] != "status" and not page.authed:
            reply = {"ok": False, "error": "read-only: open the page with the daemon's token "
                                           "(http://HOST:PORT/#token=...) to use the controls"}
        else:
            reply = await perform(self.skin, self.submit, req, who="web")
        await page.send({"type": "reply", "id": rid, "op": req["op"], **reply})

    async def _send_rows(self, page: Page) -> None:
        """Send ``page`` the rows after its last; pages at the same row share one message.

        A page that opens gets the ring's 20 minutes in messages of ``ROWS_PER_MESSAGE`` rows,
        the loop let run between them: encoding JSON holds the GIL until it is done (20 ms
        for the whole ring of a skin of 20 patches), and the tick would wait for it."""
        last = self.history.count - 1
        if last == page.row:
            return
        if self._rows_last != last:
            self._rows_last, self._rows_messages = last, {}
        data = self._rows_messages.get(page.row)
        if data is not None:
            page.row = last
            await page.send(data)
            return
        last, loops = self.history.rows_since(page.row)
        count = len(next(iter(loops.values()))) if loops else 0
        for start in range(0, max(count, 1), ROWS_PER_MESSAGE):
            end = min(start + ROWS_PER_MESSAGE, count)
            chunk_last = last - (count - end)
            data = json.dumps({"type": "rows", "last": chunk_last,
                               "loops": {name: _rows_json(rows[start:end]) for name, rows in loops.items()}},
                              separators=(",", ":"), allow_nan=False).encode()
            if count <= ROWS_PER_MESSAGE and last == self._rows_last:
                self._rows_messages[page.row] = data
            page.row = chunk_last
            await page.send(data)
            if end < count:
                await asyncio.sleep(0)

    async def _updates(self, page: Page) -> None:
        period = 1.0 / self.rate_hz
        while not page.ws.closed:
            await self._send_rows(page)
            _, flags = self.history.latest()
            state = {name: {"tripped": f.tripped, "paused": f.paused, "trips": f.trips} for name, f in flags.items()}
            changed = {name: v for name, v in state.items() if page.state.get(name) != v}
            if changed:
                page.state.update(changed)
                await page.send({"type": "state", "loops": changed})
            await asyncio.sleep(period)

    # --- events: one broadcast for every page ---------------------------------------------

    async def _broadcast(self) -> None:
        """Send each stored chunk to every page that is caught up, as one message built once.

        A page that is not caught up (it just opened, or a chunk would leave a gap after its
        last event) is sent what the store holds first (:meth:`_catch_up`); the broadcast
        skips it meanwhile. A page whose connection holds more than ``PAGE_BUFFER`` bytes
        unsent is closed: it reconnects and catches up from the store.
        """
        stream = self._live
        while True:
            await stream.ready.wait()
            stream.ready.clear()
            items, overflowed = stream.take()
            if not items and not overflowed:
                continue
            numbers = [_number_of(e) for e, _ in items]
            lines = [line for _, line in items]
            shared: bytes | None = None
            for page in list(self.pages):
                if page.catching is not None or page.ws.closed:
                    continue
                if overflowed or numbers[0] > page.last + 1:  # a gap: the store fills it
                    self._catch_up(page)
                    continue
                if numbers[0] == page.last + 1:
                    if shared is None:
                        shared = _events_message(lines)
                    data = shared
                else:  # some of it was sent already (by a catch-up)
                    data = _events_message([x for x, n in zip(lines, numbers) if n > page.last])
                page.last = max(page.last, numbers[-1])
                if page.transport is not None and page.transport.get_write_buffer_size() > self.page_buffer:
                    log.info("a dashboard page does not read its events: dropping it (it catches up on reconnect)")
                    page.transport.abort()  # not a closing handshake: the page reads nothing
                    continue
                try:
                    await page.send(data)
                except ConnectionError:
                    pass

    def _catch_up(self, page: Page) -> None:
        """Start sending ``page`` what the store (or the ring) holds after its last event."""
        if page.catching is None:
            page.catching = asyncio.create_task(_until_closed(self._replay(page)))

    async def _replay(self, page: Page) -> None:
        loop = asyncio.get_running_loop()
        flt = self._live.filter
        try:
            while True:
                batch = await loop.run_in_executor(None, self.feed.replay, page.last, flt, EVENT_BATCH)
                fresh = [item for item in batch if item.seq > page.last]
                if fresh:
                    page.last = max(item.seq for item in fresh)
                    await page.send(_events_message([item.line for item in fresh]))
                # caught up when the store has nothing newer than what the page has (checked on
                # this loop, where the broadcast runs: nothing can come in between)
                if len(batch) < EVENT_BATCH and self.feed.last_seq <= page.last:
                    return
        finally:
            page.catching = None


