"""The can device kind: the reference board's frames to the bit, mappings, DBCs of other
boards, and a bus that misbehaves."""

from __future__ import annotations

import math
import textwrap
from contextlib import contextmanager
from typing import Iterator

import can
import pytest

from skinframe.config.reader import parse_layout
from skinframe.errors import BoardError, BoardTimeout, ConfigError
from skinframe.plugin.interfaces import DeviceContext
from skinframe.records import BoardCommand
from skinframe_plugins.can.codec import CanCodec
from skinframe_plugins.can.device import CanDevice
from skinframe_plugins.can.mapping import REFERENCE_DBC, load_dbc
from tests.helpers.boards import bus_name, can_patch, frames, listener
from tests.helpers.common import wait_until

# Every message of docs/protocol.md, with bytes computed by hand from its table
# (little-endian, scaled value = raw * scale): (role, node, values, identifier, bytes).
REFERENCE_FRAMES = [
    ("heartbeat", 1, {"counter": 0x2A, "state": 1}, 0x000, "2A 01"),
    # 25.5 degC -> 2550 = 0x09F6; flags enable|clear = 0x03; 80 % = 0x50; valves 0 and 2; sequence 7
    ("command", 1, {"setpoint": 25.5, "enable": 1, "clear_fault": 1, "pump_duty": 80, "valve_mask": 0x0005,
                    "sequence": 7}, 0x101, "F6 09 03 50 05 00 07 00"),
    # -5.25 degC -> -525 = 0xFDF3; valve 15 only
    ("command", 3, {"setpoint": -5.25, "enable": 0, "clear_fault": 0, "pump_duty": 0, "valve_mask": 0x8000,
                    "sequence": 255}, 0x103, "F3 FD 00 00 00 80 FF 00"),
    # 31.25 -> 0x0C35; -1.5 -> -150 = 0xFF6A; 60 % = 0x3C; 450.5 mL/min -> 4505 = 0x1199; flags 0x09
    ("status", 2, {"peltier_temp": 31.25, "tank_temp": -1.5, "pump_duty": 60, "flow": 450.5, "fault_flags": 0x09},
     0x182, "35 0C 6A FF 3C 99 11 09"),
    # channel 12, open circuit; 29.1234 degC -> 291234 = 0x000471A2; counter 0x1234
    ("thermo", 1, {"channel": 12, "status": 1, "temperature": 29.1234, "counter": 0x1234}, 0x201,
     "0C 01 A2 71 04 00 34 12"),
    # -12.5 degC -> -125000 = 0xFFFE17B8
    ("thermo", 15, {"channel": 63, "status": 0, "temperature": -12.5, "counter": 0}, 0x20F, "3F 00 B8 17 FE FF 00 00"),
    ("fault", 1, {"code": 0x0008, "index": 12}, 0x081, "08 00 0C 00 00 00 00 00"),
    ("fault", 4, {"code": 0x0001, "index": 0xFF}, 0x084, "01 00 FF 00 00 00 00 00"),
]


def codec(node: int) -> CanCodec:
    return CanCodec(load_dbc(REFERENCE_DBC), None, node)


@pytest.mark.parametrize("role,node,values,frame_id,data", REFERENCE_FRAMES)
def test_every_reference_message_encodes_to_the_protocol_bytes(role, node, values, frame_id, data):
    msg = codec(node).encode(role, values)
    assert msg.arbitration_id == frame_id and not msg.is_extended_id
    assert msg.data.hex(" ").upper() == data


@pytest.mark.parametrize("role,node,values,frame_id,data", REFERENCE_FRAMES)
def test_every_reference_message_decodes_from_the_protocol_bytes(role, node, values, frame_id, data):
    got_role, got = codec(node).decode(can.Message(arbitration_id=frame_id, data=bytes.fromhex(data),
                                                   is_extended_id=False))
    assert got_role == role
    assert got == pytest.approx({k: float(v) for k, v in values.items()}, abs=1e-9)


def make_device(channel: str, tick_s: float = 0.1) -> CanDevice:
    layout = parse_layout(can_patch(channel, ", connect_timeout_s: 0").replace("tick_s: 0.1", f"tick_s: {tick_s}"))
    spec = layout.devices["board1"]
    clock = {"t": 0.0}
    device = CanDevice(DeviceContext("board1", "can", spec.options, layout, now=lambda: clock["t"]))
    device.clock = clock  # type: ignore[attr-defined]  (the tests move time by hand)
    return device


@contextmanager
def linked(tick_s: float = 0.1) -> Iterator[tuple[CanDevice, can.BusABC]]:
    """An open device and the board's end of its virtual bus; both closed afterwards."""
    channel = bus_name()
    board_side = listener(channel)
    device = make_device(channel, tick_s)
    device.open()
    try:
        yield device, board_side
    finally:
        device.close()
        board_side.shutdown()


@pytest.mark.realtime
def test_the_host_sends_heartbeats_and_commands_as_the_protocol_says():
    with linked(tick_s=0.05) as (device, board_side):
        cmd = BoardCommand(25.5, True, 80.0, 0b101)
        for k in range(4):  # ticks of 50 ms: an unchanged command goes out every 100 ms
            device.write(cmd, 0.05 * k)
            device.heartbeat(0.05 * k, True)
        device.write(BoardCommand(25.5, True, 40.0, 0b101), 0.2)  # a change goes out at once
        device.close()
        got = frames(board_side, 0.2)
    shown = [(m.arbitration_id, m.data.hex(" ").upper()) for m in got]
    assert shown[:6] == [(0x101, "F6 09 01 50 05 00 00 00"), (0x000, "00 01"),
                         (0x101, "F6 09 01 50 05 00 01 00"), (0x000, "01 01"),
                         (0x101, "F6 09 01 28 05 00 02 00"),
                         # closing: the safe command and a 'host safe' heartbeat
                         (0x101, "00 00 00 00 00 00 03 00")]
    assert shown[6] == (0x000, "02 02")


@pytest.mark.realtime
def test_frames_from_the_board_fill_channels_status_and_fault_reports():
    with linked() as (device, board_side):
        device.clock["t"] = 7.5
        for _, node, _, frame_id, data in REFERENCE_FRAMES:
            if node == 1 or frame_id == 0x182:  # node 1's, and another board's status
                board_side.send(can.Message(arbitration_id=frame_id, data=bytes.fromhex(data), is_extended_id=False))
        board_side.send(can.Message(arbitration_id=0x181, data=bytes.fromhex("35 0C 6A FF 3C 99 11 00"),
                                    is_extended_id=False))
        assert wait_until(lambda: math.isfinite(device.status().peltier_c))
        assert wait_until(lambda: len(device.pending_faults) >= 2)
    frame = device.read(7.5)
    assert frame.values[12] == pytest.approx(29.1234) and frame.status[12] == 1 and frame.stamp[12] == 7.5
    s = device.status()
    assert (s.peltier_c, s.tank_c, s.pump_duty_pct, s.flow_ml_min, s.fault_flags, s.stamp) == \
        pytest.approx((31.25, -1.5, 60, 450.5, 0, 7.5))
    faults = list(device.pending_faults)
    # node 1's BoardFault, and the host's own messages coming from another host
    assert any(f.startswith("board on virtual ") and "node 1 reports temperature channel fault (0x0008) at "
               "channel 12" in f for f in faults)
    assert any("another host sends LoopCommand" in f and "two hosts must not drive one board" in f for f in faults)
    assert not any("HostHeartbeat" in f for f in faults)  # bus-wide: every host's devices send one


@pytest.mark.realtime
def test_garbled_unknown_and_out_of_range_frames_are_counted_reported_and_dropped():
    with linked() as (device, board_side):
        bad = [
            can.Message(arbitration_id=0x7FF, data=b"\x01\x02", is_extended_id=False),      # not in the DBC
            can.Message(arbitration_id=0x201, data=bytes.fromhex("63 00 A2 71 04 00 34 12"),  # channel 99
                        is_extended_id=False),
            can.Message(arbitration_id=0x181, data=bytes.fromhex("35 0C 6A FF FA 99 11 00"),  # pump 250 %
                        is_extended_id=False),
            can.Message(arbitration_id=0x201, data=bytes.fromhex("0C 00 A2 71"), is_extended_id=False),  # truncated
            can.Message(arbitration_id=0x181, is_remote_frame=True, is_extended_id=False),
            can.Message(arbitration_id=0x12345, data=b"\x00", is_extended_id=True),           # not CAN 2.0A
        ]
        for _ in range(3):
            for msg in bad:
                board_side.send(msg)
        assert wait_until(lambda: sum(device.problems.counts.values()) >= 18)
        assert device._reader is not None and device._reader.is_alive()
    assert device.problems.counts == {"unknown frames": 6, "out of range frames": 6, "malformed frames": 6}
    reports = list(device.pending_faults)
    assert len(reports) == 3  # the first of each kind; the rest counted, not flooding the bus
    assert any("unknown frame 0x7FF [2] 01 02" in r for r in reports)
    assert any("channel 99 outside 0..63" in r for r in reports)
    assert any("has 4 bytes, expected 8" in r for r in reports)
    assert device.status().stamp == -math.inf  # nothing of them was taken as the board's status
    assert not math.isfinite(device.read(0).values[12])


@pytest.mark.realtime
@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")  # the thread dies on purpose
def test_a_dead_receive_thread_is_reported_and_restarted():
    with linked() as (device, board_side):

        class Dies(BaseException):
            pass

        real_recv = device.bus.recv
        calls = {"n": 0}

        def recv(timeout=None):
            calls["n"] += 1
            if calls["n"] == 2:
                raise Dies()  # not an Exception: nothing in the thread catches it
            return real_recv(timeout)

        device.bus.recv = recv
        assert wait_until(lambda: not device._reader.is_alive())
        device.read(1.0)
        assert "CAN receive thread of virtual" in device.pending_faults[-1] and "died; restarted" in \
            device.pending_faults[-1]
        board_side.send(can.Message(arbitration_id=0x201, data=bytes.fromhex("0C 00 A2 71 04 00 34 12"),
                                    is_extended_id=False))
        assert wait_until(lambda: device.read(1.0).values[12] == pytest.approx(29.1234))


@pytest.mark.realtime
def test_bus_errors_are_counted_and_reported_and_reception_goes_on():
    with linked() as (device, board_side):
        real_recv = device.bus.recv
        failures = iter(range(3))

        def recv(timeout=None):
            if next(failures, None) is not None:
                raise can.CanOperationError("bus off")
            return real_recv(timeout)

        device.bus.recv = recv
        assert wait_until(lambda: device.problems.counts["bus errors"] == 3)
        board_side.send(can.Message(arbitration_id=0x201, data=bytes.fromhex("0C 00 A2 71 04 00 34 12"),
                                    is_extended_id=False))
        assert wait_until(lambda: device.read(1.0).values[12] == pytest.approx(29.1234))
    assert "receive failed: bus off" in device.pending_faults[0]


def test_any_python_can_option_reaches_the_bus():
    # receive_own_messages: the device hears its own command, which looks like a second host's
    layout = parse_layout(can_patch(bus_name(), ", connect_timeout_s: 0, bus_options: {receive_own_messages: true}"))
    device = CanDevice(DeviceContext("board1", "can", layout.devices["board1"].options, layout))
    device.open()
    try:
        device.write(BoardCommand(25.0, True, 50.0, 1), 0.0)
        assert wait_until(lambda: device.problems.counts["foreign host"] == 1)
    finally:
        device.close()


@pytest.mark.realtime
def test_a_command_outside_the_dbc_range_is_not_sent():
    with linked() as (device, board_side):
        with pytest.raises(BoardError, match="peltier_setpoint"):
            device.write(BoardCommand(75.0, True, 50.0, 1), 0.0)
        device.close()
        sent = frames(board_side, 0.1)  # only the safe command of closing
    assert [m.data.hex(" ").upper() for m in sent if m.arbitration_id == 0x101] == ["00 00 00 00 00 00 00 00"]


def test_opening_without_a_board_is_one_clear_error():
    layout = parse_layout(can_patch(bus_name(), ", connect_timeout_s: 0.2"))
    device = CanDevice(DeviceContext("board1", "can", layout.devices["board1"].options, layout))
    with pytest.raises(BoardTimeout, match=r"no LoopStatus \(0x181\) from the board on virtual .* node 1 within "
                                              r"0.2 s: .* node id 1\?"):
        device.open()


# --- layouts: the DBC and the mapping ------------------------------------------------------

OTHER_DBC = """\
VERSION ""

NS_ :

BS_:

BU_: Host Controller

BO_ 16 Alive: 1 Host
 SG_ tick : 0|4@1+ (1,0) [0|15] "" Controller
 SG_ mode : 4|4@1+ (1,0) [0|2] "" Controller

BO_ 528 Drive: 6 Host
 SG_ heat_setpoint : 0|16@1+ (0.1,-50) [-10|60] "degC" Controller
 SG_ heat_on : 16|1@1+ (1,0) [0|1] "" Controller
 SG_ pump : 24|8@1+ (0.5,0) [0|100] "%" Controller
 SG_ valves : 32|8@1+ (1,0) [0|255] "" Controller

BO_ 544 State: 5 Controller
 SG_ plate : 0|16@1+ (0.1,-50) [-50|150] "degC" Host
 SG_ pump_now : 16|8@1+ (0.5,0) [0|100] "%" Host
 SG_ alarms : 24|8@1+ (1,0) [0|255] "" Host

BO_ 560 Temp: 4 Controller
 SG_ sensor : 0|4@1+ (1,0) [0|15] "" Host
 SG_ celsius : 8|16@1- (0.01,0) [-100|200] "degC" Host
"""

OTHER_MAPPING = """\
        mapping:
          node_base: 0
          heartbeat: {message: Alive, counter: tick, state: mode}
          command: {message: Drive, per_node: false, setpoint: heat_setpoint, enable: heat_on, pump_duty: pump,
                    valve_mask: valves}
          status: {message: State, per_node: false, peltier_temp: plate, pump_duty: pump_now, fault_flags: alarms}
          thermo: {message: Temp, per_node: false, channel: sensor, temperature: celsius}
"""


def other_board_layout(tmp_path, mapping: str = OTHER_MAPPING, channel: str = "x") -> str:
    (tmp_path / "other.dbc").write_text(OTHER_DBC)
    device = (f"  board1:\n    kind: can\n    interface: virtual\n    channel: {channel}\n    dbc: other.dbc\n"
              + textwrap.indent(textwrap.dedent(mapping), "    "))
    text = can_patch(channel).split("\n")
    text = "\n".join(device.rstrip("\n") if line.startswith("  board1:") else line for line in text)
    path = tmp_path / "layout.yaml"
    path.write_text(text)
    return str(path)


@pytest.mark.realtime
def test_another_boards_dbc_and_mapping_work_without_code(tmp_path):
    from skinframe.config.reader import load_layout
    channel = bus_name()
    layout = load_layout(other_board_layout(tmp_path, channel=channel))
    device = CanDevice(DeviceContext("board1", "can", {**layout.devices["board1"].options, "connect_timeout_s": 0},
                                     layout, now=lambda: 3.0))
    board_side = listener(channel)
    device.open()
    try:
        device.write(BoardCommand(30.0, True, 50.0, 0b11), 0.0)
        device.heartbeat(0.0, True)
        # State: plate 0x0294 = 660 -> 16.0 degC; pump 0x64 -> 50 %; Temp: sensor 2 at 0x0B54 = 2900 -> 29.00
        board_side.send(can.Message(arbitration_id=0x220, data=bytes.fromhex("94 02 64 00 00"), is_extended_id=False))
        board_side.send(can.Message(arbitration_id=0x230, data=bytes.fromhex("02 54 0B 00"), is_extended_id=False))
        assert wait_until(lambda: device.read(3.0).values[2] == pytest.approx(29.0))
        sent = frames(board_side, 0.05)
    finally:
        device.close()
        board_side.shutdown()
    # Drive: (30 + 50) / 0.1 = 800 = 0x0320, on, 50 % / 0.5 = 100 = 0x64, valves 0b11; Alive: tick 0, mode 1
    assert (sent[0].arbitration_id, sent[0].data.hex(" ").upper()) == (0x210, "20 03 01 64 03 00")
    assert (sent[1].arbitration_id, sent[1].data.hex(" ").upper()) == (0x010, "10")
    assert device.status().peltier_c == pytest.approx(16.0) and device.status().pump_duty_pct == pytest.approx(50)


def layout_error(tmp_path, mapping: str) -> str:
    from skinframe.config.reader import load_layout
    path = other_board_layout(tmp_path, mapping)
    with pytest.raises(ConfigError) as err:
        load_layout(path)
    return str(err.value)


def test_mapping_errors_name_file_line_and_column(tmp_path):
    unknown_message = OTHER_MAPPING.replace("{message: Temp,", "{message: Temps,")
    text = layout_error(tmp_path, unknown_message)
    assert "layout.yaml:" in text
    line = next(i + 1 for i, l in enumerate((tmp_path / "layout.yaml").read_text().splitlines()) if "Temps" in l)
    assert f"layout.yaml:{line}:" in text and "DBC has no message 'Temps' (did you mean 'Temp'?)" in text

    unknown_signal = OTHER_MAPPING.replace("pump_duty: pump_now", "pump_duty: pump_nov")
    text = layout_error(tmp_path, unknown_signal)
    line = next(i + 1 for i, l in enumerate((tmp_path / "layout.yaml").read_text().splitlines()) if "pump_nov" in l)
    assert f"layout.yaml:{line}:" in text and "message 'State' has no signal 'pump_nov' (did you mean 'pump_now'?)" \
        in text

    unmapped = OTHER_MAPPING.replace("pump_duty: pump,\n                    valve_mask: valves}", "pump_duty: pump}")
    assert unmapped != OTHER_MAPPING
    text = layout_error(tmp_path, unmapped)
    line = next(i + 1 for i, l in enumerate((tmp_path / "layout.yaml").read_text().splitlines()) if "Drive" in l)
    assert f"layout.yaml:{line}:" in text
    assert "part 'valve_mask' of role 'command' (valve bit mask) is not mapped" in text

    no_thermo = "\n".join(l for l in OTHER_MAPPING.splitlines() if "thermo:" not in l) + "\n"
    text = layout_error(tmp_path, no_thermo)
    assert "role 'thermo' is not mapped" in text and "devices.board1.mapping.thermo" in text

    misspelt_role = OTHER_MAPPING.replace("status:", "statuss:")
    text = layout_error(tmp_path, misspelt_role)
    assert "unknown key (did you mean 'status'?)" in text


def test_a_missing_dbc_and_channels_the_dbc_cannot_carry_are_layout_errors(tmp_path):
    from skinframe.config.reader import load_layout
    path = other_board_layout(tmp_path)
    (tmp_path / "other.dbc").unlink()
    with pytest.raises(ConfigError, match=r"layout.yaml:\d+:\d+: .*DBC file .*other.dbc does not exist"):
        load_layout(path)
    # the other board's Temp.sensor carries 0..15: channel 2 fits, channel 16 does not
    path = other_board_layout(tmp_path)
    (tmp_path / "layout.yaml").write_text((tmp_path / "layout.yaml").read_text().replace("board1/ch2", "board1/ch16"))
    with pytest.raises(ConfigError, match=r"surface of patch 'arm.front' is board1/ch16, but its DBC \(other.dbc\) "
                                          r"carries channels 0..15"):
        load_layout(path)


def test_two_devices_on_one_board_are_a_layout_error():
    text = can_patch("x").replace("devices:\n", "devices:\n  board0: {kind: can, interface: virtual, channel: x}\n")
    with pytest.raises(ConfigError, match=r"devices.board1.node: device 'board0' is node 1 on virtual x already"):
        parse_layout(text)


def test_a_tick_slower_than_the_heartbeat_is_a_layout_error():
    text = can_patch("x").replace("tick_s: 0.1", "tick_s: 0.2")
    with pytest.raises(ConfigError, match=r"board 'board1' needs a heartbeat every 0.1 s, but the skin ticks every "
                                          r"0.2 s"):
        parse_layout(textwrap.dedent(text))


def test_the_guides_mapping_example_loads_against_its_dbc(tmp_path):
    import re

    from skinframe.config.reader import load_layout
    from tests.helpers.common import REPO
    guide = (REPO / "docs" / "guide" / "real-boards.md").read_text()
    block = re.search(r"\*\*Another board over CAN.*?```yaml\n(.*?)```", guide, re.S).group(1)
    (tmp_path / "my_board.dbc").write_text(OTHER_DBC)
    rest = can_patch("x").split("loops:", 1)[1]
    (tmp_path / "layout.yaml").write_text("skin: test\ntick_s: 0.1\n" + block + "loops:" + rest)
    layout = load_layout(tmp_path / "layout.yaml")
    assert layout.devices["board1"].options["mapping"]["status"]["message"] == "State"


@pytest.mark.realtime
def test_a_recording_made_with_python_cans_logger_decodes_with_cantools_and_the_shipped_dbc(tmp_path):
    import subprocess
    import sys

    from skinframe.engine.clocks import RealTimeClock
    from skinframe.engine.skin import Skin
    from skinframe.lab.emulator import emulate_layout
    channel = bus_name()
    layout, links = emulate_layout(parse_layout(can_patch(channel)), options={"seed": 3})
    recorder_bus = listener(layout.devices["board1"].options["channel"])
    log_file = tmp_path / "board.log"
    logger = can.Logger(str(log_file))  # what `python -m can.logger -f board.log` writes
    notifier = can.Notifier(recorder_bus, [logger])
    try:
        Skin(layout).run(1.0, clock=RealTimeClock(0.1, speed=2.0))
    finally:
        notifier.stop()
        logger.stop()
        recorder_bus.shutdown()
        links["board1"].stop()
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(REFERENCE_DBC)],
                             input=log_file.read_text(), capture_output=True, text=True, timeout=60)
    assert decoded.returncode == 0, decoded.stderr
    out = decoded.stdout
    assert "LoopStatus(" in out and "ThermoData(" in out and "HostHeartbeat(" in out and "LoopCommand(" in out
    assert "host_state: running" in out and "channel: 2" in out


def test_an_extended_frame_says_it_is_one():
    from skinframe_plugins.can.codec import describe_frame
    assert describe_frame(can.Message(arbitration_id=0x181, data=b"\x01\x02", is_extended_id=True)) == \
        "0x00000181 (extended) [2] 01 02"
    assert describe_frame(can.Message(arbitration_id=0x181, data=b"\x01\x02", is_extended_id=False)) == "0x181 [2] 01 02"


@pytest.mark.realtime
def test_late_writes_are_shown_in_status_and_in_the_run_summary():
    import time

    from skinframe.cli.run import format_summary
    from skinframe.engine.clocks import RealTimeClock
    from skinframe.engine.skin import Skin
    from skinframe.lab.emulator import emulate_layout
    layout, links = emulate_layout(parse_layout(can_patch(bus_name())), options={"seed": 3})
    skin = Skin(layout)
    seen = {}

    def slow_once(info):
        device = skin.devices["board1"]
        if info.index == 3:
            send = device.bus.send

            def slow(msg, timeout=None):
                time.sleep(0.03)  # completes, after the late threshold
                device.bus.send = send
                return send(msg, timeout)
            device.bus.send = slow
        if info.index == 8:
            seen.update(skin.status()["links"])
    try:
        summary = skin.run(1.0, clock=RealTimeClock(0.1), on_tick=slow_once)
    finally:
        links["board1"].stop()
    # the write slowed on purpose is counted; on a busy machine another may be late too
    assert seen["board1"]["late writes"] >= 1 and seen["board1"]["reconnects"] == 0
    late = summary.links["board1"]["late writes"]
    assert late >= seen["board1"]["late writes"] and not summary.trips
    assert f"link of board1: late writes {late}, reconnects 0" in format_summary(skin, summary, None)
