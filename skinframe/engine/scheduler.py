"""The clock loop: ticks a skin under a clock, counts overruns, runs calls from other threads.

The scheduler knows the skin only as a :class:`Tickable`: something that runs one tick
(:meth:`Skin.tick <skinframe.engine.skin.Skin.tick>`, the ``skinframe_tick`` hook with
the core's stages inside every wrapper) and can trip every loop. Per-stage wall times
are collected from each tick's timings; under a real-time clock, ticks that overrun
their deadline are counted (with the slowest stage), and a run of ``overrun_ticks`` of
them trips every loop. What a tick publishes wakes its consumers' threads only after the
tick (:meth:`EventBus.hold_wakes <skinframe.events.bus.EventBus.hold_wakes>`).
"""

from __future__ import annotations

import math
import queue
import time
from concurrent.futures import Future
from typing import Any, Callable, Protocol

from skinframe.events.bus import EventBus
from skinframe.records import RunOutcome, RunSummary, StageStats, TickHistogram, TickInfo

from .clocks import Clock
from .stages import STAGES


class Tickable(Protocol):
    """What the scheduler needs of a skin."""

    bus: EventBus  # its consumers are woken once the tick's work is done

    def tick(self, info: TickInfo) -> None:
        """Run one tick (never raises for a plugin's failure: it trips loops instead)."""

    def trip_all(self, t: float, source: str, reason: str) -> None:
        """Latch every loop in its safe state."""

    def outcome(self) -> RunOutcome:
        """Events, trips (latched and all), each patch's last temperatures, link counts, failures."""


class Scheduler:
    """Runs a skin's ticks under a clock.

    :param skin: what to tick (a :class:`~skinframe.engine.skin.Skin`).
    :param clock: a simulated or real-time clock of the skin's tick period.
    :param overrun_ticks: trip every loop after this many deadline overruns in a row
        (real-time clocks only; the layout's ``safety.overrun_ticks``).
    """

    def __init__(self, skin: Tickable, clock: Clock, *, overrun_ticks: int) -> None:
        self.skin = skin
        self.clock = clock
        self.overrun_ticks = overrun_ticks
        self.stats = {s: StageStats() for s in STAGES}
        self.jitter = StageStats()
        self.tick_time = StageStats()
        self.tick_histogram = TickHistogram()
        self.first_tick_s = math.nan
        self.first_tick_at: float | None = None  # perf_counter when the first tick started
        self.overruns = 0
        self.consecutive_overruns = 0
        self.missed_ticks = 0
        self.overruns_by_stage = {s: 0 for s in STAGES}
        self.ticks = 0
        self.t = 0.0
        self.wall_s = 0.0
        self._stop = False
        self._calls: queue.SimpleQueue[tuple[Callable[[], Any], Future[Any]]] = queue.SimpleQueue()

    def stop(self) -> None:
        """Ask the run to end after the current tick (thread-safe)."""
        self._stop = True

    def submit(self, call: Callable[[], Any]) -> Future[Any]:
        """Run ``call`` on the tick thread after the current tick (thread-safe); its result or
        exception comes back through the returned future. This is how other threads (the
        control API) change a running skin, which is not thread-safe itself."""
        future: Future[Any] = Future()
        self._calls.put((call, future))
        return future

    def _run_calls(self) -> None:
        while True:
            try:
                call, future = self._calls.get_nowait()
            except queue.Empty:
                return
            if not future.set_running_or_notify_cancel():
                continue
            try:
                future.set_result(call())
            except Exception as exc:
                future.set_exception(exc)

    # --- the run ----------------------------------------------------------------------

    def run(self, duration_s: float, on_tick: Callable[[TickInfo], None] | None = None) -> None:
        """Tick until ``duration_s`` of run time has passed (or :meth:`stop`)."""
        clock, bus = self.clock, self.skin.bus
        last = int(round(duration_s / clock.tick_s)) if math.isfinite(duration_s) else None
        clock.start()
        wall0 = time.perf_counter()
        k = 0
        try:
            while (last is None or k <= last) and not self._stop:
                lateness = clock.wait(k)
                info = TickInfo(k, k * clock.tick_s, lateness)
                start = time.perf_counter()
                if self.first_tick_at is None:
                    self.first_tick_at = start
                bus.hold_wakes()
                self.skin.tick(info)
                elapsed = time.perf_counter() - start
                self.ticks += 1
                self.t = info.t
                self._account(info, elapsed)
                if on_tick is not None:
                    on_tick(info)
                self._run_calls()
                bus.release_wakes()  # the tick's consumers run now, before the next tick
                nxt = clock.next_tick(k)
                self.missed_ticks += nxt - k - 1
                k = nxt
        finally:
            bus.release_wakes()
            self.wall_s = time.perf_counter() - wall0
            while True:  # nothing runs after the last tick: say so rather than leave callers waiting
                try:
                    _, future = self._calls.get_nowait()
                except queue.Empty:
                    break
                if future.set_running_or_notify_cancel():
                    future.set_exception(RuntimeError("the skin stopped ticking"))

    def _account(self, info: TickInfo, elapsed: float) -> None:
        for stage, dt in info.timings.items():  # a wrapper may time its own work beside the stages
            self.stats.setdefault(stage, StageStats()).add(dt)
        if not self.tick_time.count:
            self.first_tick_s = elapsed
        self.tick_time.add(elapsed)
        self.tick_histogram.add(elapsed)
        if not self.clock.realtime:
            return
        self.jitter.add(info.lateness_s)
        if elapsed > self.clock.budget_s:
            self.overruns += 1
            self.consecutive_overruns += 1
            slowest = max(info.timings, key=lambda stage: info.timings[stage]) if info.timings else "read"
            self.overruns_by_stage[slowest] = self.overruns_by_stage.get(slowest, 0) + 1
            if self.consecutive_overruns == self.overrun_ticks:
                self.skin.trip_all(info.t, "scheduler", f"{self.consecutive_overruns} deadline overruns "
                                                        f"in a row (slowest stage: {slowest})")
        else:
            self.consecutive_overruns = 0

    # --- results ----------------------------------------------------------------------

    def summary(self, reason: str) -> RunSummary:
        """What the run did, ending for ``reason``."""
        o = self.skin.outcome()
        return RunSummary(reason, self.t, self.wall_s, self.ticks, self.overruns, self.missed_ticks,
                          dict(self.overruns_by_stage), self.stats, self.jitter, o.events, o.trips, o.final,
                          o.links, o.trip_history, o.failures, o.last_seq, self.tick_time, self.first_tick_s)
