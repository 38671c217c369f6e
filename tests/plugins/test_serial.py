"""The serial device kind: docs/protocol.md's lines to the byte, and a line that misbehaves."""

from __future__ import annotations

import math

import pytest

from skinframe.config.reader import parse_layout
from skinframe.errors import BoardTimeout
from skinframe.plugin.interfaces import DeviceContext
from skinframe.records import BoardCommand
from skinframe_plugins.serial import lines as wire
from skinframe_plugins.serial.device import SerialDevice
from tests.helpers.boards import loop_device, serial_patch
from tests.helpers.common import wait_until

# Checksums computed by hand (XOR of the bytes before '*'), e.g. "HB 5": 0x48^0x42^0x20^0x35 = 0x1F.
HOST_LINES = [
    (wire.Heartbeat(5), wire.heartbeat_line, b"HB 5*1F\n"),
    (wire.SetCommand(25.5, True, 80, 0x0005), wire.set_line, b"SET 25.50 1 80 0005*52\n"),
]
BOARD_LINES = [
    (wire.Status(31.25, 22.5, 60, 450.5, 0x09), wire.status_line, b"ST 31.25 22.50 60 450.5 09*02\n"),
    (wire.Channel(12, 0, 29.1234), wire.channel_line, b"TC 12 0 29.1234*25\n"),
    (wire.Fault(0x0008, 12), wire.fault_line, b"FAULT 0008 12*41\n"),
    (wire.Reply(0, 7), wire.reply_line, b"OK 7*13\n"),
    (wire.Reply(4, 0, "out of range"), wire.reply_line, b"ERR 4 out of range*69\n"),
    (wire.Identity("SKB-1", "emu-1.0", 64), wire.identity_line, b"ID SKB-1 emu-1.0 64*16\n"),
]


@pytest.mark.parametrize("item,format_line,raw", HOST_LINES + BOARD_LINES)
def test_every_line_is_framed_as_the_protocol_says(item, format_line, raw):
    assert wire.frame(format_line(item)) == raw


@pytest.mark.parametrize("item,format_line,raw", BOARD_LINES)
def test_every_board_line_parses_from_its_bytes(item, format_line, raw):
    assert wire.parse_board_line(wire.unframe(raw)) == item


def test_host_lines_parse_on_the_board_side():
    assert wire.parse_host_line(wire.unframe(b"HB 5*1F\n")) == wire.Heartbeat(5)
    assert wire.parse_host_line(wire.unframe(b"SET 25.50 1 80 0005*52\n")) == wire.SetCommand(25.5, True, 80, 5)
    assert wire.parse_host_line(wire.unframe(b"CLR*5D\n")) == wire.Clear()
    assert wire.parse_host_line(wire.unframe(b"ID?*32\n")) == wire.Identify()


@pytest.mark.parametrize("raw,kind,code", [
    (b"HB 5*1E\n", "checksum", 1),                 # wrong checksum
    (b"HB 5\n", "checksum", 1),                    # none
    (b"HB 5*1f\n", "checksum", 1),                 # lower-case hex is not the protocol's
    (b"HB \xff5*1F\n", "garbled", 1),              # not ASCII
    (b"X" * 300 + b"*00\n", "garbled", 3),          # longer than any line
])
def test_bad_lines_are_refused_with_the_boards_error_code(raw, kind, code):
    with pytest.raises(wire.LineError) as err:
        wire.unframe(raw)
    assert (err.value.kind, err.value.code) == (kind, code)


@pytest.mark.parametrize("line,code,words", [
    ("FOO 1", 2, "unknown command 'FOO'"),
    ("SET 25 1 80", 3, "SET needs 4 arguments, got 3"),
    ("SET 25 2 80 0005", 4, "enable 2 outside 0..1"),
    ("SET 25 1 80 5", 3, "valve_mask '5' is not 4 hex digits"),
    ("SET nan 1 80 0005", 3, "not a finite number"),
    ("HB x", 3, "counter 'x' is not a whole number"),
])
def test_malformed_host_commands_get_the_protocols_error_codes(line, code, words):
    with pytest.raises(wire.LineError, match=words) as err:
        wire.parse_host_line(line)
    assert err.value.code == code


def test_the_splitter_cuts_lines_across_reads_and_bounds_a_line_without_end():
    s = wire.LineSplitter()
    assert s.feed(b"ST 1 2") == [] and s.feed(b" 3\nTC 1") == [b"ST 1 2 3\n"]
    assert s.reset() == b"TC 1"
    assert s.feed(b"x" * 300) == [b"x" * 300]  # handed back (to be counted as garbled), not kept


def test_board_lines_fill_channels_and_status_and_bad_ones_are_counted_not_taken():
    device = loop_device()
    device.open()  # sends ID? (comes back as an unknown line: counted)
    try:
        device.clock["t"] = 4.0
        port = device._port
        port.write(wire.frame("ST 31.25 22.50 60 450.5 00"))
        port.write(wire.frame("TC 12 0 29.1234"))
        port.write(b"TC 13 0 29.1234*25\n")           # bad checksum
        port.write(b"TC 14 0 29.1234\n")              # no checksum
        port.write(wire.frame("TC 99 0 29.1234"))      # no channel 99
        port.write(b"ST 31.25 22.*13\nTC 1")           # cut short, then one cut off by ...
        port.write(b"\xff\xfe*00\n")                  # ... bytes that are not ASCII
        port.write(wire.frame("FAULT 0008 12"))
        assert wait_until(lambda: sum(device.problems.counts.values()) >= 6)
        assert wait_until(lambda: device.pending_faults)
    finally:
        device.close()
    frame = device.read(4.0)
    assert frame.values[12] == pytest.approx(29.1234) and frame.stamp[12] == 4.0
    assert not math.isfinite(frame.values[13]) and not math.isfinite(frame.values[14])
    s = device.status()
    assert (s.peltier_c, s.tank_c, s.pump_duty_pct, s.flow_ml_min, s.fault_flags) == (31.25, 22.5, 60, 450.5, 0)
    counts = device.problems.counts
    assert counts["checksum lines"] == 3  # wrong, missing, and the ST cut short
    assert counts["out of range lines"] == 1
    assert counts["garbled lines"] == 2  # the ID? request echoed back, and 'TC 1' glued to the non-ASCII bytes
    faults = list(device.pending_faults)
    assert any("reports temperature channel fault (0x0008) at channel 12" in f for f in faults)
    assert any("bad checksum in 'TC 13 0 29.1234*25\\n' (expected *24)" in f for f in faults)


def test_replies_are_matched_to_requests_and_refusals_and_silence_reported():
    device = loop_device(reply_timeout_s=0.5)
    device.open()
    try:
        port = device._port  # the ID? request echoes back as a line no board sends: it is never answered
        assert wait_until(lambda: device.problems.counts["garbled lines"] == 1)
        device.clock["t"] = 1.0
        device.read(1.0)
        assert any("no reply from the board on loop:// to ID? within 0.5 s" in f for f in device.pending_faults)
        device.pending_faults.clear()
        device._pending.append(("SET 99.00 1 80 0001", 1.0))
        port.write(b"ERR 4 out of range*69\n")
        assert wait_until(lambda: device.pending_faults)
        assert device.pending_faults[0] == "board on loop:// refused SET 99.00 1 80 0001: ERR 4 out of range"
        port.write(b"OK 3*" + wire.checksum("OK 3").encode() + b"\n")  # a reply to nothing asked
        assert wait_until(lambda: device.problems.counts["unexpected replies"] == 1)
    finally:
        device.close()


def _reply(port, body: str) -> None:
    port.write(wire.frame(body))


def test_an_unsolicited_ok_is_not_taken_for_a_pending_request():
    """An OK that the board's sequence number does not fit is reported and left unmatched, so
    a later ERR is still attributed to the request it answers."""
    device = loop_device(reply_timeout_s=5.0)
    device.open()
    try:
        port = device._port
        assert wait_until(lambda: device.problems.counts["garbled lines"] == 1)  # the ID? echo
        with device._pending_lock:
            device._pending.clear()
        device.board_seq = 5
        device._pending.append(("SET 30.00 1 80 0001", 0.0))
        _reply(port, "OK 999")  # not a sequence number at all (0..255)
        _reply(port, "OK 9")  # one the board cannot have given to that SET (5 + 1 expected)
        assert wait_until(lambda: device.problems.counts["unexpected replies"] == 1)
        assert device.problems.counts["out of range lines"] == 1
        assert list(device._pending) == [("SET 30.00 1 80 0001", 0.0)]
        assert any("reply OK 9 from loop:// fits no request (waiting for replies to SET 30.00 1 80 0001, the "
                   "board's last OK was 5)" in f for f in device.pending_faults)
        device.pending_faults.clear()
        _reply(port, "ERR 4 out of range")
        assert wait_until(lambda: device.pending_faults)
        assert device.pending_faults[0] == "board on loop:// refused SET 30.00 1 80 0001: ERR 4 out of range"
        assert not device._pending
    finally:
        device.close()


def test_replies_are_matched_by_the_boards_sequence_number_and_a_lost_one_is_reported():
    device = loop_device(reply_timeout_s=5.0)
    device.open()
    try:
        port = device._port
        assert wait_until(lambda: device.problems.counts["garbled lines"] == 1)
        with device._pending_lock:
            device._pending.clear()
        device.board_seq = 254
        for body in ("SET 30.00 1 80 0001", "CLR", "SET 31.00 1 80 0001"):
            device._pending.append((body, 0.0))
        _reply(port, "OK 0")  # the second SET's (254 + 2, wrapped): the first SET's and CLR's were lost
        assert wait_until(lambda: device.problems.counts["missing replies"] == 2)
        assert not device._pending and device.board_seq == 0
        assert device.problems.counts["unexpected replies"] == 0
        device._pending.extend([("CLR", 0.0), ("SET 32.00 1 80 0001", 0.0)])
        _reply(port, "OK 0")  # a CLR leaves the count
        _reply(port, "OK 1")
        assert wait_until(lambda: not device._pending)
        assert device.board_seq == 1 and device.problems.counts["missing replies"] == 2
    finally:
        device.close()


def test_the_host_writes_commands_on_change_and_every_period_and_clears_with_clr():
    device = loop_device()
    device.open()
    try:
        cmd = BoardCommand(25.5, True, 80.0, 0b101)
        device.write(cmd, 0.0)
        device.heartbeat(0.0, True)
        device.write(cmd, 0.04)  # unchanged, not due
        device.write(BoardCommand(25.5, True, 80.0, 0b101, clear_fault=True), 0.06)
        sent = [device._pending[i][0] for i in range(len(device._pending))]
    finally:
        device.close()
    assert sent[:4] == ["ID?", "SET 25.50 1 80 0005", "CLR", "SET 25.50 1 80 0005"]


def test_opening_a_port_that_is_not_there_is_one_clear_error(tmp_path):
    from skinframe.errors import BoardError
    layout = parse_layout(serial_patch(str(tmp_path / "nothing")))
    device = SerialDevice(DeviceContext("board1", "serial", layout.devices["board1"].options, layout))
    with pytest.raises(BoardError, match=r"cannot open serial port .*nothing"):
        device.open()


def test_a_port_where_no_board_answers_times_out_clearly():
    layout = parse_layout(serial_patch("loop://", ", connect_timeout_s: 0.2"))
    device = SerialDevice(DeviceContext("board1", "serial", layout.devices["board1"].options, layout))
    with pytest.raises(BoardTimeout, match=r"no status line \(ST\) from the board on loop:// within 0.2 s"):
        device.open()
