"""The event bus: contact and fault events, numbered, filtered, delivered through bounded queues.

Publishing never blocks: each subscriber has its own bounded queue; when it is full the
new event is dropped for that subscriber only and counted, and the subscriber receives
an :class:`EventsLost` notice (how many, which sequence numbers) where the gap is. A
callback subscriber runs in its own thread, so a slow or raising callback never stalls
or breaks the tick. Other subscribers iterate (blocking, or ``async for``).
"""

from __future__ import annotations

import asyncio
import fnmatch
import logging
import math
import secrets
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, AsyncIterator, Callable, Iterator, Mapping

from skinframe.records import ContactEvent, ControlEvent, Delivered, Event, EventsLost, FaultEvent

__all__ = ["ContactEvent", "FaultEvent", "ControlEvent", "EventsLost", "Event", "Delivered", "PHASES", "EventFilter", "Subscription",
           "EventBus"]

log = logging.getLogger("skinframe.events.bus")

PHASES = ("start", "end")


def _numbered(event: Event, seq: int, run: str, wall_t: float) -> Event:
    """A copy of ``event`` with ``seq``, ``run`` and ``wall_t`` (as ``dataclasses.replace``,
    which costs ten times more: a tick may publish hundreds of events)."""
    copy = object.__new__(type(event))
    values = copy.__dict__
    values.update(event.__dict__)
    values["seq"] = seq
    values["run"] = run
    values["wall_t"] = wall_t
    return copy


def new_run_id() -> str:
    """An id for one run of a skin: its start in UTC and a random tail, e.g. ``20261218T171500-3f9a``."""
    return time.strftime("%Y%m%dT%H%M%S", time.gmtime()) + "-" + secrets.token_hex(2)


@dataclass(frozen=True)
class EventFilter:
    """Which events a subscriber wants: patch glob, phases, labels, kinds (``contact``, ``fault``).

    Phases and labels narrow contact events only: a fault about a matching patch is
    delivered unless ``kinds`` leaves faults out.
    """

    patch: str = "*"
    phases: frozenset[str] | None = None
    labels: frozenset[str] | None = None
    kinds: frozenset[str] | None = None

    @property
    def everything(self) -> bool:
        """Whether every event passes (nothing needs to be looked at)."""
        return self.patch == "*" and self.phases is None and self.labels is None and self.kinds is None

    def matches(self, event: Event) -> bool:
        if self.kinds is not None and event.kind not in self.kinds:
            return False
        if isinstance(event, ContactEvent):
            if self.phases is not None and event.phase not in self.phases:
                return False
            if self.labels is not None and event.label not in self.labels:
                return False
            return self.patch == "*" or fnmatch.fnmatchcase(event.patch, self.patch)
        if self.patch == "*":
            return True
        return any(fnmatch.fnmatchcase(p, self.patch) for p in event.patches)


class Subscription:
    """One subscriber's bounded queue. Iterate it (blocking or async), or give a callback."""

    def __init__(self, bus: "EventBus", flt: EventFilter, maxsize: int, name: str) -> None:
        self.bus = bus
        self.filter = flt
        self.maxsize = maxsize
        self.name = name
        self.lost = 0
        self.delivered = 0
        self.callback_errors = 0
        self._queue: deque[Delivered] = deque()
        self._gap: list[int] | None = None  # [count, first, last] not yet announced
        self._cond = threading.Condition()
        self._waiters: list[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = []
        self._closed = False
        self._thread: threading.Thread | None = None

    # --- producer side (the tick) ---------------------------------------------------

    def _offer(self, events: list[Event], wake: bool = True) -> None:
        with self._cond:
            if self._closed:
                return
            for event in events:
                if len(self._queue) >= self.maxsize:
                    self.lost += 1
                    if self._gap is None:
                        self._gap = [1, event.seq, event.seq]
                    else:
                        self._gap[0] += 1
                        self._gap[2] = event.seq
                    continue
                if self._gap is not None:
                    self._queue.append(EventsLost(*self._gap))
                    self._gap = None
                self._queue.append(event)
            if wake:
                self._wake()

    def wake(self) -> None:
        """Wake whatever waits for this subscription (what was offered without a wake)."""
        with self._cond:
            self._wake()

    def _wake(self) -> None:
        self._cond.notify_all()
        for loop, ev in self._waiters:
            loop.call_soon_threadsafe(ev.set)
        self._waiters.clear()

    # --- consumer side ----------------------------------------------------------------

    def get(self, timeout: float | None = None) -> Delivered | None:
        """The next event, waiting up to ``timeout`` s; ``None`` on timeout or when closed and empty."""
        with self._cond:
            if not self._queue and not self._closed:
                self._cond.wait(timeout)
            return self._pop_locked()

    def _pop_locked(self) -> Delivered | None:
        if self._queue:
            self.delivered += 1
            return self._queue.popleft()
        if self._closed and self._gap is not None:
            gap, self._gap = self._gap, None
            return EventsLost(*gap)
        return None

    def take_all(self) -> list[Delivered]:
        """Everything queued now, in order (without waiting)."""
        with self._cond:
            items: list[Delivered] = []
            while (item := self._pop_locked()) is not None:
                items.append(item)
            return items

    async def wait_async(self) -> bool:
        """Wait (on the running event loop) until something is queued; False once the
        subscription is closed and empty."""
        loop = asyncio.get_running_loop()
        while True:
            ready = asyncio.Event()
            with self._cond:
                if self._queue or (self._closed and self._gap is not None):
                    return True
                if self._closed:
                    return False
                self._waiters.append((loop, ready))
            await ready.wait()

    def __iter__(self) -> Iterator[Delivered]:
        while True:
            item = self.get(timeout=0.5)
            if item is not None:
                yield item
            elif self._closed:
                return

    def __aiter__(self) -> AsyncIterator[Delivered]:
        return self

    async def __anext__(self) -> Delivered:
        while await self.wait_async():
            with self._cond:
                item = self._pop_locked()
            if item is not None:
                return item
        raise StopAsyncIteration

    def close(self, drain_timeout_s: float = 2.0) -> None:
        """Stop receiving; a callback subscriber first delivers what is queued (up to the timeout)."""
        with self._cond:
            self._closed = True
            self._wake()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(drain_timeout_s)
        self.bus._remove(self)

    # --- callback delivery --------------------------------------------------------------

    def _run_callback(self, callback: Callable[[Any], Any], batch: bool) -> None:
        while True:
            with self._cond:
                while not self._queue and not self._closed:
                    self._cond.wait()
                items: list[Delivered] = []
                while (item := self._pop_locked()) is not None:
                    items.append(item)
                    if not batch:
                        break
            if not items:  # closed and drained
                return
            try:
                callback(items if batch else items[0])
            except Exception:
                self.callback_errors += 1
                log.exception("subscriber '%s' raised on event %s (delivery goes on)", self.name,
                              getattr(items[0], "seq", "?"))


class EventBus:
    """Numbers events (monotonic, never reused) and offers them to every matching subscriber.

    Each event is stamped with ``run`` (this bus's run id) and ``wall_t`` (Unix time). A
    ``reserve`` callback, if given, is asked for more numbers whenever the bus is about to
    go past ``limit_seq``: it returns the new limit (the daemon keeps the numbers it may hand
    out in a state file, so that a restarted daemon never reuses one, store or not).
    """

    def __init__(self, start_seq: int = 1, *, run_id: str | None = None, limit_seq: float = math.inf,
                 reserve: Callable[[int], int] | None = None) -> None:
        self.run_id = run_id or new_run_id()
        self._limit = limit_seq
        self._reserve = reserve
        self._next_seq = start_seq
        self._lock = threading.Lock()
        self._subs: list[Subscription] = []
        self._held: set[Subscription] | None = None  # offered to, to be woken at release_wakes
        self._places: dict[str, dict[str, Any]] = {}
        self.published = 0

    def place_contacts(self, places: Mapping[str, Mapping[str, Any]]) -> None:
        """From now on, a contact event of patch ``p`` gets the fields ``places[p]`` when it
        is numbered (the patch's geometry: ``link``, ``position_m``, ...)."""
        self._places = {patch: dict(fields) for patch, fields in places.items() if fields}

    @property
    def last_seq(self) -> int:
        return self._next_seq - 1

    @property
    def lost_total(self) -> int:
        """Events dropped by full subscriber queues, summed over every subscription of the run."""
        with self._lock:
            return sum(sub.lost for sub in self._subs)

    def number_from(self, start_seq: int, limit_seq: float, reserve: Callable[[int], int] | None) -> None:
        """Before the first event: number from ``start_seq`` on, asking ``reserve`` for more
        past ``limit_seq`` (see the class)."""
        with self._lock:
            if self.published:
                raise RuntimeError("the bus has numbered events already")
            self._next_seq, self._limit, self._reserve = start_seq, limit_seq, reserve

    def subscribe(self, callback: Callable[[Any], Any] | None = None, *, patch: str = "*",
                  phase: str | tuple[str, ...] | None = None, label: str | tuple[str, ...] | None = None,
                  kinds: tuple[str, ...] | None = None, maxsize: int = 1000, name: str = "",
                  batch: bool = False) -> Subscription:
        """Subscribe to events matching the patch glob, phase(s), label(s) and kinds.

        With ``callback``, events are delivered to it from a thread of this subscription
        (with ``batch``, as a list of every event queued so far, in order); otherwise
        iterate the returned :class:`Subscription` (``for`` or ``async for``).
        """
        if maxsize < 1:
            raise ValueError("maxsize must be at least 1")
        as_set = lambda x: None if x is None else frozenset([x] if isinstance(x, str) else x)  # noqa: E731
        phases = as_set(phase)
        if phases and not phases <= set(PHASES):
            raise ValueError(f"phase must be one of {PHASES} (got {sorted(phases)})")
        sub = Subscription(self, EventFilter(patch, phases, as_set(label), as_set(kinds)), maxsize,
                           name or (getattr(callback, "__qualname__", "") if callback else "") or f"sub{len(self._subs)}")
        if callback is not None:
            sub._thread = threading.Thread(target=sub._run_callback, args=(callback, batch),
                                           name=f"skinframe-sub-{sub.name}", daemon=True)
            sub._thread.start()
        with self._lock:
            self._subs.append(sub)
        return sub

    def publish(self, event: Event) -> Event:
        """Number ``event`` and offer it to every matching subscriber; returns the numbered event."""
        return self.publish_many([event])[0]

    def publish_many(self, events: list[Event]) -> list[Event]:
        """Number ``events`` (consecutively, in order) and offer them to every matching
        subscriber, waking each once; returns the numbered events."""
        if not events:
            return []
        wall_t = time.time()
        run = self.run_id
        with self._lock:
            first = self._next_seq
            last = first + len(events) - 1
            if last > self._limit:
                if self._reserve is None:
                    raise RuntimeError(f"event numbers exhausted at {self._limit}")
                self._limit = self._reserve(last)
            numbered = [_numbered(e, first + i, run, wall_t) for i, e in enumerate(events)]
            if self._places:
                places = self._places
                for e in numbered:
                    if type(e) is ContactEvent and e.patch in places:
                        e.__dict__.update(places[e.patch])
            self._next_seq += len(events)
            self.published += len(events)
            subs = list(self._subs)
            holding = self._held is not None
        offered = []
        for sub in subs:
            wanted = [e for e in numbered if sub.filter.matches(e)]
            if wanted:
                sub._offer(wanted, wake=not holding)
                offered.append(sub)
        if holding:
            with self._lock:
                if self._held is not None:
                    self._held.update(offered)
                    offered = []
            for sub in offered:  # released meanwhile: nobody else will wake them
                sub.wake()
        return numbered

    def hold_wakes(self) -> None:
        """Until :meth:`release_wakes`, subscribers are offered what is published but not
        woken. The tick holds them: a woken consumer's thread (the store's, the endpoint's)
        would take the GIL from the tick in the middle of its work; released after the tick,
        they run in the idle time before the next one."""
        with self._lock:
            if self._held is None:
                self._held = set()

    def release_wakes(self) -> None:
        """Wake every subscriber offered something since :meth:`hold_wakes`, and stop holding."""
        with self._lock:
            held, self._held = self._held, None
        for sub in held or ():
            sub.wake()

    def _remove(self, sub: Subscription) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)

    def subscriptions(self) -> list[Subscription]:
        with self._lock:
            return list(self._subs)

    def close(self, drain_timeout_s: float = 2.0) -> None:
        """Close every subscription (callback subscribers drain first)."""
        for sub in self.subscriptions():
            sub.close(drain_timeout_s)
