"""What every transport of the emulated board does: receive in one thread, report every
period in another, and go silent on request (a board that died, for tests)."""

from __future__ import annotations

import logging
import threading
from abc import ABC, abstractmethod

from .board import REPORT_PERIOD_S, BoardReport, EmulatedBoard

log = logging.getLogger("skinframe.emulator")
POLL_S = 0.05


class BoardLink(ABC):
    """One transport of an :class:`EmulatedBoard`; ``start``/``stop`` run its two threads."""

    def __init__(self, board: EmulatedBoard) -> None:
        self.board = board
        self.silent = threading.Event()  # set: the board sends nothing at all (it still listens)
        self.reports = 0
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    @property
    def description(self) -> str:
        """Where the board can be reached, for messages (e.g. ``CAN virtual board-1 node 1``)."""
        return type(self).__name__

    def start(self) -> None:
        self._threads = [threading.Thread(target=self._receive_loop, name=f"emulator-rx {self.description}",
                                          daemon=True),
                         threading.Thread(target=self._report_loop, name=f"emulator-tx {self.description}",
                                          daemon=True)]
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self.close()

    def __enter__(self) -> "BoardLink":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @abstractmethod
    def receive(self, timeout_s: float) -> None:
        """Take whatever the host sent within ``timeout_s`` (never raises for bad input)."""

    @abstractmethod
    def send_status(self, report: BoardReport) -> None:
        """Send the periodic status and channel readings."""

    @abstractmethod
    def send_faults(self, faults: tuple[tuple[int, int], ...]) -> None:
        """Send one fault report per new fault."""

    def close(self) -> None:
        """Release the transport (after the threads stopped)."""

    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.receive(POLL_S)
            except Exception as exc:  # the emulated board keeps running, like firmware would
                log.error("%s: receive failed: %s: %s", self.description, type(exc).__name__, exc)
                self._stop.wait(POLL_S)

    def _report_loop(self) -> None:
        board = self.board
        next_report = board.now()
        while not self._stop.is_set():
            due = min(next_report, board.next_deadline() + 1e-3)
            wait = board.wall_s(due - board.now())
            if wait > 0:
                self._stop.wait(min(wait, POLL_S))
                continue
            try:
                report = board.step()
                if report.new_faults and not self.silent.is_set():
                    self.send_faults(report.new_faults)
                if board.now() + 1e-9 >= next_report:
                    next_report = max(next_report + REPORT_PERIOD_S, board.now())
                    if not self.silent.is_set():
                        self.send_status(report)
                        self.reports += 1
            except Exception as exc:
                log.error("%s: report failed: %s: %s", self.description, type(exc).__name__, exc)
                self._stop.wait(POLL_S)
