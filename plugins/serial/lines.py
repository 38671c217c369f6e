"""The reference board's serial line protocol (docs/protocol.md): checksummed ASCII lines.

Every line is ``BODY*HH\\n``, HH the XOR of the body's bytes as two upper-case hex
digits (as in NMEA 0183). Both sides use this module: the host to frame its commands and
parse the board's lines, the emulated board the other way round.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from skinframe.errors import LineError

MAX_LINE = 256
ERR_CHECKSUM, ERR_UNKNOWN, ERR_ARGUMENT, ERR_RANGE, ERR_NOT_NOW = 1, 2, 3, 4, 5
ERROR_WORDS = {ERR_CHECKSUM: "checksum", ERR_UNKNOWN: "unknown command", ERR_ARGUMENT: "bad argument",
               ERR_RANGE: "out of range", ERR_NOT_NOW: "not allowed now"}


def checksum(body: str | bytes) -> str:
    """The two hex digits of a line's checksum: the XOR of every byte of ``body``."""
    data = body.encode("ascii") if isinstance(body, str) else body
    x = 0
    for b in data:
        x ^= b
    return f"{x:02X}"


def frame(body: str) -> bytes:
    """``body`` as a line on the wire, checksum and newline added."""
    return f"{body}*{checksum(body)}\n".encode("ascii")


def unframe(raw: bytes) -> str:
    """The body of a received line, its checksum verified; raises :class:`LineError`."""
    line = raw.rstrip(b"\r\n")
    if len(line) > MAX_LINE:
        raise LineError("garbled", ERR_ARGUMENT, f"line of {len(line)} bytes (at most {MAX_LINE})")
    star = line.rfind(b"*")
    if star < 0 or len(line) - star != 3:
        raise LineError("checksum", ERR_CHECKSUM, f"no checksum in {_shown(raw)}")
    body, given = line[:star], line[star + 1:]
    try:
        text = body.decode("ascii")
    except UnicodeDecodeError:
        raise LineError("garbled", ERR_CHECKSUM, f"bytes that are not ASCII in {_shown(raw)}") from None
    if given.decode("ascii", "replace") != checksum(body):
        raise LineError("checksum", ERR_CHECKSUM, f"bad checksum in {_shown(raw)} "
                                                  f"(expected *{checksum(body)})")
    if any(ord(c) < 0x20 for c in text):
        raise LineError("garbled", ERR_ARGUMENT, f"control characters in {_shown(raw)}")
    return text


class LineSplitter:
    """Cuts a byte stream into lines; a run of bytes with no newline longer than a line
    can be is given back as an overlong (hence garbled) line rather than kept forever."""

    def __init__(self) -> None:
        self._buffer = b""

    def feed(self, data: bytes) -> list[bytes]:
        """Complete lines (newline included) in ``data`` and what came before it."""
        buf = self._buffer + data
        out = []
        while True:
            end = buf.find(b"\n")
            if end < 0:
                break
            out.append(buf[:end + 1])
            buf = buf[end + 1:]
        if len(buf) > MAX_LINE + 8:
            out.append(buf)
            buf = b""
        self._buffer = buf
        return out

    def reset(self) -> bytes:
        """Drop and return the unfinished line (the port went away in the middle of it)."""
        rest, self._buffer = self._buffer, b""
        return rest


def _shown(raw: bytes) -> str:
    return repr(raw[:80].decode("ascii", "backslashreplace"))


def _number(word: str, what: str, line: str) -> float:
    try:
        value = float(word)
    except ValueError:
        raise LineError("garbled", ERR_ARGUMENT, f"{what} {word!r} is not a number in {line!r}") from None
    if not math.isfinite(value):
        raise LineError("garbled", ERR_ARGUMENT, f"{what} {word!r} is not a finite number in {line!r}")
    return value


def _integer(word: str, what: str, line: str, base: int = 10, low: int = 0, high: int | None = None) -> int:
    try:
        value = int(word, base)
    except ValueError:
        raise LineError("garbled", ERR_ARGUMENT, f"{what} {word!r} is not a{' hex' if base == 16 else ''} "
                                                 f"whole number in {line!r}") from None
    if value < low or (high is not None and value > high):
        raise LineError("out of range", ERR_RANGE, f"{what} {value} outside {low}..{high} in {line!r}")
    return value


def _words(line: str, count: int) -> list[str]:
    words = line.split()
    if len(words) != count:
        raise LineError("garbled", ERR_ARGUMENT, f"{words[0] if words else 'empty line'} needs {count - 1} "
                                                 f"argument{'s' if count != 2 else ''}, got {len(words) - 1}: "
                                                 f"{line!r}")
    return words


# --- board to host ------------------------------------------------------------------


@dataclass(frozen=True)
class Status:
    """``ST``: the board's status."""

    peltier_c: float
    tank_c: float
    pump_duty_pct: float
    flow_ml_min: float
    fault_flags: int


@dataclass(frozen=True)
class Channel:
    """``TC``: one channel's reading."""

    channel: int
    status: int
    value_c: float


@dataclass(frozen=True)
class Fault:
    """``FAULT``: a new fault."""

    code: int
    index: int


@dataclass(frozen=True)
class Reply:
    """``OK <seq>`` or ``ERR <code> <text>`` (``code`` 0 for OK)."""

    code: int
    seq: int = 0
    text: str = ""


@dataclass(frozen=True)
class Identity:
    """``ID <model> <firmware> <channels>``."""

    model: str
    firmware: str
    channels: int


BoardLine = Status | Channel | Fault | Reply | Identity


def parse_board_line(line: str) -> BoardLine:
    """One board line's meaning; raises :class:`LineError` for anything malformed."""
    head = line.split(" ", 1)[0]
    if head == "ST":
        w = _words(line, 6)
        return Status(_number(w[1], "peltier_temp", line), _number(w[2], "tank_temp", line),
                      _number(w[3], "pump_duty", line), _number(w[4], "flow", line),
                      _integer(w[5], "fault_flags", line, 16, 0, 0xFF))
    if head == "TC":
        w = _words(line, 4)
        return Channel(_integer(w[1], "channel", line, 10, 0, 63), _integer(w[2], "status", line, 10, 0, 4),
                       _number(w[3], "temperature", line))
    if head == "FAULT":
        w = _words(line, 3)
        return Fault(_integer(w[1], "code", line, 16, 0, 0xFFFF), _integer(w[2], "index", line, 10, 0, 0xFF))
    if head == "OK":
        w = _words(line, 2)
        return Reply(0, _integer(w[1], "seq", line, 10, 0, 255))
    if head == "ERR":
        w = line.split(" ", 2)
        if len(w) < 2:
            raise LineError("garbled", ERR_ARGUMENT, f"ERR without a code: {line!r}")
        return Reply(_integer(w[1], "code", line, 10, 1, 255), text=w[2] if len(w) > 2 else "")
    if head == "ID":
        w = _words(line, 4)
        return Identity(w[1], w[2], _integer(w[3], "channels", line, 10, 0, 64))
    raise LineError("garbled", ERR_UNKNOWN, f"unknown line {line!r}")


def status_line(s: Status) -> str:
    return (f"ST {s.peltier_c:.2f} {s.tank_c:.2f} {s.pump_duty_pct:.0f} {s.flow_ml_min:.1f} "
            f"{s.fault_flags:02X}")


def channel_line(c: Channel) -> str:
    return f"TC {c.channel} {c.status} {c.value_c:.4f}"


def fault_line(f: Fault) -> str:
    return f"FAULT {f.code:04X} {f.index}"


def reply_line(r: Reply) -> str:
    return f"OK {r.seq}" if r.code == 0 else f"ERR {r.code} {r.text or ERROR_WORDS.get(r.code, 'error')}"


def identity_line(i: Identity) -> str:
    return f"ID {i.model} {i.firmware} {i.channels}"


# --- host to board ------------------------------------------------------------------


@dataclass(frozen=True)
class Heartbeat:
    """``HB <counter>``."""

    counter: int


@dataclass(frozen=True)
class SetCommand:
    """``SET <setpoint> <enable> <pump_duty> <valve_mask hex4>`` (range checks are the board's)."""

    setpoint_c: float
    enable: bool
    pump_duty_pct: float
    valve_mask: int


@dataclass(frozen=True)
class Clear:
    """``CLR``."""


@dataclass(frozen=True)
class Identify:
    """``ID?``."""


HostLine = Heartbeat | SetCommand | Clear | Identify


def parse_host_line(line: str) -> HostLine:
    """One host line's meaning; raises :class:`LineError` (code 2 unknown, 3 bad argument)."""
    head = line.split(" ", 1)[0]
    if head == "HB":
        w = _words(line, 2)
        return Heartbeat(_integer(w[1], "counter", line))
    if head == "SET":
        w = _words(line, 5)
        enable = _integer(w[2], "enable", line, 10, 0, 1)
        if len(w[4]) != 4:
            raise LineError("garbled", ERR_ARGUMENT, f"valve_mask {w[4]!r} is not 4 hex digits in {line!r}")
        return SetCommand(_number(w[1], "setpoint", line), bool(enable), _number(w[3], "pump_duty", line),
                          _integer(w[4], "valve_mask", line, 16, 0, 0xFFFF))
    if head == "CLR":
        _words(line, 1)
        return Clear()
    if head == "ID?":
        _words(line, 1)
        return Identify()
    raise LineError("garbled", ERR_UNKNOWN, f"unknown command {head!r}")


def heartbeat_line(h: Heartbeat) -> str:
    return f"HB {h.counter}"


def set_line(c: SetCommand) -> str:
    return f"SET {c.setpoint_c:.2f} {int(c.enable)} {c.pump_duty_pct:.0f} {c.valve_mask:04X}"
