"""The emulated board on a pseudo-terminal: the reference board's serial line protocol.

The pty's slave end is the board's port (``port``); with ``link`` a symbolic link names
it, and :meth:`SerialBoardLink.unplug` / :meth:`replug` take the port away and bring a new
one back under the same link, as a USB board does when its cable is pulled and put back.
"""

from __future__ import annotations

import logging
import os
import select
import threading
import tty
from pathlib import Path

from skinframe_plugins.serial import lines as wire

from .board import BoardReport, EmulatedBoard
from .link import BoardLink

log = logging.getLogger("skinframe.emulator")
ID = wire.Identity("SKB-1", "emu-1.0", 64)


class SerialBoardLink(BoardLink):
    """Answers on a pty as the reference board: ``ST`` and ``TC`` every 100 ms, ``FAULT``
    on each new fault, replies to ``SET``, ``CLR`` and ``ID?``; checksums both ways."""

    def __init__(self, board: EmulatedBoard, link: str | Path | None = None) -> None:
        super().__init__(board)
        self.link = Path(link) if link is not None else None
        self._io = threading.Lock()
        self._master = -1
        self._slave = -1
        self.port = ""
        self._splitter = wire.LineSplitter()
        self.replug()

    @property
    def description(self) -> str:
        return f"serial {self.link or self.port}"

    @property
    def plugged(self) -> bool:
        return self._master >= 0

    def replug(self) -> None:
        """Open a new pty as the board's port (and point the link at it)."""
        with self._io:
            if self._master >= 0:
                return
            master, slave = os.openpty()
            tty.setraw(slave)
            os.set_blocking(master, False)
            self._master, self._slave = master, slave
            self.port = os.ttyname(slave)
            self._splitter.reset()
            if self.link is not None:
                tmp = self.link.with_name(self.link.name + ".new")
                tmp.unlink(missing_ok=True)
                tmp.symlink_to(self.port)
                tmp.replace(self.link)

    def unplug(self) -> None:
        """Take the port away: the host's reads and writes fail until :meth:`replug`."""
        with self._io:
            if self._master < 0:
                return
            if self.link is not None:
                self.link.unlink(missing_ok=True)
            for fd in (self._master, self._slave):
                os.close(fd)
            self._master = self._slave = -1

    def receive(self, timeout_s: float) -> None:
        master = self._master
        if master < 0:
            self._stop.wait(timeout_s)
            return
        try:
            ready, _, _ = select.select([master], [], [], timeout_s)
            data = os.read(master, 4096) if ready else b""
        except (OSError, ValueError):  # unplugged under us, or nobody has the port open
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
        data = wire.frame(body)
        with self._io:
            if self._master < 0 or self.silent.is_set():
                return
            try:
                os.write(self._master, data)
            except OSError:  # the host is not reading (a real UART drops bytes too), or is gone
                pass

    def inject(self, raw: bytes) -> None:
        """Write ``raw`` to the host as it is, checksum or not: line noise, for fault injection."""
        with self._io:
            if self._master >= 0:
                os.write(self._master, raw)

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
