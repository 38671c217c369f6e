"""The emulated board on a pseudo-terminal: the reference board's serial line protocol.

The pty's slave end is the board's port (``port``); with ``link`` a symbolic link names
it, and :meth:`SerialBoardLink.unplug` / :meth:`replug` take the port away and bring a new
one back under the same link, as a USB board does when its cable is pulled and put back.
"""

from __future__ import annotations

import logging
from pathlib import Path

from skinframe_plugins.serial import lines as wire

from .board import BoardReport, EmulatedBoard
from .link import BoardLink
from .pty_port import PtyPort

log = logging.getLogger("skinframe.emulator")
ID = wire.Identity("SKB-1", "emu-1.0", 64)


class SerialBoardLink(BoardLink):
    """Answers on a pty as the reference board: ``ST`` and ``TC`` every 100 ms, ``FAULT``
    on each new fault, replies to ``SET``, ``CLR`` and ``ID?``; checksums both ways."""

    def __init__(self, board: EmulatedBoard, link: str | Path | None = None) -> None:
        super().__init__(board)
        self.pty = PtyPort(link)
        self._splitter = wire.LineSplitter()

    @property
    def link(self) -> Path | None:
        return self.pty.link

    @property
    def port(self) -> str:
        return self.pty.port

    @property
    def description(self) -> str:
        return f"serial {self.link or self.port}"

    @property
    def plugged(self) -> bool:
        return self.pty.plugged

    def replug(self) -> None:
        """Open a new pty as the board's port (and point the link at it)."""
        if self.pty.replug():
            self._splitter.reset()

    def unplug(self) -> None:
        """Take the port away: the host's reads and writes fail until :meth:`replug`."""
        self.pty.unplug()

    def receive(self, timeout_s: float) -> None:
        data = self.pty.read(timeout_s)
        if data is None:
            self._stop.wait(timeout_s)
            return
        for raw in self._splitter.feed(data):
            self._take(raw)

    def _take(self, raw: bytes) -> None:
        try:
            item = wire.parse_host_line(wire.unframe(raw))
        except wire.LineError as exc:
            self._send(wire.reply_line(wire.Reply(exc.code, text=wire.ERROR_WORDS[exc.code])))
            return
        board = self.board
        if isinstance(item, wire.Heartbeat):
            board.heartbeat(1)  # a serial heartbeat says the host runs; SET 0 0 0 0000 is its safe command
        elif isinstance(item, wire.SetCommand):
            code = board.command(item.setpoint_c, item.enable, item.pump_duty_pct, item.valve_mask)
            self._send(wire.reply_line(wire.Reply(code, board.sequence)))
        elif isinstance(item, wire.Clear):
            ok = board.clear()
            self._send(wire.reply_line(wire.Reply(0 if ok else wire.ERR_NOT_NOW, board.sequence)))
        else:
            self._send(wire.identity_line(ID))

    def _send(self, body: str) -> None:
        if not self.silent.is_set():
            self.pty.write(wire.frame(body))

    def inject(self, raw: bytes) -> None:
        """Write ``raw`` to the host as it is, checksum or not: line noise, for fault injection."""
        self.pty.write(raw, drop=False)

    def send_status(self, r: BoardReport) -> None:
        self._send(wire.status_line(wire.Status(r.peltier_c, r.tank_c, r.pump_duty_pct, r.flow_ml_min,
                                                r.fault_flags)))
        for c in r.channels:
            self._send(wire.channel_line(wire.Channel(c.channel, c.status, c.value_c)))

    def send_faults(self, faults: tuple[tuple[int, int], ...]) -> None:
        for code, index in faults:
            self._send(wire.fault_line(wire.Fault(code, index)))

    def close(self) -> None:
        self.unplug()
