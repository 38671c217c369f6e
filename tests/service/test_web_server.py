"""The dashboard's server without a browser: its WebSocket protocol, its refusals, its assets."""

from __future__ import annotations

import asyncio
import json
import urllib.error
import urllib.request

import aiohttp
import pytest

from skinframe.service.client import Client
from skinframe.service.web import server as web_server
from tests.helpers.common import ONE_PATCH, wait_until
from tests.helpers.daemons import burst_layout, daemon_thread

TOKEN = "a-token-of-the-daemon-0123456789"


class Page:
    """A WebSocket client speaking the page's protocol."""

    def __init__(self, ws: aiohttp.ClientWebSocketResponse) -> None:
        self.ws = ws
        self.messages: list[dict] = []

    async def next(self, kind: str, timeout: float = 10.0) -> dict:
        """The next message of ``kind`` (the others are kept in :attr:`messages`)."""
        async with asyncio.timeout(timeout):
            while True:
                m = await self.ws.receive_json()
                self.messages.append(m)
                if m.get("type") == kind:
                    return m

    async def ask(self, **request) -> dict:
        request.setdefault("id", len(self.messages) + 1)
        await self.ws.send_json(request)
        while True:
            reply = await self.next("reply")
            if reply["id"] == request["id"]:
                return reply


async def open_page(port: int, token: str | None = None, **hello) -> tuple[aiohttp.ClientSession, Page, dict]:
    session = aiohttp.ClientSession()
    ws = await session.ws_connect(f"http://127.0.0.1:{port}/ws")
    await ws.send_json({"op": "hello", "token": token, **hello})
    page = Page(ws)
    return session, page, await page.next("hello")


def served(tmp_path, text: str = ONE_PATCH, **options):
    return daemon_thread(text, tmp_path / "skin.sock", web=("127.0.0.1", 0), token=TOKEN, **options)


@pytest.mark.realtime
def test_without_the_token_the_page_is_read_only_and_with_it_control_is_the_sockets(tmp_path):
    with served(tmp_path) as daemon:
        port = daemon.web.port

        async def scenario() -> None:
            session, page, hello = await open_page(port)
            assert hello["authed"] is False and hello["controls"] is True
            assert hello["layout"]["loops"][0]["patches"] == [{"name": "arm.front", "surface": True, "branch": 0}]
            assert hello["layout"]["limits"]["target_max_c"] == 41
            reply = await page.ask(op="set", patch="arm.front", target_c=29)
            assert reply["ok"] is False and reply["error"].startswith("read-only")
            assert (await page.ask(op="status"))["ok"] is True  # reading is allowed
            await session.close()

            session, page, hello = await open_page(port, token="not-the-token-at-all")
            assert hello["authed"] is False and "wrong token" in hello["refused"]
            assert (await page.ask(op="pause", loop="arm"))["ok"] is False
            await session.close()

            session, page, hello = await open_page(port, token=TOKEN)
            assert hello["authed"] is True
            refused = await page.ask(op="set", patch="arm.front", target_c=50)
            assert refused["ok"] is False and refused["error"] == (
                "target 50 degC for patch 'arm.front' is outside the safety limits 15..41 degC")
            assert (await page.ask(op="set", patch="arm.*", target_c=29.5))["ok"] is True
            assert "no loop named 'leg'" in (await page.ask(op="pause", loop="leg"))["error"]
            assert (await page.ask(op="pause", loop="arm"))["ok"] is True
            state = await page.next("state")
            while not state["loops"]["arm"]["paused"]:
                state = await page.next("state")
            assert (await page.ask(op="resume", loop="arm"))["ok"] is True
            bad = await page.ask(op="set", patch="arm.front", target_c="hot")
            assert "set needs 'patch'" in bad["error"]
            await page.ws.send_str("not json")
            assert (await page.next("reply"))["error"].startswith("malformed request")
            await session.close()

        asyncio.run(scenario())
        assert Client(tmp_path / "skin.sock").status()["loops"]["arm"]["patches"]["arm.front"]["target_c"] == 29.5
        client = Client(tmp_path / "skin.sock")
        # the resume is published in the next tick's publish stage, which a busy machine may hold back
        assert wait_until(lambda: len(list(client.events(since=0, kinds=["control"]))) == 3)
        controls = list(client.events(since=0, kinds=["control"]))
        assert [(e.source, e.action) for e in controls] == [("web", "set"), ("web", "pause"), ("web", "resume")]


@pytest.mark.realtime
def test_a_page_gets_history_and_every_event_once_in_order_and_a_stopped_notice(tmp_path):
    with served(tmp_path, burst_layout(tmp_path / "e.db", per_tick=3)) as daemon:
        port = daemon.web.port
        assert wait_until(lambda: daemon.history.count >= 3 and daemon.skin.bus.last_seq > 50)

        async def scenario() -> tuple[list[int], dict]:
            session, page, hello = await open_page(port, since=0)
            rows = await page.next("rows")
            seqs: list[int] = []
            while len(seqs) < 150:
                seqs += [e["seq"] for e in (await page.next("events"))["events"]]
            await session.close()
            # a page that comes back with what it had gets only what is new
            session, page, hello2 = await open_page(port, since=seqs[-1], run=hello["run"], row=rows["last"])
            more = (await page.next("events"))["events"]
            assert more[0]["seq"] == seqs[-1] + 1
            later = await page.next("rows")
            assert later["loops"]["arm"][0][0] > rows["loops"]["arm"][-1][0]  # t_s: rows after those it had
            await session.close()
            for bad in (-3, 2 ** 70, "12", True):  # a number that cannot be: the recent past instead
                session, page, _ = await open_page(port, since=bad)
                recent = (await page.next("events"))["events"]
                assert recent[0]["seq"] >= 1 and recent[-1]["seq"] <= daemon.skin.bus.last_seq
                await session.close()
            return seqs, rows

        seqs, rows = asyncio.run(scenario())
        assert seqs == list(range(1, len(seqs) + 1))
        columns = daemon.history.loops[0].columns
        assert rows["last"] >= 2 and len(rows["loops"]["arm"][0]) == len(columns)

        async def stopping() -> dict:
            session, page, _ = await open_page(port)
            daemon.scheduler.stop()
            stopped = await page.next("stopped")
            await session.close()
            return stopped
        assert asyncio.run(stopping())["reason"] == "duration reached"


@pytest.mark.realtime
def test_a_page_opened_late_gets_the_history_in_parts_in_order_and_without_a_gap(tmp_path, monkeypatch):
    """Encoding the whole ring at once would hold the GIL for tens of ms: it goes in parts."""
    monkeypatch.setattr(web_server, "ROWS_PER_MESSAGE", 2)
    with served(tmp_path, speed=4.0) as daemon:
        assert wait_until(lambda: daemon.history.count >= 9, 30)

        async def scenario() -> list[dict]:
            session, page, _ = await open_page(daemon.web.port)
            first = await page.next("rows")
            parts = [first]
            while parts[-1]["last"] < first["last"] + 8:  # the rest of the ring, then the live rows
                parts.append(await page.next("rows"))
            await session.close()
            return parts

        parts = asyncio.run(scenario())
    t_col = daemon.history.loops[0].columns.index("t_s")
    times = [row[t_col] for part in parts for row in part["loops"]["arm"]]
    assert all(1 <= len(part["loops"]["arm"]) <= 2 for part in parts[:4])  # in parts of ROWS_PER_MESSAGE
    steps = [b - a for a, b in zip(times, times[1:])]
    # from the run's start, a row a second in order: none twice, none missing (a busy machine's
    # late tick may move a row by a tick, never by a second)
    assert times[0] == 0.0 and all(0.99 < step < 1.99 for step in steps), times
    lasts = [part["last"] for part in parts]
    assert lasts == sorted(lasts) and len(set(lasts)) == len(lasts)


@pytest.mark.realtime
def test_assets_metrics_and_refusals_over_http(tmp_path):
    with served(tmp_path) as daemon:
        base = f"http://127.0.0.1:{daemon.web.port}"
        page = urllib.request.urlopen(base + "/", timeout=5).read().decode()
        assert 'src="static/app.js"' in page and "cdn" not in page.lower()
        for name, kind in (("app.js", "text/javascript"), ("app.css", "text/css")):
            with urllib.request.urlopen(f"{base}/static/{name}", timeout=5) as reply:
                assert reply.headers["Content-Type"].startswith(kind) and len(reply.read()) > 1000
        with pytest.raises(urllib.error.HTTPError, match="404"):
            urllib.request.urlopen(base + "/static/../server.py", timeout=5)
        metrics = urllib.request.urlopen(base + "/metrics", timeout=5).read().decode()
        assert "skinframe_patch_target_celsius" in metrics

        async def cross_origin() -> int:
            async with aiohttp.ClientSession() as session:
                try:
                    await session.ws_connect(f"{base}/ws", headers={"Origin": "http://evil.example"})
                except aiohttp.WSServerHandshakeError as exc:
                    return exc.status
            return 200
        assert asyncio.run(cross_origin()) == 403

        async def no_hello() -> dict:
            async with aiohttp.ClientSession() as session:
                ws = await session.ws_connect(f"{base}/ws")
                await ws.send_json({"op": "set", "patch": "*", "target_c": 20})
                return json.loads((await ws.receive()).data)
        assert "the first message must be" in asyncio.run(no_hello())["error"]


def _hello_frame(payload: bytes) -> bytes:
    """A masked WebSocket text frame, as a client sends it (RFC 6455: the mask may be zero)."""
    assert len(payload) < 126
    return bytes([0x81, 0x80 | len(payload)]) + b"\0\0\0\0" + payload


@pytest.mark.realtime
def test_a_page_that_stops_reading_is_closed_and_no_other_page_waits_for_it(tmp_path):
    import base64
    import socket as sockets
    with served(tmp_path, burst_layout(tmp_path / "e.db", per_tick=200)) as daemon:
        daemon.web.page_buffer = 64 * 1024
        port = daemon.web.port
        stalled = sockets.socket()
        stalled.setsockopt(sockets.SOL_SOCKET, sockets.SO_RCVBUF, 4096)  # a page that reads nothing
        stalled.connect(("127.0.0.1", port))
        key = base64.b64encode(b"0123456789abcdef").decode()
        stalled.sendall(f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                        f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n".encode()
                        + _hello_frame(b'{"op": "hello"}'))
        assert wait_until(lambda: len(daemon.web.pages) == 1)

        async def reading() -> list[int]:  # meanwhile a page that reads gets everything, in order
            session, page, _ = await open_page(port, since=daemon.skin.bus.last_seq)
            seqs: list[int] = []
            while len(seqs) < 3000:
                seqs += [e["seq"] for e in (await page.next("events", timeout=20))["events"]]
            await session.close()
            return seqs
        seqs = asyncio.run(reading())
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
        assert wait_until(lambda: len(daemon.web.pages) == 0, 20), "the page that reads nothing was never closed"
        stalled.close()
