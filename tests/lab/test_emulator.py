"""The emulated reference board, and the can and serial kinds against it: closed loops
that match the simulator, a host that dies, a board that goes silent, a port pulled out."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from skinframe.config.reader import parse_layout
from skinframe.engine.clocks import RealTimeClock, SimulatedClock
from skinframe.engine.skin import Skin
from skinframe.lab.emulator import emulate_layout, emulate_serial
from skinframe.lab.emulator.board import EmulatedBoard
from skinframe.records import BoardCommand
from tests.helpers.boards import bus_name, can_patch, serial_patch
from tests.helpers.common import ONE_PATCH, REPO, wait_until
from tests.helpers.daemons import host_on_board

SCENARIO_FAULT = "scenario:\n  faults: [{channel: board1/ch2, kind: open, at_s: 0.5}]\n"


def board(text: str = ONE_PATCH) -> EmulatedBoard:
    layout = parse_layout(text)
    return EmulatedBoard(layout, "board1", {"seed": 3}, scenario=layout.scenario)


# --- the board's own rules ------------------------------------------------------------------


@pytest.mark.realtime
def test_an_out_of_range_command_is_ignored_and_raises_its_fault_once():
    b = board()
    b.heartbeat(1)
    assert b.command(25.0, True, 50.0, 1) == 0
    assert b.command(75.0, True, 50.0, 1) == 4 and b.command(25.0, True, 150.0, 1) == 4
    report = b.step()
    assert b.applied == BoardCommand(25.0, True, 50.0, 1)  # the previous command stays
    assert report.fault_flags == 0x10 and report.new_faults == ((0x10, 0xFF),)
    assert b.step().new_faults == ()  # reported once, not every period


@pytest.mark.realtime
def test_the_watchdog_takes_the_board_safe_and_only_heartbeats_plus_clear_bring_it_back():
    b = board()
    b.heartbeat(1)
    b.command(25.0, True, 50.0, 1)
    assert not b.in_safe_state
    deadline = b.next_deadline()
    assert deadline == pytest.approx(b.sim.last_heartbeat + 0.5)
    assert wait_until(lambda: b.in_safe_state, 2.0)
    assert b.now() == pytest.approx(deadline, abs=0.05)
    report = b.step()
    assert report.fault_flags & 0x01 and (0x01, 0xFF) in report.new_faults
    assert not b.clear()  # no heartbeats: refused
    b.command(25.0, True, 50.0, 1)
    assert b.in_safe_state  # commands alone do not leave the safe state
    b.heartbeat(1)
    assert b.clear() and b.step().fault_flags == 0 and not b.in_safe_state


@pytest.mark.realtime
def test_a_channel_fault_is_flagged_with_its_channel_and_reported_again_after_a_clear():
    b = board(ONE_PATCH + SCENARIO_FAULT)
    b.heartbeat(1)
    time.sleep(0.6)
    report = b.step()
    assert report.fault_flags & 0x08 and (0x08, 2) in report.new_faults
    channel = next(c for c in report.channels if c.channel == 2)
    assert channel.status == 1 and channel.value_c == 0.0  # open circuit: status 1, a number on the wire
    assert b.step().new_faults == ()
    b.heartbeat(1)
    assert b.clear()
    assert (0x08, 2) in b.step().new_faults  # still open after the clear: a new report


@pytest.mark.realtime
def test_a_peltier_over_temperature_latches_the_safe_state():
    b = board()
    b.heartbeat(1)
    b.command(25.0, True, 50.0, 1)
    b.sim.net.plate_c = 61.0
    report = b.step()
    assert report.fault_flags & 0x02 and (0x02, 0xFF) in report.new_faults and b.in_safe_state


# --- closed loops -------------------------------------------------------------------------

# Faster than real time, at the watchdog and staleness of 1x in wall time: this test compares
# the physics on both sides, and a busy machine's pause of the host must not trip the loop
SPEED = 2.0


def trace(text: str, emulate: bool, seconds: float = 30.0) -> tuple[np.ndarray, Skin]:
    if emulate:
        text += f"safety: {{stale_ticks: {int(3 * SPEED)}}}\n"
    layout = parse_layout(text)
    links = {}
    if emulate:
        options = {"seed": 3, "watchdog_s": 0.5 * SPEED}
        layout, links = emulate_layout(layout, speed=SPEED, options=options)
    skin = Skin(layout)
    rows: list[tuple[float, float, float]] = []

    def watch(info):
        s = skin.loops[0].state
        rows.append((info.t, s.peltier_c, s.controlled_c[0]))

    clock = RealTimeClock(0.1, speed=SPEED) if emulate else SimulatedClock(0.1)
    try:
        summary = skin.run(seconds, clock=clock, on_tick=watch)
    finally:
        for link in links.values():
            link.stop()
    assert summary.trips == {}, summary.trip_history  # what tripped, and when
    return np.array(rows), skin


@pytest.fixture(scope="module")
def simulated_trace():
    return trace(ONE_PATCH, emulate=False)[0]


@pytest.mark.realtime
@pytest.mark.parametrize("kind", ["can", "serial"])
def test_the_same_layout_behaves_the_same_on_sim_and_on_an_emulated_board(kind, simulated_trace):
    text = can_patch(bus_name()) if kind == "can" else serial_patch("/dev/null")
    got, skin = trace(text, emulate=True)
    sim = simulated_trace
    at = np.arange(50, 300, 25)  # every 2.5 s from 5 s on (the first readings arrive in the first ticks)
    rows = np.searchsorted(got[:, 0], sim[at, 0] - 1e-9)
    assert np.all(np.abs(got[rows, 0] - sim[at, 0]) < 0.11)  # ticks of the same times (a late one may be skipped)
    assert sim[-1, 2] - sim[0, 2] > 0.2 and sim[at, 1].max() > 30  # the plant moved: the comparison means something
    # Peltier plate within 0.5 degC of where the simulated one was at most a second earlier: the
    # emulated board follows the same physics, behind by the link and by whatever a busy machine
    # holds the ticks back (the plate ramps at about 1 degC/s, so lag shows here first)
    window = [sim[(sim[:, 0] >= t - 1.0) & (sim[:, 0] <= t + 1e-9), 1] for t in sim[at, 0]]
    assert max(np.abs(w - plate).min() for w, plate in zip(window, got[rows, 1])) < 0.5
    assert np.abs(got[rows, 2] - sim[at, 2]).max() < 0.08  # cover within sensor noise and sample timing
    device = skin.devices["board1"]
    # a clean link: nothing counted but a write a busy machine held back (it completed: the
    # link counts it, and it is not a link fault)
    assert {what: n for what, n in device.problems.counts.items() if what != "late writes" and n} == {}


# --- a host that dies, a board that goes silent ---------------------------------------------


def assert_safe_within_500_ms(b: EmulatedBoard) -> None:
    """The board's outputs go off 500 ms after the last heartbeat (the watchdog's own record),
    and a poll of the board sees them off soon after (the poll is what may lag on a busy machine)."""
    assert wait_until(lambda: b.in_safe_state, 2.0)
    seen = b.now()
    last = b.sim.last_heartbeat  # the host's last one (it sends no more)
    assert b.sim.watchdog_fired_s - last == pytest.approx(0.5, abs=1e-9)
    assert seen - last <= 0.5 + 0.1


@pytest.mark.realtime
@pytest.mark.faults
def test_a_host_that_stops_ticking_leaves_the_can_board_safe_within_500_ms():
    layout, links = emulate_layout(parse_layout(can_patch(bus_name())), options={"seed": 3})
    b = links["board1"].board
    skin = Skin(layout)
    try:
        skin.open(RealTimeClock(0.1))
        skin.scheduler().run(2.0)  # then no more ticks, no close: as if the process hung or died
        assert not b.in_safe_state and b.applied.pump_duty_pct > 0
        assert_safe_within_500_ms(b)
        assert wait_until(lambda: any("heartbeat lost (0x0001)" in f for f in skin.devices["board1"].pending_faults))
    finally:
        links["board1"].stop()
        skin.close()


@pytest.mark.realtime
@pytest.mark.faults
def test_a_killed_host_process_leaves_the_serial_board_safe_within_500_ms(tmp_path):
    with host_on_board(tmp_path) as (host, b, _):
        os.kill(host.pid, signal.SIGKILL)
        host.wait(5)
        assert_safe_within_500_ms(b)
        assert b.step().fault_flags & 0x01


@pytest.mark.realtime
@pytest.mark.faults
@pytest.mark.parametrize("kind", ["can", "serial"])
def test_a_silent_board_takes_its_loop_safe_within_3_ticks(kind):
    text = can_patch(bus_name()) if kind == "can" else serial_patch("/dev/null")
    layout, links = emulate_layout(parse_layout(text), options={"seed": 3})
    link = links["board1"]
    skin = Skin(layout)
    seen: dict[str, float] = {}

    def watch(info):
        if info.t >= 1.5 and not link.silent.is_set():
            link.silent.set()
        if "arm" in skin.guard.trips and "trip" not in seen:
            seen["trip"] = info.t
            seen["last_report"] = skin.devices["board1"].status().stamp
            seen["sent_safe"] = skin.loops[0].board_command == BoardCommand.safe()

    try:
        skin.run(3.0, clock=RealTimeClock(0.1), on_tick=watch)
    finally:
        link.stop()
    assert seen, "the loop never went safe"
    # The board reports every 100 ms: from the first report that did not come, at most 3 ticks.
    assert seen["trip"] - (seen["last_report"] + 0.1) <= 3 * 0.1 + 1e-6
    assert seen["sent_safe"]
    assert "silent" in skin.guard.trips["arm"].reason or "stale" in skin.guard.trips["arm"].reason


@pytest.mark.realtime
@pytest.mark.faults
def test_a_serial_port_pulled_out_and_back_reconnects_and_the_loop_can_be_reset(tmp_path):
    link_path = tmp_path / "board"
    text = serial_patch(str(link_path), ", reconnect_min_s: 0.05, reconnect_max_s: 0.2")
    serial_link = emulate_serial(parse_layout(text), "board1", link=link_path, options={"seed": 3})
    b = serial_link.board
    skin = Skin(parse_layout(text))
    events: list = []
    skin.subscribe(events.append)
    marks: dict[str, object] = {}

    def watch(info):
        if info.t == pytest.approx(2.0):
            serial_link.unplug()
        if info.t == pytest.approx(3.0):
            marks["tripped"] = dict(skin.guard.trips)
            marks["board_safe_unplugged"] = b.in_safe_state
            serial_link.replug()
        if info.t == pytest.approx(4.5):
            marks["flags_before_reset"] = skin.devices["board1"].status().fault_flags
            skin.reset("arm")  # readings are fresh again: the trip clears, clear_fault goes out
        if info.t == pytest.approx(6.0):
            marks["board_safe_after_reset"] = b.in_safe_state

    try:
        skin.run(6.0, clock=RealTimeClock(0.1, speed=1.0), on_tick=watch)
    finally:
        serial_link.stop()
    assert "arm" in marks["tripped"] and marks["board_safe_unplugged"]
    device = skin.devices["board1"]
    assert device.reconnects == 1
    reasons = [e.reason for e in events if hasattr(e, "reason")]
    assert any("serial port" in r and "lost" in r for r in reasons)
    assert any("reopened (reconnect 1)" in r for r in reasons)
    assert marks["flags_before_reset"] & 0x01  # the board lost the host's heartbeat while unplugged
    assert marks["board_safe_after_reset"] is False and not skin.guard.trips


# --- the commands -----------------------------------------------------------------------------


def run_cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "skinframe.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


@pytest.mark.realtime
def test_run_emulate_drives_the_example_layouts_without_hardware():
    for layout in ("configs/forearm-can.yaml", "configs/forearm-serial.yaml"):
        done = run_cli("run", layout, "--emulate", "--duration", "6", "--speed", "3", "--quiet")
        assert done.returncode == 0, done.stderr
        assert "emulated board 'board1' on" in done.stderr
        assert "loop arm: ran without trips" in done.stdout


@pytest.mark.realtime
def test_skinframe_emulate_serves_a_serial_board_to_another_process(tmp_path):
    link = tmp_path / "board"
    emulator = subprocess.Popen([sys.executable, "-m", "skinframe.cli", "emulate", "configs/forearm-serial.yaml",
                                 "--serial", str(link), "--duration", "60"], stdout=subprocess.PIPE, text=True,
                                cwd=REPO)
    try:
        first = emulator.stdout.readline()
        assert "emulating board 'board1' of loop 'arm' (8 patches) on serial" in first
        layout = (REPO / "configs/forearm-serial.yaml").read_text().replace("/dev/ttyACM0", str(link))
        (tmp_path / "layout.yaml").write_text(layout)
        done = run_cli("run", str(tmp_path / "layout.yaml"), "--duration", "2", "--quiet")
        assert done.returncode == 0, done.stderr
        assert "ran without trips" in done.stdout
    finally:
        emulator.send_signal(signal.SIGINT)
        out, _ = emulator.communicate(timeout=10)
    assert emulator.returncode == 0 and "outputs safe" in out


@pytest.mark.realtime
def test_skinframe_emulate_refuses_a_virtual_bus_with_the_way_that_works():
    done = run_cli("emulate", "configs/forearm-can.yaml", "--can", "virtual:x")
    assert done.returncode == 2
    assert "reaches only this process" in done.stderr and "skinframe run LAYOUT --emulate" in done.stderr


@pytest.mark.realtime
def test_skinframe_dbc_writes_a_node_s_dbc_that_cantools_decodes(tmp_path):
    import cantools
    done = run_cli("dbc", "--node", "5")
    assert done.returncode == 0
    (tmp_path / "node5.dbc").write_text(done.stdout)
    db = cantools.database.load_file(str(tmp_path / "node5.dbc"))
    assert {m.name: m.frame_id for m in db.messages} == {"HostHeartbeat": 0x000, "LoopCommand": 0x105,
                                                         "LoopStatus": 0x185, "ThermoData": 0x205, "BoardFault": 0x085}
    assert db.decode_message(0x185, bytes.fromhex("35 0C 6A FF 3C 99 11 09"))["flow"] == pytest.approx(450.5)


BAD_CAN = [
    ("0x7FF", 0x7FF, "01 02"),                           # not in the DBC
    ("channel 99", 0x201, "63 00 40 42 0F 00 00 00"),     # 100 degC on a channel the board does not have
    ("pump 250 %", 0x181, "35 0C 6A FF FA 99 11 00"),     # out of the signal's range
    ("truncated", 0x201, "02 00 40 42"),                  # channel 2, cut after 4 bytes
]
BAD_SERIAL = [
    b"TC 2 0 100.0000*00\n",                              # bad checksum
    b"TC 2 0 100.0000\n",                                 # no checksum
    b"TC 99 0 100.0000*" + b"%02X" % 0 + b"\n",           # bad checksum and no such channel
    b"ST 99.00 99.00 250 0.0 00*",                        # truncated (the next line glues on)
    b"\x00\xff\xfe garbage\n",
]


@pytest.mark.realtime
@pytest.mark.faults
@pytest.mark.parametrize("kind", ["can", "serial"])
def test_line_noise_during_a_run_is_counted_and_never_reaches_a_command(kind):
    import can as pycan
    text = can_patch(bus_name()) if kind == "can" else serial_patch("/dev/null")
    layout, links = emulate_layout(parse_layout(text), options={"seed": 3})
    link = links["board1"]
    b = link.board
    skin = Skin(layout)
    noise = pycan.Bus(interface="virtual", channel=layout.devices["board1"].options["channel"]) \
        if kind == "can" else None
    surface: list[float] = []

    def watch(info):
        surface.append(skin.loops[0].state.surface_c[0])
        if 10 <= info.index < 20:  # a second of noise, ten bursts
            if noise is not None:
                for _, frame_id, data in BAD_CAN:
                    noise.send(pycan.Message(arbitration_id=frame_id, data=bytes.fromhex(data), is_extended_id=False))
            else:
                for raw in BAD_SERIAL:
                    link.inject(raw)

    try:
        summary = skin.run(4.0, clock=RealTimeClock(0.1, speed=2.0), on_tick=watch)
    finally:
        link.stop()
        if noise is not None:
            noise.shutdown()
    device = skin.devices["board1"]
    assert sum(device.problems.counts.values()) >= 30
    assert summary.trips == {}  # nothing of it was taken as a reading (100 degC would trip the loop)
    assert max(surface) < 30
    assert not b.sim.fault_flags & 0x10 and b.commands > 10  # every command the board got was in range
