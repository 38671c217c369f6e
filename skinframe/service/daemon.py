"""``skinframe run`` as a long-running service.

Startup, in order, each failure one clear error before any tick:

1. the layout is loaded and validated, and the plugins loaded (by the caller);
2. the skin's lock is taken (two daemons never run one skin), and a machine-wide lock
   for every board it drives (:mod:`skinframe.locks`); a served skin reserves its event
   numbers (:mod:`.numbering`);
3. the boards are opened, and each waits for its first complete report;
4. with ``--web`` or ``--metrics``, the history they read is set up and the metrics served;
   the endpoint starts listening (socket, and TCP if asked for, and the dashboard);
5. systemd is told ``READY=1`` (``Type=notify``);
6. ticking starts.

SIGINT or SIGTERM ends the run after the current tick. Every loop is then put in its
safe state, the sinks are flushed and closed, the endpoint is stopped and the locks are
released, and the exit code is 0. A second signal exits at once; the boards' own
watchdogs then take them safe within 500 ms.
"""

from __future__ import annotations

import gc
import logging
import os
import signal
import socket
import sys
import threading
from pathlib import Path
from typing import Any, Callable

from skinframe.engine.clocks import Clock
from skinframe.engine.scheduler import RunSummary, Scheduler
from skinframe.engine.skin import Skin
from skinframe.errors import SkinframeError
from skinframe.locks import FileLock, machine_lock_dir
from skinframe.plugin.manager import Plugins
from skinframe.spec import Layout, Scenario

from .numbering import Numbering
from .paths import ensure_runtime_dir, safe_name, socket_path, state_dir

log = logging.getLogger("skinframe.service.daemon")
EXIT_FORCED = 130
GIL_SWITCH_S = 0.0005
DRIVEN = "is driven by another daemon already"


def sd_notify(state: str) -> bool:
    """Tell systemd ``state`` (``READY=1``, ``STOPPING=1``) when run as a ``Type=notify``
    service; False when there is no ``NOTIFY_SOCKET``."""
    address = os.environ.get("NOTIFY_SOCKET")
    if not address:
        return False
    if address.startswith("@"):
        address = "\0" + address[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
            s.sendto(state.encode(), address)
        return True
    except OSError as exc:
        log.warning("could not notify systemd (%s): %s", address, exc)
        return False


class Daemon:
    """Runs one skin as a service: locks, boards, endpoint, signals, ticks, orderly stop.

    ``serve`` starts the endpoint (``socket`` path, default in the runtime folder;
    ``socket_mode``/``socket_group``; ``tcp`` (host, port) with ``token``).
    """

    def __init__(self, layout: Layout, plugins: Plugins, clock: Clock, *, scenario: Scenario | None = None,
                 serve: bool = True, socket: str | Path | None = None, socket_mode: int | None = None,
                 socket_group: str | None = None, tcp: tuple[str, int] | None = None, token: str | None = None,
                 recorder: Any = None, web: tuple[str, int] | None = None, web_rate_hz: float = 4.0,
                 metrics: tuple[str, int] | None = None) -> None:
        if web is not None and not serve:
            raise ValueError("the dashboard (web) runs on the daemon's endpoint: it needs serve=True")
        if layout.transports and not serve:
            raise SkinframeError(f"transport '{next(iter(layout.transports))}' runs on the daemon's endpoint: "
                                 "it needs a served skin (drop --no-serve)")
        self.layout = layout
        self.clock = clock
        self.serve = serve
        self.recorder = recorder
        self.skin = Skin(layout, plugins, scenario=scenario)
        self.socket = Path(socket) if socket else (socket_path(layout.skin) if serve else None)
        self.endpoint_options: dict[str, Any] = {"socket_mode": socket_mode, "socket_group": socket_group,
                                                 "tcp": tcp, "token": token}
        self.endpoint: Any = None
        self.web_options = web
        self.web_rate_hz = web_rate_hz
        self.metrics_options = metrics
        self.token = token
        self.history: Any = None
        """The recent past the dashboard and the metrics read (:class:`.history.SkinHistory`), while running."""
        self.web: Any = None
        self.metrics: Any = None
        self.transports: dict[str, Any] = {}
        """The layout's transports (:class:`~skinframe.plugin.interfaces.Transport`), while running."""
        self._transport_feeds: list[Any] = []
        self._tap: Any = None
        self.scheduler: Scheduler | None = None
        self.signals = 0
        self.reason = "duration reached"
        self._locks: list[FileLock] = []
        self._stop_requested = threading.Event()
        self.ready = threading.Event()
        """Set once the skin is open and every endpoint listens (when systemd is told READY=1)."""

    # --- signals -------------------------------------------------------------------------

    def _on_signal(self, signum: int, frame: Any) -> None:
        self.signals += 1
        name = signal.Signals(signum).name
        if self.signals > 1:
            log.critical("%s again: exiting now (the boards' watchdogs take them safe within 500 ms)", name)
            os._exit(EXIT_FORCED)
        log.warning("%s: stopping (every loop to its safe state); a second signal exits at once", name)
        self.reason = f"stopped by {name}"
        self._stop_requested.set()
        if self.scheduler is not None:
            self.scheduler.stop()

    def _install_signals(self) -> dict[int, Any]:
        if threading.current_thread() is not threading.main_thread():
            return {}
        return {sig: signal.signal(sig, self._on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}

    # --- the run -------------------------------------------------------------------------

    def _lock_all(self) -> None:
        locks = []
        if self.serve:
            locks.append(FileLock(ensure_runtime_dir() / f"{safe_name(self.layout.skin)}.lock",
                                  f"skin '{self.layout.skin}'", taken=DRIVEN))
        claims = [(name, claim) for name, device in self.skin.devices.items() for claim in device.claims()]
        if claims:
            boards = machine_lock_dir("boards")
            for name, claim in claims:
                locks.append(FileLock(boards / f"{safe_name(claim)}.lock", f"board {claim} (device '{name}')",
                                      taken=DRIVEN, shared_file=True))
        for lock in locks:
            lock.acquire()
            self._locks.append(lock)

    def run(self, duration_s: float, on_tick: Callable[[Any], None] | None = None) -> RunSummary:
        """Start in order, tick until ``duration_s`` or a signal, stop in order."""
        self.reason = "duration reached"
        previous = self._install_signals()
        switch = sys.getswitchinterval()
        # The tick thread waits for its deadline, then for the GIL: other threads (the store,
        # the endpoint) give it up at most this often; Python's default is 5 ms.
        sys.setswitchinterval(GIL_SWITCH_S)
        skin = self.skin
        frozen_before = -1  # not frozen by this run (yet)
        log.info("starting skin '%s' (%d devices, %d loops)", self.layout.skin, len(skin.devices), len(skin.loops))
        numbering: Numbering | None = None
        try:
            self._lock_all()
            if self.serve:  # a served skin's clients reconnect with since=: its numbers must never repeat
                numbering = Numbering(state_dir() / f"{safe_name(self.layout.skin)}.numbering.json")
                first, limit = numbering.start(skin.bus.last_seq, skin.bus.run_id)
                skin.bus.number_from(first, limit, numbering.reserve)
                log.info("run %s: events numbered from #%d", skin.bus.run_id, first)
            # the endpoint stores and streams the event store's events on its own loop
            skin.open(self.clock, driven_sinks=[skin.durable_sink] if self.serve and skin.durable_sink else [])
            skin.recorder = self.recorder
            self.scheduler = skin.scheduler(self.clock)
            if self.web_options or self.metrics_options:
                self._watch(skin, self.scheduler)
            if self.serve:
                from .endpoint import Endpoint
                self.endpoint = Endpoint(skin, self.scheduler.submit, socket_path=self.socket,
                                         **self.endpoint_options)
                if self.web_options:
                    self._attach_web(self.endpoint)
                self.endpoint.start()
                self._start_transports(self.endpoint, self.scheduler)
                if self.web is not None:
                    log.info("dashboard on %s%s", self.web.url, "" if self.token else
                             " (read-only: no --token-file)")
                log.info("serving events and control on %s%s", self.socket,
                         f" and tcp {self.endpoint.tcp[0]}:{self.endpoint.tcp_port}" if self.endpoint.tcp else "")
            sd_notify("READY=1")
            self.ready.set()
            log.info("skin '%s' ticking every %g s", self.layout.skin, self.layout.tick_s)
            if not self._stop_requested.is_set():
                # What start-up made (modules, layout, models) lives as long as the daemon: out
                # of the cyclic collector's sight, a full collection takes about 1 ms here
                # instead of 40 ms, which would otherwise land in a tick or an event burst.
                frozen_before = gc.get_freeze_count()
                gc.freeze()
                self.scheduler.run(duration_s, on_tick=self._with_history(on_tick))
        except KeyboardInterrupt:
            self.reason = "interrupted"
        except BaseException as exc:
            self.reason = f"error: {exc}"
            raise
        finally:
            sd_notify("STOPPING=1")
            if self.recorder is not None:
                self.recorder.close()
            skin.close(self.reason)
            if numbering is not None:
                try:
                    numbering.finish(skin.bus.last_seq)
                except OSError as exc:  # the next run skips the rest of the block: a gap, not a repeat
                    log.error("event numbering state not written: %s", exc)
            self._stop_transports()
            if self.endpoint is not None:
                self.endpoint.stop(self.reason)
            if self.metrics is not None:
                self.metrics.close()
            for lock in reversed(self._locks):
                lock.release()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            sys.setswitchinterval(switch)
            if frozen_before == 0:
                gc.unfreeze()  # a program that runs a daemon gets its collector back as it was
        assert self.scheduler is not None
        return self.scheduler.summary(self.reason)

    # --- the dashboard and the metrics ------------------------------------------------------

    def _watch(self, skin: Skin, scheduler: Scheduler) -> None:
        """The history both read, and the metrics (served on their own port if asked)."""
        from .history import SkinHistory
        self.history = SkinHistory(skin)
        try:
            from .metrics import Metrics
            stored = (lambda: self.endpoint.feed.stored if self.endpoint is not None else 0) \
                if self.serve and skin.durable_sink else None
            self.metrics = Metrics(skin, self.history, scheduler, stored)
        except RuntimeError:  # prometheus-client is missing
            if self.metrics_options:
                raise
            log.warning("the dashboard serves no /metrics: prometheus-client is not installed")
        if self.metrics_options and self.metrics is not None:
            host, port = self.metrics_options
            try:
                self.metrics.serve(host, port)
            except OSError as exc:
                why = os.strerror(exc.errno) if exc.errno else str(exc)
                raise SkinframeError(f"--metrics {host}:{port}: {why}") from None
            log.info("metrics on http://%s:%d/metrics", host, self.metrics.port)

    def _attach_web(self, endpoint: Any) -> None:
        from .web.server import WebServer
        assert self.web_options is not None and self.scheduler is not None
        host, port = self.web_options
        self.web = WebServer(self.skin, self.scheduler.submit, endpoint.feed, self.history, host=host, port=port,
                             token=self.token, rate_hz=self.web_rate_hz, metrics=self.metrics)
        endpoint.attach(self.web)

    # --- transports ----------------------------------------------------------------------

    def _start_transports(self, endpoint: Any, scheduler: Scheduler) -> None:
        """Build and start the layout's transports, each fed the stored events by a thread of its own."""
        if not self.layout.transports:
            return
        from .transports import DaemonHost, StateTap, TransportFeed, build_transports
        self.transports = build_transports(self.skin, self.skin.plugins)
        rate = max((t.telemetry_hz for t in self.transports.values()), default=0.0)
        self._tap = StateTap(self.skin, rate) if rate > 0 else None
        host = DaemonHost(self.skin, endpoint, scheduler.submit, self.token, self._tap)
        for name, transport in self.transports.items():
            transport.start(host)
            feed = TransportFeed(name, transport, host)
            feed.start()
            endpoint.feed.add_listener(feed.offer)
            self._transport_feeds.append(feed)
            log.info("transport '%s' (%s) started", name, self.layout.transports[name].kind)

    def _stop_transports(self) -> None:
        """Deliver the last stored events to every transport, then stop them."""
        if self._transport_feeds and self.endpoint is not None:
            self.endpoint.drain()  # the store's last chunks (taken at the skin's close) offered to the feeds
        for feed in self._transport_feeds:
            feed.stop()
        self._transport_feeds = []
        for name, transport in self.transports.items():
            try:
                transport.stop(self.reason)
            except Exception:
                log.exception("stopping transport '%s' failed", name)

    def _with_history(self, on_tick: Callable[[Any], None] | None) -> Callable[[Any], None] | None:
        """``on_tick``, after a sample of the history (when the dashboard or the metrics run)
        and of the transports' telemetry."""
        samplers = [s.sample for s in (self.history, self._tap) if s is not None]
        if not samplers:
            return on_tick

        def sampled(info: Any) -> None:
            for sample in samplers:
                sample(info.t)
            if on_tick is not None:
                on_tick(info)
        return sampled
