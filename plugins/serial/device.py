"""The ``serial`` device: the reference board over a serial line (USB CDC or UART), pyserial.

A background thread reads every line, verifies its checksum and keeps the latest status
and channel readings, so the tick's ``read`` never waits for the port. Replies are matched
to the requests that asked for them: ``OK <seq>`` by the board's sequence number (each
accepted ``SET`` counts it up by one, ``CLR`` leaves it), ``ERR`` and ``ID`` in order; a
reply that fits no request is counted and reported, and a request without a reply in
time is reported. When the port disappears the thread reconnects with backoff;
meanwhile readings go stale (the loop goes safe) and writes raise, so the loop trips with
the reason. Garbled, truncated and bad-checksum lines are counted and reported, never raised.
"""

from __future__ import annotations

import collections
import logging
import os
import threading
from typing import Any

import serial

from skinframe.errors import BoardError
from skinframe.plugin.interfaces import DeviceContext
from skinframe.records import BoardCommand
from skinframe_plugins._boards.device import BoardDevice, describe_fault
from skinframe_plugins._boards.writes import WriteIncomplete, write_all, write_timeout_for

from . import lines as wire
from .options import CHANNELS

log = logging.getLogger("skinframe.serial")

READ_TIMEOUT_S = 0.05
LATE_WRITE_S = 0.02  # a write that took longer completed, but is counted as late


class SerialDevice(BoardDevice):
    """A loop's board on a serial port, speaking the line protocol of docs/protocol.md."""

    def __init__(self, context: DeviceContext) -> None:
        super().__init__(context, CHANNELS, log, READ_TIMEOUT_S)
        self.port_name: str = context.options["port"]
        self.problems.link = self.port_name
        self.identity: wire.Identity | None = None
        self._port: serial.SerialBase | None = None
        self._write_lock = threading.Lock()
        self._pending: collections.deque[tuple[str, float]] = collections.deque()
        self.board_seq: int | None = None  # the sequence number of the board's last OK (None: not known)
        self._pending_lock = threading.Lock()

    # --- connection -------------------------------------------------------------------

    def claims(self) -> list[str]:
        return [f"serial-{os.path.realpath(self.port_name)}"] if "://" not in self.port_name else []

    def _open_port(self) -> serial.SerialBase:
        o = self.context.options
        port = serial.serial_for_url(self.port_name, baudrate=o["baudrate"], timeout=READ_TIMEOUT_S,
                                     write_timeout=write_timeout_for(self.port_name), do_not_open=True)
        if o["exclusive"] and hasattr(port, "exclusive"):
            port.exclusive = True  # no second program may open the board's port (POSIX ports)
        port.open()
        return port

    def open(self) -> None:
        try:
            self._port = self._open_port()
        except (serial.SerialException, OSError, ValueError) as exc:
            raise BoardError(f"cannot open serial port {self.port_name}: {exc}") from exc
        self._connected.set()
        self._reader = threading.Thread(target=self._run, name=f"serial-rx {self.name}", daemon=True)
        self._reader.start()
        self._request("ID?")
        self.wait_first_report(self.port_name, f"no status line (ST) from the board on {self.port_name}",
                               "is it powered, and is this its port and baud rate?")
        self.clear_stale_heartbeat_loss(self.port_name)

    def send_startup_clear(self) -> None:
        self._write(wire.heartbeat_line(wire.Heartbeat(self.heartbeat_counter)))
        self.heartbeat_counter = (self.heartbeat_counter + 1) & 0xFF
        self._request("CLR")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._connected.is_set():
            try:  # the session sent the safe state already; say it once more on the way out
                self._request(wire.set_line(wire.SetCommand(0.0, False, 0.0, 0)))  # its OK is expected
            except Exception as exc:
                log.warning("%s: final safe command not sent: %s", self.port_name, exc)
        self._stop.set()
        if self._reader is not None:
            self._reader.join(timeout=1.0)
        self._drop_port()

    def _drop_port(self) -> None:
        self._connected.clear()
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception as exc:
                log.debug("%s: close failed: %s", self.port_name, exc)

    def _lost(self, why: str) -> None:
        if not self._connected.is_set():
            return
        self._drop_port()
        with self._pending_lock:
            self._pending.clear()
        self.report_fault(f"serial port {self.port_name} lost ({why}); reconnecting")
        log.error("%s lost (%s); reconnecting", self.port_name, why)

    def _reconnect(self) -> None:
        port = self.reopen(self._open_port, self.port_name if "://" not in self.port_name else None,
                           f"serial port {self.port_name}")
        if port is not None:
            self._port = port
            self._connected.set()

    # --- receiving ----------------------------------------------------------------------

    def _run(self) -> None:
        splitter = wire.LineSplitter()
        while not self._stop.is_set():
            port = self._port
            if port is None or not self._connected.is_set():
                rest = splitter.reset()
                if rest:
                    self.problems.add("truncated lines", f"truncated line {rest[:80]!r} from {self.port_name} "
                                                         "(dropped)")
                self._reconnect()
                continue
            try:
                waiting = port.in_waiting
                if not waiting:
                    self.backlog.drained()
                data = port.read(max(1, waiting))
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                # pyserial raises TypeError/AttributeError from a port closed under it
                self._lost(f"{type(exc).__name__}: {exc}")
                continue
            for raw in splitter.feed(data):
                try:
                    self.take(raw)
                except Exception as exc:  # a bug in handling one line must not end reception
                    self.problems.add("handler errors", f"line {raw[:80]!r} from {self.port_name} could not be "
                                                        f"handled: {type(exc).__name__}: {exc}")

    def take(self, raw: bytes) -> None:
        """Handle one received line (the receive thread calls this)."""
        if not raw.endswith(b"\n"):
            self.problems.add("garbled lines", f"overlong line {raw[:80]!r}... from {self.port_name} (dropped)")
            return
        try:
            item = wire.parse_board_line(wire.unframe(raw))
        except wire.LineError as exc:
            self.problems.add(f"{exc.kind} lines", f"{exc} from {self.port_name} (dropped)")
            return
        if isinstance(item, wire.Status):
            self.mirror.board_status(item.peltier_c, item.tank_c, item.pump_duty_pct, item.flow_ml_min,
                                     item.fault_flags)
        elif isinstance(item, wire.Channel):
            self.mirror.channel(item.channel, item.status, item.value_c)
        elif isinstance(item, wire.Fault):
            self.report_fault(f"board on {self.port_name} reports {describe_fault(item.code, item.index)}")
        else:
            self._reply(item)

    def _reply(self, item: wire.Reply | wire.Identity) -> None:
        with self._pending_lock:
            index = self._match(item)
            skipped = [self._pending.popleft()[0] for _ in range(index)] if index is not None else []
            request = self._pending.popleft()[0] if index is not None else None
            if isinstance(item, wire.Reply) and item.code == 0 and request is not None:
                self.board_seq = item.seq
        for body in skipped:  # asked before the one answered: their replies were lost on the way
            self.problems.add("missing replies", f"no reply from the board on {self.port_name} to {body} "
                                                 f"(a later request's reply came first)")
        if request is None:
            if isinstance(item, wire.Reply) and item.code == wire.ERR_CHECKSUM:
                self.problems.add("lines corrupted on the way", f"board on {self.port_name} received a corrupted "
                                                                f"line (ERR 1 {item.text})")
            else:
                self.problems.add("unexpected replies", f"reply {_shown(item)} from {self.port_name} fits no "
                                                        f"request{self._expected()}")
            return
        if isinstance(item, wire.Identity):
            self.identity = item
            log.info("%s: board %s firmware %s, %d channels", self.port_name, item.model, item.firmware,
                     item.channels)
        elif item.code:
            self.report_fault(f"board on {self.port_name} refused {request}: ERR {item.code} {item.text}")

    def _match(self, item: wire.Reply | wire.Identity) -> int | None:
        """Where in the pending requests the one ``item`` answers is (call with the lock held)."""
        pending = [body for body, _ in self._pending]
        if isinstance(item, wire.Identity):
            return next((i for i, body in enumerate(pending) if body == "ID?"), None)
        commands = [i for i, body in enumerate(pending) if body != "ID?"]
        if item.code:  # ERR carries no sequence number: the oldest command asked
            return commands[0] if commands else None
        if self.board_seq is None:
            return commands[0] if commands else None
        sets = 0
        for i in commands:
            if pending[i] == "CLR":
                if item.seq == (self.board_seq + sets) & 0xFF:
                    return i
            else:
                sets += 1
                if item.seq == (self.board_seq + sets) & 0xFF:
                    return i
        return None

    def _expected(self) -> str:
        with self._pending_lock:
            waiting = [body for body, _ in self._pending]
        if not waiting:
            return ""
        seq = "" if self.board_seq is None else f", the board's last OK was {self.board_seq}"
        return f" (waiting for replies to {', '.join(waiting)}{seq})"

    def _expire_requests(self, now: float) -> None:
        timeout = self.context.options["reply_timeout_s"]
        with self._pending_lock:
            while self._pending and now - self._pending[0][1] > timeout:
                request, _ = self._pending.popleft()
                self.board_seq = None  # a reply was lost: the next OK tells where the board counts
                self.problems.add("missing replies", f"no reply from the board on {self.port_name} to {request} "
                                                     f"within {timeout:g} s")

    # --- the tick's side ------------------------------------------------------------------

    def upkeep(self) -> None:
        self._expire_requests(self.context.now())

    def write(self, command: BoardCommand, now: float) -> None:
        if self._closed:
            return
        setpoint = command.peltier_setpoint_c if command.peltier_enable else 0.0
        cmd = wire.SetCommand(round(setpoint, 2), command.peltier_enable, float(round(command.pump_duty_pct)),
                              int(command.valve_mask))
        key: Any = (cmd, command.clear_fault)
        if not self.command_pacer.due(key, now):
            return
        if command.clear_fault:
            self._request("CLR")
        self._request(wire.set_line(cmd))
        self.command_pacer.sent(key, now)

    def heartbeat(self, now: float, running: bool) -> None:
        if self._closed or not self.heartbeat_pacer.due(running, now):
            return
        self._write(wire.heartbeat_line(wire.Heartbeat(self.heartbeat_counter)))
        self.heartbeat_counter = (self.heartbeat_counter + 1) & 0xFF
        self.heartbeat_pacer.sent(running, now)

    def _request(self, body: str) -> None:
        """Send a line that the board answers; its reply is matched in order."""
        with self._pending_lock:
            self._pending.append((body, self.context.now()))
        try:
            self._write(body)
        except BoardError:
            with self._pending_lock:
                if self._pending and self._pending[-1][0] == body:
                    self._pending.pop()
            raise

    def _write(self, body: str) -> None:
        port = self._port
        if port is None or not self._connected.is_set():
            raise BoardError(f"serial port {self.port_name} is not connected (reconnecting)")
        try:
            with self._write_lock:
                took = write_all(port, wire.frame(body), self.context.options["write_timeout_s"])
        except WriteIncomplete as exc:  # the port is slow to take it, not gone: staleness judges the link
            raise BoardError(f"serial port {self.port_name}: write of {body!r} not done: {exc}") from exc
        except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
            self._lost(f"write failed: {type(exc).__name__}: {exc}")
            raise BoardError(f"serial port {self.port_name}: write failed: {exc}") from exc
        if took > LATE_WRITE_S:
            self.note_late_write(took, body)


def _shown(item: wire.Reply | wire.Identity) -> str:
    if isinstance(item, wire.Identity):
        return wire.identity_line(item)
    return wire.reply_line(item)
