"""``skinframe bench web``: what the dashboard and the metrics cost the tick, how fast an event
reaches an open page, and whether a page left open stays flat.

The forearm (8 patches, its own observer and scenario) runs in real time in this process,
beside a one-patch probe loop whose observer publishes 10 events a second (the events whose
latency is measured). Two runs of the same layout, then rounds on one daemon:

1. **baseline**: the daemon alone (its socket and store, nothing else);
2. **web**: the same with ``--web`` and ``--metrics``, ``--pages`` pages open in headless
   Chromium (the system's, driven by Playwright), ``/metrics`` scraped every second;
3. **interleaved**: one daemon with ``--web`` and ``--metrics``, in rounds of a window with no
   page and no scrape, then a window with the pages open and the scraper on (the pages are
   opened and connected before the window starts). Each condition's tick times are pooled
   over the rounds, so that a machine whose speed drifts over the minutes weighs on both
   alike: this is the with/without comparison of the tick.

Reported: tick p50/p99/max and overruns of each run; the event latency (published on the
bus -> row in the page's DOM, on the shared wall clock) p50/p99 over every page; per page, its
JavaScript heap and DOM node count after a forced garbage collection, sampled every minute
(first, last, largest); and reconnects (0 expected). Needs ``skinframe[web]``, playwright and
Chromium at /usr/bin/chromium.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from skinframe.config.reader import parse_layout
from skinframe.engine.clocks import RealTimeClock
from skinframe.plugin.manager import load_plugins
from skinframe.service.daemon import Daemon

from .sim import machine

TOKEN = "bench-web-token-0123456789abcdef"
PROBE_EVENTS_PER_TICK = 1
CHROMIUM = "/usr/bin/chromium"
# the flags a headless Chromium needs on a closed network (the dashboard tests use them too)
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def bench_layout(folder: Path) -> str:
    """The forearm with a probe loop publishing 10 events a second, and an event store."""
    doc = yaml.safe_load(resources.files("skinframe.examples").joinpath("forearm.yaml").read_text())
    doc["skin"] = "bench-web"
    doc["plugins"] = ["skinframe.lab.bench.burst"]
    doc["devices"]["probe"] = {"kind": "sim", "seed": 5}
    doc["loops"]["probe"] = {
        "actuator": "probe", "peltier": {"min_c": 10, "max_c": 40}, "pump": {"flow_ml_min": 300},
        "controller": {"kind": "bangbang", "period_s": 1.0}, "sensors": {"tank": "probe/ch0"},
        "observer": {"kind": "event-burst", "per_tick": PROBE_EVENTS_PER_TICK},
        "patches": [{"name": "probe.front", "valve": 0, "sensors": {"pipe": "probe/ch1"}, "target_c": 30}]}
    doc["sinks"] = {"store": {"kind": "sqlite", "path": str(folder / "events.db")}}
    return yaml.safe_dump(doc, sort_keys=False)


def _tick_figures(daemon: Daemon) -> dict[str, float]:
    assert daemon.scheduler is not None
    stats = daemon.scheduler.tick_time
    return {"p50_ms": stats.percentile(50) * 1e3, "p99_ms": stats.percentile(99) * 1e3, "max_ms": stats.max_s * 1e3,
            "ticks": stats.count, "overruns": daemon.scheduler.overruns}


class Running:
    """A daemon ticking in real time in a thread of this process."""

    def __init__(self, text: str, folder: Path, web: bool) -> None:
        layout = parse_layout(text)
        self.daemon = Daemon(layout, load_plugins(layout.plugins), RealTimeClock(layout.tick_s), serve=True,
                             socket=folder / f"{'web' if web else 'base'}.sock", token=TOKEN,
                             web=("127.0.0.1", 0) if web else None, metrics=("127.0.0.1", 0) if web else None)
        self.errors: list[BaseException] = []
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 30
        while not self.daemon.ready.is_set():
            if self.errors or time.monotonic() > deadline:
                raise RuntimeError(f"the daemon did not start: {self.errors[:1]}")
            time.sleep(0.05)

    def _run(self) -> None:
        try:
            self.daemon.run(math.inf)
        except BaseException as exc:
            self.errors.append(exc)

    def stop(self) -> dict[str, float]:
        assert self.daemon.scheduler is not None
        self.daemon.scheduler.stop()
        self.thread.join(30)
        return _tick_figures(self.daemon)


SCRAPER = """
import signal, sys, time, urllib.request
ok = failed = 0
def done(*_):
    print(ok, failed, flush=True)
    sys.exit(0)
signal.signal(signal.SIGTERM, done)
while True:
    try:
        with urllib.request.urlopen(sys.argv[1], timeout=5) as reply:
            reply.read()
        ok += 1
    except OSError:
        failed += 1
    time.sleep(1.0)
"""


def _cores() -> tuple[set[int], set[int]] | None:
    """(the daemon's core, everything else's) on a machine of two cores or more, else None."""
    cores = sorted(os.sched_getaffinity(0))
    return ({cores[0]}, set(cores[1:])) if len(cores) >= 2 else None


def _collect(pages: list[Any], last_seen: list[int], latencies: list[float]) -> None:
    """The latency of every event each page showed since the last call."""
    for i, page in enumerate(pages):
        got = page.evaluate(f"""skinframe.events.filter(e => e.seq > {last_seen[i]} && skinframe.seen[e.seq]
                                && e.kind === 'contact').map(e => [e.seq, skinframe.seen[e.seq] - e.wall_t * 1000])""")
        if got:
            last_seen[i] = max(seq for seq, _ in got)
            latencies.extend(ms for _, ms in got)


def _memory(cdp: Any) -> tuple[float, int]:
    cdp.send("HeapProfiler.collectGarbage")
    metrics = {m["name"]: m["value"] for m in cdp.send("Performance.getMetrics")["metrics"]}
    return metrics["JSHeapUsedSize"] / 1e6, int(metrics["Nodes"])


def _open_pages(browser: Any, url: str, pages: int) -> list[Any]:
    """``pages`` pages of the dashboard at ``url``, with the token, each connected and showing rows."""
    opened = [browser.new_page(viewport={"width": 1400, "height": 900}) for _ in range(pages)]
    for page in opened:
        page.goto(url + "#token=" + TOKEN)
    for page in opened:
        page.wait_for_function("skinframe.connected && skinframe.lastRow >= 0", timeout=10000)
    return opened


def _start_scraper(port: int, others: set[int] | None) -> subprocess.Popen[str]:
    """Prometheus's part: a process scraping ``/metrics`` every second (on ``others``' cores)."""
    return subprocess.Popen([sys.executable, "-c", SCRAPER, f"http://127.0.0.1:{port}/metrics"],
                            stdout=subprocess.PIPE, text=True,
                            preexec_fn=(lambda: os.sched_setaffinity(0, others)) if others else None)


def _percentiles_ms(samples: list[float]) -> str:
    ms = np.array(samples) * 1e3
    return f"p50 {np.percentile(ms, 50):.2f} ms, p99 {np.percentile(ms, 99):.2f} ms, max {ms.max():.1f} ms"


def _interleaved(text: str, folder: Path, rounds: int, window_s: float, pages: int,
                 pinned: tuple[set[int], set[int]] | None) -> tuple[list[float], list[float]]:
    """Tick times (s) without and with the pages and the scrape, pooled over ``rounds`` of
    one window each, on one daemon serving the dashboard and metrics throughout."""
    from playwright.sync_api import sync_playwright

    others = pinned[1] if pinned else None
    if pinned:
        os.sched_setaffinity(0, pinned[0])  # the daemon's threads on its core, as in the runs before
    served = Running(text, folder, web=True)
    if others:
        os.sched_setaffinity(0, others)
    daemon, scheduler = served.daemon, served.daemon.scheduler
    assert daemon.web is not None and daemon.metrics is not None and scheduler is not None
    samples = scheduler.tick_time.samples
    without: list[float] = []
    loaded: list[float] = []

    def window(into: list[float]) -> list[float]:
        first = len(samples)
        time.sleep(window_s)
        got = samples[first:]
        into.extend(got)
        return got

    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
            for k in range(rounds):
                alone = window(without)
                opened = _open_pages(browser, daemon.web.url, pages)
                scraper = _start_scraper(daemon.metrics.port, others)
                watched = window(loaded)
                scraper.terminate()
                scraper.communicate(timeout=10)
                for page in opened:
                    page.close()
                print(f"  round {k + 1} of {rounds}: without {_percentiles_ms(alone)}; "
                      f"with {_percentiles_ms(watched)}", flush=True)
            browser.close()
    finally:
        served.stop()
    return without, loaded


def run(quick: bool = False, minutes: float | None = None, pages: int = 5) -> int:
    """Run the baseline, the web run and the interleaved rounds; print the figures."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        print("bench web needs playwright (pip install playwright) and Chromium at /usr/bin/chromium")
        return 2
    if not Path(CHROMIUM).exists():
        print(f"bench web needs Chromium at {CHROMIUM} (apt-get install -y chromium)")
        return 2
    web_minutes = minutes if minutes is not None else (1.0 if quick else 10.0)
    base_minutes = min(web_minutes, 1.0 if quick else 10.0)
    print(f"bench web: {machine()}; baseline {base_minutes:g} min, then {web_minutes:g} min with the dashboard, "
          f"metrics and {pages} pages", flush=True)
    pinned = _cores()
    others: set[int] | None = None
    if pinned is not None:
        daemon_core, others = pinned
        os.sched_setaffinity(0, daemon_core)  # this thread, and so every thread the daemons start
        print(f"  the daemon on core {min(daemon_core)}; the browser, Playwright and the scraper on the others",
              flush=True)
    with tempfile.TemporaryDirectory(prefix="skinframe-bench-web-") as tmp:
        folder = Path(tmp)
        text = bench_layout(folder)
        base = Running(text, folder, web=False)
        time.sleep(base_minutes * 60)
        baseline = base.stop()
        print(f"  baseline: tick p50 {baseline['p50_ms']:.2f} ms, p99 {baseline['p99_ms']:.2f} ms, "
              f"max {baseline['max_ms']:.1f} ms, {baseline['overruns']} overruns in {baseline['ticks']} ticks",
              flush=True)
        (folder / "events.db").unlink(missing_ok=True)
        served = Running(text, folder, web=True)
        daemon = served.daemon
        assert daemon.web is not None and daemon.metrics is not None
        # Prometheus scrapes from another process (and, where there are cores, not the daemon's)
        scraper = _start_scraper(daemon.metrics.port, others)
        latencies: list[float] = []
        memory: list[list[tuple[float, int]]] = [[] for _ in range(pages)]
        if others:  # this thread from now on, and Playwright's driver and the browser it starts
            os.sched_setaffinity(0, others)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
            opened = _open_pages(browser, daemon.web.url, pages)
            cdps = [page.context.new_cdp_session(page) for page in opened]
            for cdp in cdps:
                cdp.send("Performance.enable")
            last_seen = [int(page.evaluate("skinframe.lastSeq || 0")) for page in opened]
            start = time.monotonic()
            next_memory = start
            while (elapsed := time.monotonic() - start) < web_minutes * 60:
                if time.monotonic() >= next_memory:
                    for k, cdp in enumerate(cdps):
                        memory[k].append(_memory(cdp))
                    next_memory += 60.0
                    heap = ", ".join(f"{m[-1][0]:.1f}" for m in memory)
                    print(f"  {elapsed / 60:5.1f} min: JS heap per page {heap} MB; {len(latencies)} latencies",
                          flush=True)
                time.sleep(10.0)
                _collect(opened, last_seen, latencies)
            for k, cdp in enumerate(cdps):
                memory[k].append(_memory(cdp))
            reconnects = [int(page.evaluate("skinframe.reconnects")) for page in opened]
            browser.close()
        scraper.terminate()  # before the daemon stops: a scrape of a stopped daemon is no failure of it
        out, _ = scraper.communicate(timeout=10)
        with_web = served.stop()
    lat = np.array(latencies) if latencies else np.array([math.nan])
    print(f"  with the dashboard: tick p50 {with_web['p50_ms']:.2f} ms, p99 {with_web['p99_ms']:.2f} ms, "
          f"max {with_web['max_ms']:.1f} ms, {with_web['overruns']} overruns in {with_web['ticks']} ticks")
    print(f"  tick p99 with / without: {with_web['p99_ms'] / baseline['p99_ms']:.2f}")
    print(f"  event -> page DOM latency over {len(latencies)} events on {pages} pages: "
          f"p50 {np.percentile(lat, 50):.0f} ms, p99 {np.percentile(lat, 99):.0f} ms, max {np.max(lat):.0f} ms")
    for k, samples in enumerate(memory):
        heaps = [h for h, _ in samples]
        nodes = [n for _, n in samples]
        print(f"  page {k + 1}: JS heap {heaps[0]:.1f} -> {heaps[-1]:.1f} MB (largest {max(heaps):.1f}), "
              f"DOM nodes {nodes[0]} -> {nodes[-1]} (largest {max(nodes)}), reconnects {reconnects[k]}")
    print(f"  metrics scrapes, one a second: {out.strip() or 'ended before reporting'} (answered, failed)")
    rounds, window_s = (3, 20.0) if quick else (5, 60.0)
    print(f"interleaved: {rounds} rounds of {window_s:g} s without, then {window_s:g} s with {pages} pages and "
          "the scrape, on one daemon serving both", flush=True)
    with tempfile.TemporaryDirectory(prefix="skinframe-bench-web-") as tmp:
        without, loaded = _interleaved(bench_layout(Path(tmp)), Path(tmp), rounds, window_s, pages, pinned)
    p99_without, p99_with = np.percentile(without, 99), np.percentile(loaded, 99)
    print(f"  without: {_percentiles_ms(without)} over {len(without)} ticks")
    print(f"  with:    {_percentiles_ms(loaded)} over {len(loaded)} ticks")
    print(f"  tick p99 with / without (interleaved): {p99_with / p99_without:.2f}")
    return 0
