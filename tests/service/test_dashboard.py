"""The dashboard in a real browser (headless Chromium): live charts, events, the skin view,
controls and their refusals, read-only pages, and a page that outlives its daemon."""

from __future__ import annotations

import os
import shutil
import signal
import statistics
import struct
import time

import pytest

from skinframe.events.store import EventStore
from tests.helpers.browser import chromium
from tests.helpers.common import free_port, wait_until
from tests.helpers.daemons import burst_layout, daemon_thread, fail_with_stderr, start_daemon
from tests.service.test_history import TWO_BRANCHES

TOKEN = "a-token-of-the-daemon-0123456789"
GRASP = "scenario:\n  touches: [{patch: arm.front, onset_s: 60, duration_s: 30, kind: grasp}]\n"
pytestmark = [pytest.mark.realtime, pytest.mark.browser]


def by_id(name: str) -> str:
    """A selector for an element id with dots in it (patch names have them)."""
    return f'[id="{name}"]'


def png_size(path) -> tuple[int, int]:
    header = path.read_bytes()[:24]
    assert header[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", header[16:24])


def test_the_dashboard_shows_the_skin_live_and_its_controls_act_as_the_socket_does(tmp_path):
    # skins of their own: the browser tests run beside the real-time ones, whose skins are 'test'
    text = TWO_BRANCHES.replace("skin: test", "skin: dashboard") + GRASP
    with chromium() as browser, daemon_thread(text, tmp_path / "skin.sock", speed=4,
                                              web=("127.0.0.1", 0), token=TOKEN) as daemon:
        url = daemon.web.url
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        errors: list = []
        page.on("pageerror", errors.append)
        opened_ms = time.time() * 1000
        page.goto(url + "#token=" + TOKEN)
        # live data within 2 s: rows arrive, the figures fill in, the chart has ink on it
        page.wait_for_function("skinframe.lastRow >= 1 && "
                               "document.getElementById('figures-arm').textContent.includes('tank')", timeout=2000)
        first_row = page.evaluate("skinframe.lastRow")
        page.wait_for_function(f"skinframe.lastRow > {first_row}", timeout=5000)  # and it goes on
        inked = page.evaluate("""() => {
            const c = document.getElementById('temps-arm');
            const data = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
            let n = 0; for (let i = 3; i < data.length; i += 4) if (data[i] > 0) n++; return n; }""")
        assert inked > 2000
        assert page.text_content("#access") == "controls enabled"

        # a trip: a banner while it lasts, the fault marked in the event list, cleared from the page
        # (a busy machine may have tripped the loop already, at start-up: this clears that too)
        skin = daemon.skin
        daemon.scheduler.submit(lambda: skin.trip_all(skin.clock.now(), "test", "tripped by the test")).result(5)
        page.wait_for_selector("#banner:not([hidden])", timeout=5000)
        assert page.text_content("#banner").startswith("loop arm is tripped (held safe): ")
        page.wait_for_selector("#event-rows .event.fault:has-text('TRIP')", timeout=5000)
        page.click(by_id("clear-arm"))
        page.wait_for_function("document.getElementById('reply-arm').textContent === 'Clear trip: done'",
                               timeout=5000)
        page.wait_for_selector("#banner", state="hidden", timeout=5000)

        # the grasp: a contact row in the event list, and its patch flashed in the skin view
        page.wait_for_selector("#event-rows .event.contact:has-text('arm.front')", timeout=40000)
        assert "flash" in page.get_attribute(by_id("patch-arm.front"), "class")

        # a safe target changes the daemon's; an unsafe one is refused, with the limit shown
        page.fill(by_id("glob-arm"), "arm.front")
        page.fill(by_id("target-arm"), "29")
        page.click(by_id("set-arm"))
        page.wait_for_function("document.getElementById('reply-arm').textContent === 'Set: done'", timeout=5000)
        assert wait_until(lambda: daemon.skin.loops[0].target[0] == 29.0)
        page.fill(by_id("target-arm"), "50")
        page.click(by_id("set-arm"))
        page.wait_for_function("document.getElementById('reply-arm').textContent.includes('refused')", timeout=5000)
        assert page.text_content(by_id("reply-arm")) == (
            "Set refused: target 50 degC for patch 'arm.front' is outside the safety limits 15..41 degC")
        assert daemon.skin.loops[0].target[0] == 29.0

        # the filters hide what does not match
        page.select_option("#event-kind", "control")
        assert page.locator("#event-rows .event.contact:visible").count() == 0
        page.wait_for_selector("#event-rows .event.control:has-text('web: target 29 degC for arm.front')",
                               timeout=5000)
        page.select_option("#event-kind", "")

        # the latency of an event, published on the bus -> in the page's DOM
        latencies = page.evaluate(f"""skinframe.events
            .filter(e => e.wall_t * 1000 > {opened_ms} && skinframe.seen[e.seq])
            .map(e => skinframe.seen[e.seq] - e.wall_t * 1000)""")
        assert latencies
        print(f"\nevent -> DOM latency over {len(latencies)} events: p50 {statistics.median(latencies):.0f} ms, "
              f"max {max(latencies):.0f} ms")

        shot = tmp_path / "dashboard.png"
        page.screenshot(path=str(shot), full_page=True)
        width, height = png_size(shot)
        assert width == 1400 and height >= 900 and shot.stat().st_size > 40_000
        if os.environ.get("SKINFRAME_DOCS_SCREENSHOT"):  # how docs/guide/dashboard.png is made
            shutil.copyfile(shot, os.environ["SKINFRAME_DOCS_SCREENSHOT"])

        # without the token: every control is disabled, and the page says why
        viewer = browser.new_page()
        viewer.goto(url)
        viewer.wait_for_function("skinframe.connected", timeout=5000)
        assert "read-only" in viewer.text_content("#access")
        controls = viewer.locator("[data-control]")
        assert controls.count() == 6 and all(controls.nth(i).is_disabled() for i in range(controls.count()))
        assert not errors, errors


def test_a_page_outlives_its_daemon_reconnects_and_misses_no_stored_event(tmp_path):
    db = tmp_path / "events.db"
    layout = tmp_path / "layout.yaml"
    layout.write_text(burst_layout(db, per_tick=2, skin="dashboard-restart"), encoding="utf-8")
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN)
    port = free_port()
    args = ("--socket", str(tmp_path / "skin.sock"), "--web", f"127.0.0.1:{port}", "--token-file", str(token_file))
    with chromium() as browser:
        first = start_daemon(layout, *args)
        second = None
        try:
            page = browser.new_page()
            deadline = time.monotonic() + 30
            while True:  # the daemon takes a moment to listen
                try:
                    page.goto(f"http://127.0.0.1:{port}/")
                    break
                except Exception:
                    if time.monotonic() > deadline or first.poll() is not None:
                        fail_with_stderr(first, "the dashboard never answered")
                    time.sleep(0.2)
            page.wait_for_function("skinframe.lastSeq >= 20", timeout=15000)
            run = page.evaluate("skinframe.run")
            first.send_signal(signal.SIGKILL)
            first.wait(10)
            page.wait_for_function("document.getElementById('connection').dataset.state === 'reconnecting'",
                                   timeout=15000)
            time.sleep(1.5)
            second = start_daemon(layout, *args)
            page.wait_for_function(f"skinframe.connected && skinframe.run !== '{run}'", timeout=30000)
            seen_then = page.evaluate("skinframe.lastSeq")
            page.wait_for_function(f"skinframe.lastSeq >= {seen_then} + 20", timeout=15000)
            reconnects = page.evaluate("skinframe.reconnects")
            time.sleep(1.0)
            assert page.evaluate("skinframe.reconnects") == reconnects  # no reconnect loop
            second.send_signal(signal.SIGTERM)
            assert second.wait(15) == 0
            page.wait_for_function("document.getElementById('connection').dataset.state !== 'live'", timeout=10000)
            shown = page.evaluate("skinframe.events.map(e => e.seq)")
        finally:
            for host in (first, second):
                if host is not None and host.poll() is None:
                    host.kill()
                    host.wait(10)
    stored = [seq for seq, _ in EventStore(db).lines(0, None, 10_000)]
    assert shown == stored  # every stored event, once, in order, across the restart
    assert len(stored) > 40 and stored != list(range(stored[0], stored[0] + len(stored)))  # the restart's gap
