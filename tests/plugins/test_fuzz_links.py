"""Fuzzing what crosses a link: frames and lines into the host's board devices and into the
emulated board, and requests into the daemon's socket. Nothing may raise, no reading or
command may leave its range, and the daemon must keep answering."""

from __future__ import annotations

import json
import math
import socket

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from skinframe.config.reader import parse_layout
from skinframe.lab.emulator.board import EmulatedBoard
from skinframe.lab.emulator.can_link import CanBoardLink
from skinframe.lab.emulator.serial_link import SerialBoardLink
from skinframe.plugin.interfaces import DeviceContext
from skinframe.records import ChannelStatus
from skinframe_plugins.can.device import CanDevice
from skinframe_plugins.serial import lines as wire
from skinframe_plugins.serial.device import SerialDevice
from tests.helpers.boards import bus_name, can_patch, serial_patch
from tests.helpers.common import FUZZ_DERANDOMIZE, ONE_PATCH, fuzz_cases
from tests.helpers.daemons import daemon_thread

pytestmark = pytest.mark.fuzz

FUZZ = settings(max_examples=fuzz_cases(300), derandomize=FUZZ_DERANDOMIZE, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])
WORDS = st.sampled_from(["ST", "TC", "FAULT", "OK", "ERR", "ID", "HB", "SET", "CLR", "ID?", "", "nan", "inf", "-1",
                         "1e999", "0", "63", "64", "FFFF", "10000", "25.5", "1.5e3", "-0", "x"])
LINE_BODIES = st.lists(WORDS, max_size=7).map(" ".join)


def board_lines() -> st.SearchStrategy[bytes]:
    """Raw bytes, checksummed lines of protocol-like words, and those with a byte flipped."""
    framed = LINE_BODIES.map(wire.frame)
    flipped = st.tuples(framed, st.integers(0, 400), st.integers(1, 255)).map(
        lambda t: t[0][:t[1] % len(t[0])] + bytes([t[0][t[1] % len(t[0])] ^ t[2]]) + t[0][t[1] % len(t[0]) + 1:])
    return st.one_of(st.binary(max_size=300).map(lambda b: b + b"\n"), framed, flipped)


def assert_readings_in_range(frame, status) -> None:
    assert set(np.unique(frame.status)) <= {int(s) for s in ChannelStatus}
    assert np.all(np.isnan(frame.values) | np.isfinite(frame.values))
    assert 0 <= status.fault_flags <= 0xFF
    assert math.isnan(status.pump_duty_pct) or 0 <= status.pump_duty_pct <= 255


def test_fuzzed_board_lines_never_raise_nor_give_readings_out_of_range():
    layout = parse_layout(serial_patch("loop://", ", connect_timeout_s: 0"))
    device = SerialDevice(DeviceContext("board1", "serial", layout.devices["board1"].options, layout))

    @FUZZ
    @given(st.lists(board_lines(), max_size=5))
    def check(lines: list[bytes]) -> None:
        for raw in lines:
            device.take(raw)
        assert_readings_in_range(device.read(0.0), device.status())

    check()
    assert sum(device.problems.counts.values()) > 0  # the fuzz did reach the checks


@pytest.mark.realtime
def test_fuzzed_can_frames_never_raise_nor_give_readings_out_of_range():
    layout = parse_layout(can_patch(bus_name(), ", connect_timeout_s: 0"))
    device = CanDevice(DeviceContext("board1", "can", layout.devices["board1"].options, layout))
    ids = st.one_of(st.sampled_from([0x000, 0x081, 0x101, 0x181, 0x201, 0x182, 0x202]), st.integers(0, 0x7FF))

    @FUZZ
    @given(st.lists(st.tuples(ids, st.binary(max_size=8), st.booleans(), st.booleans()), max_size=6))
    def check(frames: list[tuple[int, bytes, bool, bool]]) -> None:
        for frame_id, data, extended, remote in frames:
            device.take(can.Message(arbitration_id=frame_id, data=b"" if remote else data, is_extended_id=extended,
                                    is_remote_frame=remote, dlc=len(data)))
        frame, status = device.read(0.0), device.status()
        assert_readings_in_range(frame, status)
        assert math.isnan(status.pump_duty_pct) or 0 <= status.pump_duty_pct <= 100  # the DBC's range

    check()
    assert sum(device.problems.counts.values()) > 0


def command_in_range(board: EmulatedBoard) -> bool:
    a = board.applied
    return (-10 <= a.peltier_setpoint_c <= 60 or not a.peltier_enable) and 0 <= a.pump_duty_pct <= 100 \
        and 0 <= a.valve_mask <= 0xFFFF


@pytest.mark.realtime
def test_fuzzed_host_lines_never_drive_the_emulated_board_out_of_range():
    board = EmulatedBoard(parse_layout(ONE_PATCH), "board1", {"seed": 1})
    link = SerialBoardLink(board)
    host_bodies = st.one_of(LINE_BODIES, st.tuples(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5),
                                                   st.floats(-1e3, 1e3), st.integers(-1, 0x1FFFF)).map(
        lambda t: f"SET {t[0]} {t[1]} {t[2]} {t[3]:04X}" if t[3] >= 0 else f"SET {t[0]} {t[1]} {t[2]} -1"))

    @FUZZ
    @given(st.lists(st.one_of(host_bodies.map(wire.frame), board_lines()), max_size=6))
    def check(lines: list[bytes]) -> None:
        for raw in lines:
            link._take(raw)
        assert command_in_range(board)

    try:
        check()
    finally:
        link.close()
    assert board.commands > 0  # some fuzzed SETs were valid, and taken


@pytest.mark.realtime
def test_fuzzed_can_frames_never_drive_the_emulated_board_out_of_range():
    board = EmulatedBoard(parse_layout(ONE_PATCH), "board1", {"seed": 1})
    channel = bus_name()
    host = can.Bus(interface="virtual", channel=channel)
    link = CanBoardLink(board, can.Bus(interface="virtual", channel=channel), 1)

    lengths = {0x000: 2, 0x101: 8, 0x181: 8, 0x7FF: 3}
    exact = st.sampled_from(sorted(lengths)).flatmap(
        lambda i: st.tuples(st.just(i), st.binary(min_size=lengths[i], max_size=lengths[i])))
    anything = st.tuples(st.sampled_from(sorted(lengths)), st.binary(max_size=8))

    @FUZZ
    @given(st.lists(st.one_of(exact, exact, anything), max_size=6))
    def check(frames: list[tuple[int, bytes]]) -> None:
        for frame_id, data in frames:
            host.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
            link.receive(0.0)
        assert command_in_range(board)

    try:
        check()
    finally:
        host.shutdown()
        link.close()
    assert board.commands > 0 and board.heartbeats > 0


@pytest.mark.realtime
def test_fuzzed_requests_never_disturb_the_daemon(tmp_path):
    sock = tmp_path / "skin.sock"
    keys = st.sampled_from(["op", "patch", "target_c", "loop", "since", "follow", "phase", "kinds", "token"])
    values = st.one_of(st.none(), st.booleans(), st.integers(-2, 10**20), st.floats(allow_nan=False),
                       st.text(max_size=12), st.sampled_from(["status", "set", "pause", "events", "clear", "arm",
                                                              "arm.*", "arm.front"]),
                       st.lists(st.text(max_size=5), max_size=3))
    requests = st.one_of(st.dictionaries(keys, values, max_size=5).map(lambda d: json.dumps(d).encode() + b"\n"),
                         st.binary(max_size=200).filter(lambda b: b"\n" not in b).map(lambda b: b + b"\n"))

    with daemon_thread(ONE_PATCH, sock) as daemon:
        conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        conn.settimeout(10)
        conn.connect(str(sock))
        replies = conn.makefile("rb")

        @settings(max_examples=fuzz_cases(200), derandomize=FUZZ_DERANDOMIZE, deadline=None,
                  suppress_health_check=[HealthCheck.too_slow])
        @given(requests)
        def check(request: bytes) -> None:
            try:
                body = json.loads(request)
            except ValueError:
                body = None
            if isinstance(body, dict) and body.get("op") == "events":
                return  # a stream, not a request-reply: covered by the daemon tests
            conn.sendall(request)
            reply = json.loads(replies.readline())
            assert isinstance(reply.get("ok"), bool) and (reply["ok"] or reply.get("error"))

        check()
        conn.close()
        # whatever was set or paused, the guard's limits held, and the daemon still answers
        for p in daemon.skin.layout.patches():
            lr, j = daemon.skin.loop_of_patch(p.name)
            assert 15 <= lr.target[j] <= 41
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(10)
            s.connect(str(sock))
            s.sendall(b'{"op": "status"}\n')
            assert json.loads(s.makefile("rb").readline())["ok"] is True
