"""Link problems counted by kind and reported without flooding the event bus."""

from __future__ import annotations

import logging
import threading
from collections import Counter
from typing import Callable

REPORT_EVERY_S = 10.0


class LinkProblems:
    """Counts problems of a link (garbled lines, unknown frames, ...) by kind.

    The first problem of a kind is reported at once; later ones of that kind at most every
    ``every_s`` seconds, with how many were seen in between, so a noisy bus gives a
    handful of fault events rather than one per frame. Those held back are reported by
    :meth:`flush` (every tick) once ``every_s`` has passed, even if no other problem of their
    kind follows. ``counts`` holds the totals.
    """

    def __init__(self, report: Callable[[str], None], now: Callable[[], float], log: logging.Logger,
                 every_s: float = REPORT_EVERY_S) -> None:
        self.report = report
        self.now = now
        self.log = log
        self.every_s = every_s
        self.link = "the link"  # what the problems are of, in the flushed reports (the device names it)
        self.counts: Counter[str] = Counter()
        self._last_report: dict[str, float] = {}
        self._unreported: Counter[str] = Counter()
        self._lock = threading.Lock()

    def add(self, kind: str, detail: str) -> None:
        """Count one problem of ``kind``; ``detail`` says what and where (e.g. the frame)."""
        t = self.now()
        with self._lock:
            self.counts[kind] += 1
            last = self._last_report.get(kind)
            if last is not None and t - last < self.every_s:
                self._unreported[kind] += 1
                return
            skipped = self._unreported.pop(kind, 0)
            self._last_report[kind] = t
        more = f" ({skipped} more {kind} since the last report)" if skipped else ""
        self.log.warning("%s%s", detail, more)
        self.report(detail + more)

    def totals(self) -> dict[str, int]:
        """A copy of :attr:`counts` (safe to take while receive threads count)."""
        with self._lock:
            return dict(self.counts)

    def flush(self) -> None:
        """Report the problems held back whose kind was last reported ``every_s`` ago or more."""
        t = self.now()
        with self._lock:
            due = [(kind, n) for kind, n in self._unreported.items() if t - self._last_report[kind] >= self.every_s]
            for kind, _ in due:
                del self._unreported[kind]
                self._last_report[kind] = t
        for kind, n in due:
            message = f"{n} more {kind} on {self.link} in the last {self.every_s:g} s (counted, dropped)"
            self.log.warning("%s", message)
            self.report(message)
