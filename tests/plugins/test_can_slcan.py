"""CAN through an SLCAN adapter (a pseudo-terminal, the emulated board behind it): line noise
the wire can carry never stops reception, an adapter pulled out and plugged back in is
reopened, and writes that complete late are not failures."""

from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Iterator

import can
import pytest

from skinframe.config import parse_layout
from skinframe.lab.emulator import emulate_slcan
from skinframe.plugin import DeviceContext
from skinframe.records import BoardCommand
from skinframe_plugins._boards.writes import WriteIncomplete, write_all
from skinframe_plugins.can.device import CanDevice
from skinframe_plugins.can.slcan import LineCodec
from tests.helpers.boards import loop_device, slcan_patch
from tests.helpers.common import wait_until


@contextmanager
def adapter(tmp_path) -> Iterator[tuple[CanDevice, object]]:
    """A host's CAN device on an SLCAN pty, the emulated board behind it; both closed after."""
    link = tmp_path / "slcan"
    layout = parse_layout(slcan_patch(str(link)))
    board = emulate_slcan(layout, "board1", link=link, options={"seed": 3})
    device = CanDevice(DeviceContext("board1", "can", layout.devices["board1"].options, layout,
                                     now=time.monotonic))
    try:
        device.open()
        yield device, board
    finally:
        device.close()
        board.stop()


def fresh(device: CanDevice, within_s: float = 0.5) -> bool:
    return time.monotonic() - device.status().stamp < within_s


def test_the_line_codec_takes_frames_and_drops_the_rest_with_a_reason():
    codec = LineCodec()
    msg = can.Message(arbitration_id=0x181, data=bytes.fromhex("35 0C 6A FF 3C 99 11 00"), is_extended_id=False)
    assert LineCodec.encode(msg) == b"t1818350C6AFF3C991100\r"
    frames, dropped = codec.feed(b"t18183")  # a line cut by a read is kept for the next
    assert frames == [] and dropped == []
    noise = b"50C6AFF3C991100\rt12\rtZZZ1FF\r\xff\xfe\xfd\xfc\rT1234\r\r\x07" + b"x" * 80
    frames, dropped = codec.feed(noise + b"\rT0000018110A\r")
    assert [(f.arbitration_id, f.data.hex()) for f in frames] == [(0x181, "350c6aff3c991100"), (0x181, "0a")]
    assert frames[1].is_extended_id and not frames[0].is_extended_id
    assert len(dropped) == 5
    assert "SLCAN line 't12' is too short or not hex" in dropped[0]
    assert "not hex" in dropped[1] and "is not ASCII" in dropped[2]
    assert "bad identifier or length" in dropped[3] or "too short" in dropped[3]


@pytest.mark.realtime
def test_line_noise_and_non_utf8_bytes_never_stop_reception(tmp_path):
    with adapter(tmp_path) as (device, board):
        assert wait_until(lambda: fresh(device))
        bus = board.bus
        for _ in range(10):  # 50 bad lines and some non-UTF-8 bytes: python-can's slcan died on these
            bus.inject(b"t12\rtZZZ8\r\xff\xfe\xfd\xfc\rT1234\rthis is not slcan\r")
        assert wait_until(lambda: device.problems.counts["malformed SLCAN lines"] == 50)
        stamp = device.status().stamp
        assert wait_until(lambda: device.status().stamp > stamp + 0.3)  # the board's frames still come in
        assert fresh(device) and device._reader is not None and device._reader.is_alive()
        assert device.problems.counts["receive errors"] == 0 and device.reconnects == 0
        reports = [f for f in device.pending_faults if "SLCAN line" in f]
        assert len(reports) == 1  # the first at once, the rest counted (and reported later, at the throttled rate)


@pytest.mark.realtime
def test_an_adapter_pulled_out_and_plugged_back_in_is_reopened(tmp_path):
    with adapter(tmp_path) as (device, board):
        assert wait_until(lambda: fresh(device))
        board.bus.unplug()
        assert wait_until(lambda: any("lost" in f and "reopening" in f for f in device.pending_faults), 5.0)
        with pytest.raises(Exception, match="not open"):
            device.write(BoardCommand(25.0, True, 50.0, 1), time.monotonic())
        time.sleep(0.5)
        assert not fresh(device)  # meanwhile its readings go stale: the guard takes the loop safe
        board.bus.replug()
        back = time.monotonic()
        assert wait_until(lambda: device.reconnects == 1 and fresh(device, 0.3), 5.0)
        took = time.monotonic() - back
        assert took < 2.0  # reconnect_max_s 0.2, plus the board's next report
        assert any("reopened (reconnect 1)" in f for f in device.pending_faults)
        device.write(BoardCommand(25.0, True, 50.0, 1), time.monotonic())  # and commands go out again
        assert wait_until(lambda: board.board.commands >= 1)


class SlowPort:
    """A port whose writes take ``delay_s`` and then have written everything (no descriptor)."""

    def __init__(self, delay_s: float, takes: bool = True) -> None:
        self.delay_s, self.takes, self.written = delay_s, takes, b""

    def fileno(self) -> int:
        raise OSError("no descriptor")

    def write(self, data: bytes) -> int:
        time.sleep(self.delay_s)
        if not self.takes:
            return 0
        self.written += data
        return len(data)


def test_a_slow_write_that_completes_is_not_a_failure_and_one_that_does_not_is():
    port = SlowPort(0.06)
    took = write_all(port, b"HB 1*00\n", timeout_s=0.02)
    assert took >= 0.06 and port.written == b"HB 1*00\n"  # late, and complete: pyserial would have raised
    with pytest.raises(WriteIncomplete, match=r"0 of 8 bytes written in 0.05 s"):
        write_all(SlowPort(0.01, takes=False), b"HB 1*00\n", timeout_s=0.05)


def test_a_slow_serial_write_is_counted_late_and_keeps_the_port():
    device = loop_device()
    device.open()
    try:
        real = device._port
        writes = []

        def slow(data):
            time.sleep(0.05)
            writes.append(data)
            return real.__class__.write(real, data)

        real.write = slow
        device.heartbeat(1.0, True)  # takes 50 ms: late, complete
        assert writes and device.late_writes == 1 and device.reconnects == 0
        assert device._connected.is_set() and device.problems.counts["late writes"] == 1
        assert any("took 5" in f and "it completed, so the link is fine" in f for f in device.pending_faults)
    finally:
        device.close()
