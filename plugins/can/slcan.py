"""SLCAN (the Lawicel ASCII protocol of most cheap USB-CAN adapters) as a python-can bus
that reads in blocks and survives anything the wire carries.

python-can's own ``slcan`` bus reads one byte per call (about 9 times the CPU of a serial
board's reader), raises ``ValueError``/``IndexError`` out of ``recv`` on a short or non-hex
line, and is stuck for good once non-UTF-8 bytes reach its buffer. :class:`SlcanBus` is a
drop-in ``can.BusABC`` (python-can's option names, so other tools work with it too) that:

- reads whatever the port has in one call and splits it into lines;
- drops a line it cannot take, keeping why in :attr:`SlcanBus.dropped` (the ``can``
  device counts and reports them), and goes on with the next;
- writes a frame within ``timeout`` or raises: a write that completed, however late, is
  not a failure (pyserial's ``write_timeout`` raises whenever the call was slow).

:class:`LineCodec` is the format both ways; the emulated board uses it on the other end.
"""

from __future__ import annotations

import os
import select
import time
from collections import deque
from typing import Any

import can
import serial

from skinframe_plugins._boards.writes import write_all, write_timeout_for

BITRATES = {10000: "S0", 20000: "S1", 50000: "S2", 100000: "S3", 125000: "S4", 250000: "S5", 500000: "S6",
            800000: "S7", 1000000: "S8"}
MAX_LINE = 64  # the longest SLCAN line of a classic frame is 27 characters ("T" + 8 + 1 + 16 + timestamp 4)
OK, ERROR = b"\r", b"\x07"


class LineCodec:
    """SLCAN lines to ``can.Message`` and back: ``t``/``T`` data, ``r``/``R`` remote frames."""

    def __init__(self) -> None:
        self._buffer = bytearray()

    @staticmethod
    def encode(msg: can.Message) -> bytes:
        """The line that sends ``msg`` (with its ``\\r``)."""
        if msg.is_extended_id:
            head = f"{'R' if msg.is_remote_frame else 'T'}{msg.arbitration_id:08X}{msg.dlc:d}"
        else:
            head = f"{'r' if msg.is_remote_frame else 't'}{msg.arbitration_id:03X}{msg.dlc:d}"
        body = "" if msg.is_remote_frame else bytes(msg.data).hex().upper()
        return (head + body).encode("ascii") + OK

    def feed(self, data: bytes) -> tuple[list[can.Message], list[str]]:
        """Frames complete in what has arrived so far, and why each line that was not one was
        dropped. Replies to commands (a bare ``\\r``, or the error bell) are neither."""
        self._buffer.extend(data)
        frames: list[can.Message] = []
        dropped: list[str] = []
        start = 0
        buf = self._buffer
        for i, byte in enumerate(buf):
            if byte not in (0x0D, 0x07):
                continue
            line = bytes(buf[start:i])
            start = i + 1
            if not line:
                continue  # an OK (or error) reply to a command
            try:
                frames.append(self.decode(line))
            except ValueError as exc:
                dropped.append(str(exc))
        del buf[:start]
        if len(buf) > MAX_LINE:  # no terminator in sight: line noise, not a frame
            dropped.append(f"overlong SLCAN line {bytes(buf[:32])!r}... ({len(buf)} bytes without a \\r)")
            buf.clear()
        return frames, dropped

    @staticmethod
    def decode(line: bytes) -> can.Message:
        """One line (without its ``\\r``) as a message; ``ValueError`` saying why not."""
        try:
            text = line.decode("ascii")
        except UnicodeDecodeError:
            raise ValueError(f"SLCAN line {line[:32]!r} is not ASCII") from None
        kind = text[0]
        extended = kind in "TRx"
        if kind not in "tTrRx":
            raise ValueError(f"SLCAN line {text[:32]!r} is no frame (it starts with {kind!r})")
        width = 8 if extended else 3
        try:
            ident = int(text[1:1 + width], 16)
            dlc = int(text[1 + width], 16)
        except (ValueError, IndexError):
            raise ValueError(f"SLCAN line {text[:32]!r} is too short or not hex") from None
        if len(text[1:1 + width]) != width or dlc > 8 or ident >= (1 << (29 if extended else 11)):
            raise ValueError(f"SLCAN line {text[:32]!r} has a bad identifier or length")
        remote = kind in "rR"
        payload = text[2 + width:2 + width + 2 * dlc]
        if not remote and len(payload) != 2 * dlc:
            raise ValueError(f"SLCAN line {text[:32]!r} has fewer data bytes than its length {dlc}")
        try:
            data = b"" if remote else bytes.fromhex(payload)
        except ValueError:
            raise ValueError(f"SLCAN line {text[:32]!r} has data that is not hex") from None
        return can.Message(arbitration_id=ident, is_extended_id=extended, is_remote_frame=remote, dlc=dlc,
                           data=data, timestamp=time.time())


class SlcanBus(can.BusABC):
    """An SLCAN adapter on a serial port (or a pseudo-terminal), read in blocks.

    :param channel: the port, e.g. ``/dev/ttyACM0`` (``PORT@BAUD`` sets the baud rate too).
    :param bitrate: the CAN bit rate (one of :data:`BITRATES`); or ``btr``, the adapter's
        bit timing register value.
    :param tty_baudrate: the serial port's baud rate (115200).
    :param sleep_after_open: seconds to wait after opening (adapters that reset on open need
        about 2; a pseudo-terminal none). Default 0.
    :param rtscts: hardware flow control.
    :param listen_only: open the adapter listen-only (``L``) instead of normally (``O``).
    """

    def __init__(self, channel: str, bitrate: int | None = None, btr: str | None = None, tty_baudrate: int = 115200,
                 sleep_after_open: float = 0.0, rtscts: bool = False, listen_only: bool = False,
                 timeout: float = 0.001, **kwargs: Any) -> None:
        if not channel:
            raise ValueError("SLCAN needs a serial port as its channel")
        if bitrate is not None and btr is not None:
            raise ValueError("give bitrate or btr, not both")
        if bitrate is not None and bitrate not in BITRATES:
            raise ValueError(f"SLCAN bit rate {bitrate} is none of {sorted(BITRATES)}")
        port, _, baud = channel.partition("@")
        try:
            self.port = serial.serial_for_url(port, baudrate=int(baud) if baud else tty_baudrate, rtscts=rtscts,
                                              timeout=0, write_timeout=write_timeout_for(port))
        except (serial.SerialException, OSError, ValueError) as exc:
            raise can.CanInitializationError(f"cannot open SLCAN port {port}: {exc}") from exc
        self.channel_info = f"SLCAN {port}"
        self.codec = LineCodec()
        self._frames: deque[can.Message] = deque()
        self.dropped: deque[str] = deque(maxlen=1000)
        """Why each line that was not a frame was dropped, oldest first (the reader drains it)."""
        self.late_writes = 0
        """Frames whose write completed but took longer than the ``timeout`` asked for."""
        try:
            self._fd: int | None = self.port.fileno()
        except Exception:  # a URL handler without a file descriptor (loop://)
            self._fd = None
        if sleep_after_open:
            time.sleep(sleep_after_open)
        setup = ["C", BITRATES[bitrate] if bitrate is not None else (f"s{btr}" if btr else ""),
                 "L" if listen_only else "O"]
        for command in setup:
            if command:
                self._write((command + "\r").encode("ascii"), 0.5)
        super().__init__(channel, **kwargs)

    # --- receiving ---------------------------------------------------------------------

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._frames:
            wait = None if deadline is None else max(0.0, deadline - time.monotonic())
            data = self._read_block(wait)
            if data:
                frames, dropped = self.codec.feed(data)
                self._frames.extend(frames)
                self.dropped.extend(dropped)
            elif deadline is not None and time.monotonic() >= deadline:
                return None, False
        return self._frames.popleft(), False

    def _read_block(self, wait: float | None) -> bytes:
        try:
            if self._fd is not None:
                ready, _, _ = select.select([self._fd], [], [], wait)
                if not ready:
                    return b""
                data = os.read(self._fd, 4096)
                if not data:
                    raise can.CanOperationError(f"{self.channel_info}: the port was closed (end of file)")
                return data
            data = self.port.read(max(1, self.port.in_waiting))
            if not data and wait:
                time.sleep(min(wait, 0.01))
            return bytes(data)
        except (OSError, serial.SerialException, TypeError, AttributeError) as exc:
            raise can.CanOperationError(f"{self.channel_info}: read failed: {exc}") from exc

    # --- sending -----------------------------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._write(self.codec.encode(msg), timeout)

    def _write(self, line: bytes, timeout: float | None) -> None:
        """Write all of ``line`` within ``timeout`` (None: as long as it takes), else raise
        ``CanOperationError``; a write that finished late is only counted (:attr:`late_writes`)."""
        try:
            took = write_all(self.port, line, timeout)
        except (OSError, serial.SerialException, TypeError, AttributeError) as exc:
            raise can.CanOperationError(f"{self.channel_info}: write failed: {exc}") from exc
        if timeout is not None and took > timeout:
            self.late_writes += 1

    # --- the rest of BusABC ------------------------------------------------------------

    def fileno(self) -> int:
        if self._fd is None:
            raise NotImplementedError("this SLCAN port has no file descriptor")
        return self._fd

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        try:
            self._write(b"C\r", 0.1)
        except can.CanError:
            pass  # the adapter is gone already
        try:
            self.port.close()
        except Exception:
            pass
