"""The daemon's side of its transports (``transports:`` in a layout, e.g. ``zenoh``): what
each is offered (:class:`DaemonHost`), the thread that feeds it the stored events
(:class:`TransportFeed`), and the telemetry the tick leaves for them (:class:`StateTap`)."""

from __future__ import annotations

import asyncio
import json
import logging
import queue
import threading
import time
from typing import Any, Sequence

import numpy as np

from skinframe.errors import SkinframeError
from skinframe.events.bus import EventFilter
from skinframe.events.store import Stored
from skinframe.events.wire import event_from_dict
from skinframe.plugin.interfaces import Transport, TransportContext
from skinframe.records import EventsLost

from .control import CONTROL_TIMEOUT_S, Submit, perform

log = logging.getLogger("skinframe.service.transports")

QUEUE_CHUNKS = 10000
"""Chunks a transport may fall behind by before it is caught up from the store instead."""
CATCH_UP = 1000
EVERYTHING = EventFilter("*", None, None, None)


class StateTap:
    """Each loop's telemetry, copied on the tick thread ``rate_hz`` times a second of wall time
    (a few array copies), for transports to publish from their own threads.

    A copy is due every ``1 / rate_hz`` s; it is taken at the first tick from half a tick
    before that on, so ticks that come a little early or late keep the rate (a rate above
    the tick rate gets a copy every tick)."""

    def __init__(self, skin: Any, rate_hz: float) -> None:
        self.skin = skin
        self.step_s = 1.0 / rate_hz
        self._slack_s = 0.5 * skin.layout.tick_s
        self._due = -float("inf")
        self._latest: dict[str, Any] | None = None
        self._names = {lr.spec.name: list(lr.spec.patch_names()) for lr in skin.loops}
        self._fresh = threading.Condition()

    def sample(self, t: float) -> None:
        now = time.monotonic()
        if now < self._due - self._slack_s:
            return
        # the next is due a step after this one was (after a pause: a step from now)
        self._due = self._due + self.step_s if now - self._due < self.step_s else now + self.step_s
        loops = {}
        for lr in self.skin.loops:
            s = lr.state
            if s is None:
                continue
            loops[lr.spec.name] = {
                "patches": self._names[lr.spec.name], "tank_c": s.tank_c, "peltier_c": s.peltier_c,
                "pump_duty_pct": s.pump_duty_pct, "tripped": s.tripped,
                "controlled_c": np.array(s.controlled_c), "target_c": np.array(s.target_c),
                "pipe_c": np.array(s.pipe_c), "heat_flow_w": np.array(s.heat_flow_w),
                "contact": np.array(s.contact)}
        with self._fresh:
            self._latest = {"t": t, "wall_t": time.time(), "mono": now, "loops": loops}
            self._fresh.notify_all()

    def latest(self) -> dict[str, Any] | None:
        """The last copy, with plain lists (built here, off the tick thread)."""
        return self._plain(self._latest)

    def next_after(self, t: float | None, timeout_s: float) -> dict[str, Any] | None:
        """The first copy taken after run time ``t`` (None: any), waiting up to ``timeout_s``."""
        with self._fresh:
            self._fresh.wait_for(lambda: self._latest is not None and (t is None or self._latest["t"] > t),
                                 timeout_s)
            snap = self._latest
        return self._plain(snap) if snap is not None and (t is None or snap["t"] > t) else None

    @staticmethod
    def _plain(snap: dict[str, Any] | None) -> dict[str, Any] | None:
        if snap is None:
            return None
        return {"t": snap["t"], "wall_t": snap["wall_t"], "mono": snap["mono"],
                "loops": {name: {k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in values.items()}
                          for name, values in snap["loops"].items()}}


class DaemonHost:
    """What the daemon offers its transports (:class:`skinframe.plugin.interfaces.TransportHost`)."""

    def __init__(self, skin: Any, endpoint: Any, submit: Submit, token: str | None, tap: StateTap | None) -> None:
        self.skin = skin
        self.endpoint = endpoint
        self.feed = endpoint.feed
        self.submit = submit
        self._token = token
        self.tap = tap

    @property
    def token(self) -> str | None:
        return self._token

    def replay(self, after: int, flt: Any, limit: int) -> list[tuple[int, bytes]]:
        return [(r.seq, r.line) for r in self.feed.replay(after, flt, limit)]

    def seq_before(self, wall_t: float) -> int:
        return int(self.feed.seq_before(wall_t))

    def last_seq(self) -> int:
        return int(self.feed.last_seq)

    def control(self, request: dict[str, Any], who: str) -> dict[str, Any]:
        future = asyncio.run_coroutine_threadsafe(perform(self.skin, self.submit, request, who), self.endpoint.loop)
        try:
            return future.result(CONTROL_TIMEOUT_S + 1.0)
        except Exception as exc:  # the endpoint is stopping
            return {"ok": False, "error": f"the daemon could not answer: {exc}"}

    def state(self, after_t: float | None = None, timeout_s: float = 0.0) -> dict[str, Any] | None:
        if self.tap is None:
            return None
        return self.tap.latest() if timeout_s <= 0 else self.tap.next_after(after_t, timeout_s)


class TransportFeed:
    """Feeds one transport every stored chunk, in order, from a thread of its own.

    The endpoint's loop only queues; a transport that falls ``QUEUE_CHUNKS`` behind (or
    raises) is caught up from the store (or the ring) from its last event, so it never
    skips one the store still holds and never gets one twice.
    """

    def __init__(self, name: str, transport: Transport, host: DaemonHost) -> None:
        self.name = name
        self.transport = transport
        self.host = host
        self.last = host.last_seq()
        self.failures = 0
        self._queue: queue.Queue[Stored | None] = queue.Queue(QUEUE_CHUNKS)
        self._behind = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"skinframe-transport-{name}", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def offer(self, batch: Stored) -> None:
        """Queue ``batch`` (on the endpoint's loop: never blocks)."""
        try:
            self._queue.put_nowait(batch)
        except queue.Full:
            self._behind.set()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Deliver what is queued (for up to ``timeout_s``), then end the thread."""
        try:
            self._queue.put(None, timeout=timeout_s)
        except queue.Full:
            self._behind.set()
        self._thread.join(timeout_s)

    def _run(self) -> None:
        while True:
            batch = self._queue.get()
            if batch is None:
                return
            numbered = [e for e, _ in batch if not isinstance(e, EventsLost)]
            if self._behind.is_set() or (numbered and numbered[0].seq > self.last + 1):
                self._catch_up()  # what it missed (or what came before it listened) first
            fresh = [(e, line) for e, line in batch if not isinstance(e, EventsLost) and e.seq > self.last]
            if fresh:
                self._deliver(fresh)

    def _catch_up(self) -> None:
        self._behind.clear()
        while True:
            rows = self.host.replay(self.last, EVERYTHING, CATCH_UP)
            items = [(event_from_dict(json.loads(line)), line) for _, line in rows]
            items = [(e, line) for e, line in items if not isinstance(e, EventsLost)]
            if not items or not self._deliver(items) or len(rows) < CATCH_UP:
                return

    def _deliver(self, items: Sequence[tuple[Any, bytes]]) -> bool:
        try:
            self.transport.deliver(items)
        except Exception:
            self.failures += 1
            log.exception("transport '%s' failed to deliver %d events (caught up from the store next)",
                          self.name, len(items))
            self._behind.set()
            return False
        self.last = max(self.last, items[-1][0].seq)
        return True


def build_transports(skin: Any, plugins: Any) -> dict[str, Transport]:
    """Every transport the layout declares, built (not started)."""
    out: dict[str, Transport] = {}
    for name, spec in skin.layout.transports.items():
        kind = plugins.registry.get("transport", spec.kind)
        try:
            out[name] = kind.factory(TransportContext(name, spec.options, skin.layout))
        except SkinframeError:
            raise
        except Exception as exc:
            raise SkinframeError(f"transport '{name}' ({spec.kind}): {exc}") from exc
    return out
