"""The daemon: its endpoint (events and control), its locks, its signals, its store under SIGKILL."""

from __future__ import annotations

import grp
import json
import os
import signal
import socket
import stat
import subprocess
import sys
import threading
import time

import pytest

from skinframe.errors import DaemonLost, SkinframeError
from skinframe.events.bus import EventsLost
from skinframe.events.store import EventStore
from skinframe.service import endpoint as server
from skinframe.service.client import AsyncClient, Client, ClientError
from tests.helpers.boards import board_on_pty, serial_patch
from tests.helpers.common import ONE_PATCH, REPO, wait_until
from tests.helpers.daemons import burst_layout, daemon_thread, fail_with_stderr, host_on_board, serves, start_daemon


def raw(path, *requests: bytes, timeout: float = 5.0) -> list[dict]:
    """Send request lines on a fresh connection; the reply lines, until it goes quiet or closes."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout)
        s.connect(str(path))
        replies = []
        f = s.makefile("rb")
        for req in requests:
            s.sendall(req)
            line = f.readline()
            if not line:
                break
            replies.append(json.loads(line))
        return replies


# --- control --------------------------------------------------------------------------------


@pytest.mark.realtime
def test_status_set_pause_resume_and_clear_through_the_socket(tmp_path):
    sock = tmp_path / "skin.sock"
    with daemon_thread(ONE_PATCH, sock) as daemon:
        client = Client(sock)
        status = client.status()
        patch = status["loops"]["arm"]["patches"]["arm.front"]
        assert status["skin"] == "test" and patch["target_c"] == 30.0 and 15 < patch["surface_c"] < 30
        with pytest.raises(ClientError, match=r"target 50 degC for patch 'arm.front' is outside the safety limits "
                                              r"15..41 degC"):
            client.set_target("arm.front", 50)
        client.set_target("arm.*", 29.5)
        assert client.status()["loops"]["arm"]["patches"]["arm.front"]["target_c"] == 29.5
        board = daemon.skin.devices["board1"]
        assert wait_until(lambda: board.applied.pump_duty_pct > 0)
        client.pause("arm")
        assert wait_until(lambda: board.applied.pump_duty_pct == 0 and not board.applied.peltier_enable)
        assert client.status()["loops"]["arm"]["paused"] is True
        time.sleep(0.3)
        assert board.applied.pump_duty_pct == 0  # held there, tick after tick
        client.resume("arm")
        assert wait_until(lambda: board.applied.pump_duty_pct > 0)
        client.clear("arm")  # nothing latched: nothing to do, and no error
        with pytest.raises(ClientError, match="no loop named 'leg'"):
            client.pause("leg")
        # operators' changes are control events (not faults), each saying who did what; the resume
        # is published in the next tick's publish stage, which a busy machine may hold back a while
        assert wait_until(lambda: len(list(client.events(since=0, kinds=["control"]))) == 3)
        events = list(client.events(since=0, kinds=["control"]))
        assert [(e.kind, e.action, e.detail, e.source) for e in events] == [
            ("control", "set", "target 29.5 degC for arm.front", "control"),
            ("control", "pause", "paused: held in its safe state", "control"),
            ("control", "resume", "resumed", "control")]
        assert not [e for e in client.events(since=0, kinds=["fault"]) if "paus" in e.reason or "resum" in e.reason]


@pytest.mark.realtime
def test_malformed_and_oversized_requests_get_an_error_and_disturb_no_one(tmp_path):
    sock = tmp_path / "skin.sock"
    with daemon_thread(burst_layout(None, per_tick=2), sock):
        follower = Client(sock).events(follow=True)
        assert next(follower).kind == "contact"
        replies = raw(sock, b"this is not json\n", b'{"no": "op"}\n', b'{"op": "dance"}\n', b'{"op": "status"}\n')
        assert replies[0]["ok"] is False and replies[0]["error"].startswith("malformed request:")
        assert "expected an object with an 'op'" in replies[1]["error"]
        assert "unknown op 'dance'" in replies[2]["error"]
        assert replies[3]["ok"] is True  # the same connection still works
        big = raw(sock, b'{"op": "status", "pad": "' + b"x" * 70000 + b'"}\n', b'{"op": "status"}\n')
        assert "request longer than 65536 bytes (skipped)" in big[0]["error"] and big[1]["ok"] is True
        assert raw(sock, b'{"op": "events", "since": -1}\n')[0]["error"] == "'since' must be a sequence number, 0 up to 2^63 - 1"
        seqs = [next(follower).seq for _ in range(20)]  # the follower noticed nothing
        assert seqs == list(range(seqs[0], seqs[0] + 20))
        follower.close()


# --- events ---------------------------------------------------------------------------------


@pytest.mark.realtime
def test_a_subscriber_that_reconnects_with_since_gets_exactly_what_it_missed(tmp_path):
    sock = tmp_path / "skin.sock"
    with daemon_thread(burst_layout(tmp_path / "e.db", per_tick=5), sock):
        client = Client(sock)
        got = []
        first = client.events(since=0, follow=True)
        for event in first:
            got.append(event.seq)
            if len(got) == 30:
                break
        first.close()
        time.sleep(0.5)  # about 25 events go by unseen
        for event in client.events(since=got[-1], follow=True):
            got.append(event.seq)
            if len(got) == 120:
                break
    assert got == list(range(1, 121))  # no gap, no duplicate, stored ones then live ones


@pytest.mark.realtime
def test_an_endpoint_beside_a_store_on_its_own_thread_streams_the_same(tmp_path):
    """A program that opens the skin itself, without handing the store to the endpoint."""
    from skinframe.config.reader import parse_layout
    from skinframe.engine.clocks import RealTimeClock
    from skinframe.engine.skin import Skin
    skin = Skin(parse_layout(burst_layout(tmp_path / "e.db", per_tick=5, total=100)))
    skin.open(RealTimeClock(0.1))
    scheduler = skin.scheduler()
    endpoint = server.Endpoint(skin, scheduler.submit, socket_path=tmp_path / "skin.sock")
    endpoint.start()
    ticking = threading.Thread(target=scheduler.run, args=(3.0,), daemon=True)
    ticking.start()
    try:
        seqs = []
        for event in Client(tmp_path / "skin.sock").events(since=0, follow=True):
            seqs.append(event.seq)
            if len(seqs) == 100:
                break
    finally:
        scheduler.stop()
        ticking.join(5)
        skin.close()
        endpoint.stop()
    assert seqs == list(range(1, 101)) and not skin.driven


@pytest.mark.realtime
def test_the_daemon_keeps_its_start_up_objects_out_of_the_collector_while_it_runs(tmp_path):
    import gc
    assert gc.get_freeze_count() == 0
    with daemon_thread(ONE_PATCH, tmp_path / "skin.sock"):
        assert wait_until(lambda: gc.get_freeze_count() > 0, 5)  # no 40 ms full collection in a tick
    assert gc.get_freeze_count() == 0  # and the program that ran it gets its collector back


@pytest.mark.realtime
def test_async_client_follows_and_controls(tmp_path):
    import asyncio
    sock = tmp_path / "skin.sock"

    async def use() -> tuple[list[int], dict]:
        client = AsyncClient(sock)
        seqs = []
        async for event in client.events(since=0, follow=True):
            seqs.append(event.seq)
            if len(seqs) == 10:
                break
        await client.pause("arm")
        paused = await client.status()
        await client.resume("arm")
        with pytest.raises(ClientError, match="outside the safety limits 15..41 degC"):
            await client.set_target("arm.front", 45)
        return seqs, paused

    with daemon_thread(burst_layout(tmp_path / "e.db", per_tick=5), sock):
        seqs, status = asyncio.run(use())
    assert seqs == list(range(1, 11)) and status["loops"]["arm"]["paused"] is True


@pytest.mark.realtime
def test_the_status_set_and_pause_commands(tmp_path, capsys):
    from skinframe.cli.main import main
    sock = str(tmp_path / "skin.sock")
    with daemon_thread(ONE_PATCH, tmp_path / "skin.sock"):
        assert main(["status", "--socket", sock]) == 0
        out = capsys.readouterr().out
        assert "skin 'test' at" in out and "loop arm: running" in out and "arm.front" in out
        assert main(["set", "arm.front", "50", "--socket", sock]) == 1
        assert "outside the safety limits 15..41 degC" in capsys.readouterr().err
        assert main(["set", "arm.front", "31", "--socket", sock]) == 0
        assert main(["pause", "arm", "--socket", sock]) == 0
        assert main(["status", "--socket", sock, "--json"]) == 0
        status = json.loads(capsys.readouterr().out.split("\n", 2)[2])
        # the pause is done when the command returns; its event is published in the next tick's
        # publish stage, which a busy machine may hold back a while: it comes, and it is the last
        paused = "pause loop arm: paused: held in its safe state (control)"

        def last_event_is_the_pause() -> bool:
            assert main(["events", "--socket", sock, "--text"]) == 0  # no --follow: every event there is
            lines = capsys.readouterr().out.splitlines()
            return bool(lines) and lines[-1].endswith(paused)
        assert wait_until(last_event_is_the_pause, timeout_s=10.0)
        assert status["loops"]["arm"]["paused"] and status["loops"]["arm"]["patches"]["arm.front"]["target_c"] == 31


@pytest.mark.realtime
@pytest.mark.faults
def test_a_stalled_subscriber_catches_up_from_the_store_and_the_others_go_on(tmp_path, monkeypatch):
    monkeypatch.setattr(server, "STREAM_QUEUE", 200)
    monkeypatch.setattr(server, "STREAM_BUFFER", 40_000)
    sock = tmp_path / "skin.sock"
    with daemon_thread(burst_layout(tmp_path / "e.db", per_tick=400, total=12000), sock) as daemon:
        stalled = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        stalled.connect(str(sock))
        stalled.sendall(b'{"op": "events", "since": 0, "follow": true}\n')  # and then reads nothing for a while
        others = [Client(sock).events(since=0, follow=True) for _ in range(3)]
        for stream in others:
            seqs = []
            for event in stream:
                seqs.append(event.seq)
                if len(seqs) == 12000:
                    break
            assert seqs == list(range(1, 12001))
            stream.close()
        assert daemon.skin.devices["board1"].applied.pump_duty_pct > 0  # the loop ran all along
        stalled.settimeout(10)
        f = stalled.makefile("rb")
        seqs = [json.loads(f.readline())["seq"] for _ in range(12000)]
        stalled.close()
        assert daemon.endpoint.catch_ups >= 1  # the stalled one fell behind, as this test intends
    assert seqs == list(range(1, 12001))  # every event, although its queue overflowed


@pytest.mark.realtime
def test_a_live_subscriber_that_stops_reading_is_caught_up_from_the_store(tmp_path, monkeypatch):
    monkeypatch.setattr(server, "STREAM_BUFFER", 20_000)
    sock = tmp_path / "skin.sock"
    with daemon_thread(burst_layout(tmp_path / "e.db", per_tick=300, total=6000, start_s=1.0), sock) as daemon:
        slow = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        slow.connect(str(sock))
        slow.sendall(b'{"op": "events", "follow": true}\n')  # live from the start: nothing to replay
        slow.settimeout(10)
        f = slow.makefile("rb")
        seqs = [json.loads(f.readline())["seq"]]  # it is live and reading...
        assert wait_until(lambda: daemon.skin.bus.last_seq >= 4000, 20)  # ...then reads nothing for a while
        while seqs[-1] != 6000:
            seqs.append(json.loads(f.readline())["seq"])
        slow.close()
        assert daemon.endpoint.catch_ups >= 1
    assert seqs == list(range(seqs[0], 6001))


@pytest.mark.realtime
def test_without_a_store_a_stream_that_falls_too_far_behind_is_told_what_it_lost(tmp_path, monkeypatch):
    monkeypatch.setattr(server, "RING", 500)
    monkeypatch.setattr(server, "STREAM_QUEUE", 100)
    monkeypatch.setattr(server, "STREAM_BUFFER", 20_000)
    sock = tmp_path / "skin.sock"
    with daemon_thread(burst_layout(None, per_tick=500, total=3000), sock):
        stalled = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        stalled.connect(str(sock))
        stalled.sendall(b'{"op": "events", "follow": true}\n')
        time.sleep(1.5)  # every event published meanwhile; the ring keeps the last 500
        stalled.settimeout(10)
        f = stalled.makefile("rb")
        items = []
        while not items or items[-1].get("seq") != 3000:
            items.append(json.loads(f.readline()))
        stalled.close()
    lost = [i for i in items if i["kind"] == "lost"]
    seqs = [i["seq"] for i in items if i["kind"] == "contact"]
    assert lost and seqs[-1] == 3000
    # what came and what was announced lost cover every event, in order
    covered = sorted(seqs + [s for i in lost for s in range(i["first_seq"], i["last_seq"] + 1)])
    assert covered == list(range(covered[0], 3001))


# --- the endpoint's doors ---------------------------------------------------------------------


@pytest.mark.realtime
def test_the_socket_is_private_or_shared_with_one_group(tmp_path):
    sock = tmp_path / "skin.sock"
    with daemon_thread(ONE_PATCH, sock):
        assert stat.S_IMODE(os.stat(sock).st_mode) == 0o600
    group = grp.getgrgid(os.getgid()).gr_name
    with daemon_thread(ONE_PATCH, sock, socket_group=group, socket_mode=0o660):
        st = os.stat(sock)
        assert stat.S_IMODE(st.st_mode) == 0o660 and st.st_gid == os.getgid()
    assert not sock.exists()  # removed on stop


@pytest.mark.realtime
def test_a_socket_group_that_does_not_exist_is_one_clear_error(tmp_path):
    from skinframe.errors import SkinframeError
    with pytest.raises(SkinframeError, match="socket group 'no-such-group-here' does not exist"):
        with daemon_thread(ONE_PATCH, tmp_path / "skin.sock", socket_group="no-such-group-here"):
            pass


@pytest.mark.realtime
def test_tcp_needs_the_token_and_listens_on_loopback(tmp_path):
    token = "correct horse battery staple"
    sock = tmp_path / "skin.sock"
    with daemon_thread(ONE_PATCH, sock, tcp=("127.0.0.1", 0), token=token) as daemon:
        port = daemon.endpoint.tcp_port
        with pytest.raises(ClientError, match="not authorised"):
            Client(tcp=("127.0.0.1", port), token="wrong").status()
        with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
            s.sendall(b'{"op": "status"}\n')
            reply = json.loads(s.makefile("rb").readline())
        assert reply["ok"] is False and "the first request on TCP is" in reply["error"]
        assert Client(tcp=("127.0.0.1", port), token=token).status()["skin"] == "test"


# --- the daemon as a process ------------------------------------------------------------------


@pytest.mark.realtime
def test_sigterm_leaves_every_loop_safe_on_the_board_and_exits_0(tmp_path):
    with host_on_board(tmp_path) as (host, board, socket):
        term_at = board.now()
        host.send_signal(signal.SIGTERM)
        assert host.wait(10) == 0
        assert wait_until(lambda: board.in_safe_state, 0.4)
        # the host ran its loop up to the signal and then commanded the board safe itself (on a busy
        # machine its last heartbeat may come late enough for the watchdog to say so too, after it)
        assert board.sim.watchdog_fired_s is None or board.sim.watchdog_fired_s >= term_at
        last = board.sim.command
        assert not last.peltier_enable and last.pump_duty_pct == 0 and last.valve_mask == 0
        assert not socket.exists()


@pytest.mark.realtime
def test_a_second_signal_exits_at_once(tmp_path):
    # a board that never answers: the daemon waits in its startup, where one signal cannot stop it
    layout = tmp_path / "layout.yaml"
    layout.write_text(serial_patch("loop://", ", connect_timeout_s: 30"))
    host = start_daemon(layout, "--socket", str(tmp_path / "skin.sock"), "-v")
    try:
        seen = ""
        while "starting skin" not in seen:  # its signal handlers are in place from here on
            line = host.stderr.readline()
            assert line, f"the daemon ended before starting: {seen}"
            seen += line
        time.sleep(0.5)
        host.send_signal(signal.SIGTERM)
        time.sleep(0.3)
        host.send_signal(signal.SIGTERM)
        assert host.wait(5) == 130
        err = seen + host.stderr.read()
        assert "SIGTERM: stopping" in err and "SIGTERM again: exiting now" in err
    finally:
        if host.poll() is None:
            host.kill()


@pytest.mark.realtime
def test_a_second_daemon_on_the_same_skin_is_refused(tmp_path):
    layout = tmp_path / "layout.yaml"
    layout.write_text(ONE_PATCH.replace("skin: test", f"skin: lock-test-{os.getpid()}"))
    first = start_daemon(layout)
    try:
        assert wait_until(lambda: any(p.name.startswith("lock-test") for p in _runtime().glob("*.sock")), 20)
        second = subprocess.run([sys.executable, "-m", "skinframe.cli", "run", str(layout), "--quiet"],
                                capture_output=True, text=True, timeout=30, cwd=REPO)
        assert second.returncode == 1
        assert f"skin 'lock-test-{os.getpid()}' is driven by another daemon already (pid {first.pid}" in second.stderr
    finally:
        first.send_signal(signal.SIGTERM)
        first.wait(10)


def _runtime():
    from skinframe.service.paths import runtime_dir
    return runtime_dir()


@pytest.mark.realtime
def test_systemd_is_told_ready_then_stopping(tmp_path):
    notify = tmp_path / "notify"
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    listener.bind(str(notify))
    listener.settimeout(20)
    layout = tmp_path / "layout.yaml"
    layout.write_text(ONE_PATCH)
    host = start_daemon(layout, "--duration", "1", "--socket", str(tmp_path / "skin.sock"),
                        env={**os.environ, "NOTIFY_SOCKET": str(notify)})
    try:
        assert listener.recv(100) == b"READY=1"
        assert (tmp_path / "skin.sock").is_socket()  # ready means listening
        assert listener.recv(100) == b"STOPPING=1"
        assert host.wait(10) == 0
    finally:
        listener.close()
        if host.poll() is None:
            host.kill()


@pytest.mark.realtime
@pytest.mark.faults
def test_sigkill_in_a_burst_loses_no_event_a_subscriber_saw_and_numbering_goes_on(tmp_path):
    db = tmp_path / "events.db"
    layout = tmp_path / "layout.yaml"
    layout.write_text(burst_layout(db, per_tick=200))
    sock = tmp_path / "skin.sock"
    host = start_daemon(layout, "--socket", str(sock))
    seen = []
    try:
        if not wait_until(sock.is_socket, 60):  # start-up on a busy machine may take a while
            fail_with_stderr(host, "the daemon did not serve within 60 s")
        for event in Client(sock).events(since=0, follow=True):
            seen.append(event.seq)
            if len(seen) == 3000:
                os.kill(host.pid, signal.SIGKILL)  # mid-burst: 200 events a tick, 2000 a second
                break
    finally:
        if host.poll() is None:
            host.kill()
        host.wait(10)
    store = EventStore(db)
    assert store.integrity() == "ok"
    stored = [e.seq for e in store.query(limit=10**6)]
    assert stored == list(range(1, len(stored) + 1)) and len(stored) >= 3000  # no gap
    assert set(seen) <= set(stored)  # nothing a subscriber was sent is lost
    last = stored[-1]
    store.close()

    layout.write_text(burst_layout(db, per_tick=5, total=10))
    restarted = subprocess.run([sys.executable, "-m", "skinframe.cli", "run", str(layout), "--quiet", "--duration",
                                "1", "--speed", "max"], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert restarted.returncode == 0, restarted.stderr
    store = EventStore(db, readonly=True)
    assert [e.seq for e in store.query(since=last - 1)] == list(range(last, last + 11))  # numbering goes on


@pytest.mark.realtime
def test_logs_can_be_json_lines_with_a_logger_per_component(tmp_path):
    layout = tmp_path / "layout.yaml"
    layout.write_text(ONE_PATCH)
    done = subprocess.run([sys.executable, "-m", "skinframe.cli", "run", str(layout), "--quiet", "--duration", "1",
                           "--socket", str(tmp_path / "s.sock"), "--log-format", "json", "-v"],
                          capture_output=True, text=True, timeout=60, cwd=REPO)
    assert done.returncode == 0
    records = [json.loads(line) for line in done.stderr.splitlines()]
    assert {"ts", "level", "logger", "msg"} <= set(records[0])
    assert any(r["logger"] == "skinframe.service.daemon" and "serving events and control on" in r["msg"] for r in records)


def test_clients_find_the_one_live_daemon_and_skip_sockets_left_by_a_killed_one(tmp_path, monkeypatch):
    from skinframe.locks import FileLock
    from skinframe.service.paths import find_socket, runtime_dir
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    folder = runtime_dir()
    folder.mkdir(mode=0o700)
    for name in ("dead", "alive"):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.bind(str(folder / f"{name}.sock"))
        s.close()
    (folder / "dead.lock").write_text("12345\n")  # its daemon died: nobody holds the lock
    lock = FileLock(folder / "alive.lock", "skin 'alive'")
    lock.acquire()
    try:
        assert find_socket() == folder / "alive.sock"
        with pytest.raises(FileNotFoundError, match="no daemon of skin 'nothing'"):
            find_socket("nothing")
    finally:
        lock.release()
    with pytest.raises(FileNotFoundError, match="no skinframe daemon is running"):
        find_socket()


@pytest.mark.realtime
def test_status_shows_what_each_boards_link_counted(tmp_path, capsys):
    from skinframe.cli.main import main
    layout, link = board_on_pty(tmp_path, "can")
    socket = tmp_path / "skin.sock"
    host = start_daemon(layout, "--socket", str(socket))
    try:
        if not wait_until(lambda: link.board.commands > 5, 60.0):
            fail_with_stderr(host, "the host did not drive the board within 60 s")
        link.bus.inject(b"Tzz\r")  # one line the adapter garbled
        assert wait_until(lambda: Client(socket).status()["links"]["board1"].get("malformed SLCAN lines") == 1)
        assert main(["status", "--socket", str(socket)]) == 0
        out = capsys.readouterr().out
        line = next(line for line in out.splitlines() if line.startswith("link of board1: late writes "))
        assert ", reconnects 0, host stalls caught up " in line and "malformed SLCAN lines 1" in line
    finally:
        host.kill()
        host.wait(10)
        link.stop()


@pytest.mark.realtime  # a daemon of skin 'test': it takes the skin's lock, as the real-time tests do
def test_a_regular_file_at_the_socket_path_is_refused_and_kept(tmp_path):
    precious = tmp_path / "notes.txt"
    precious.write_text("not a socket")
    with pytest.raises(SkinframeError, match="there is a regular file at that path, not a socket a daemon left"):
        with daemon_thread(ONE_PATCH, precious):
            pass
    assert precious.read_text() == "not a socket"


@pytest.mark.realtime
def test_without_a_store_a_restarted_daemon_numbers_after_the_last_run(tmp_path):
    sock = tmp_path / "skin.sock"
    runs = []
    for _ in range(2):
        with daemon_thread(burst_layout(None, per_tick=5, total=20), sock):
            events = []
            for event in Client(sock).events(since=0, follow=True):
                events.append(event)
                if len([e for e in events if not isinstance(e, EventsLost)]) == 20:
                    break
        runs.append(events)
    first, lost_second = runs
    lost, *second = lost_second
    assert [e.seq for e in first] == list(range(1, 21))
    assert lost == EventsLost(20, 1, 20)  # the first run's: no store holds them
    assert [e.seq for e in second] == list(range(21, 41))  # a client's since= from the first run still holds
    assert len({e.run for e in first}) == len({e.run for e in second}) == 1 and first[0].run != second[0].run
    assert all(e.wall_t > 1.7e9 for e in first + second)


@pytest.mark.realtime
@pytest.mark.faults
def test_a_daemon_killed_without_a_store_never_has_its_numbers_reused(tmp_path):
    layout = tmp_path / "layout.yaml"
    layout.write_text(burst_layout(None, per_tick=5))
    sock = tmp_path / "skin.sock"
    seen = []
    for _ in range(2):
        host = start_daemon(layout, "--socket", str(sock))
        try:
            if not wait_until(lambda: serves(sock), 60):  # the killed one left its socket file behind
                fail_with_stderr(host, "the daemon did not serve within 60 s")
            run = []
            for event in Client(sock).events(follow=True):
                run.append(event.seq)
                if len(run) == 50:
                    break
            os.kill(host.pid, signal.SIGKILL)
        finally:
            if host.poll() is None:
                host.kill()
            host.wait(10)
        seen.append(run)
    assert min(seen[1]) > max(seen[0])


@pytest.mark.realtime  # a daemon of skin 'test': it takes the skin's lock, as the real-time tests do
def test_a_damaged_numbering_state_is_one_clear_error(tmp_path, private_state_dir):
    private_state_dir.mkdir(parents=True)
    (private_state_dir / "test.numbering.json").write_text("{not json")
    with pytest.raises(SkinframeError, match="is not an event numbering state"):
        with daemon_thread(ONE_PATCH, tmp_path / "skin.sock"):
            pass


@pytest.mark.realtime
def test_a_follower_is_told_when_the_daemon_stops_and_why(tmp_path):
    sock = tmp_path / "skin.sock"
    follower = None
    with daemon_thread(burst_layout(None, per_tick=2), sock):
        follower = Client(sock).events(follow=True)
        next(follower)
    with pytest.raises(DaemonLost, match=r"the daemon stopped \(") as lost:
        for _ in follower:
            pass
    assert lost.value.stopped is not None and lost.value.last_seq is not None


@pytest.mark.realtime
@pytest.mark.faults
def test_a_follower_of_a_killed_daemon_exits_1_saying_so_or_reconnects_losing_nothing(tmp_path):
    db = tmp_path / "events.db"
    layout = tmp_path / "layout.yaml"
    layout.write_text(burst_layout(db, per_tick=5))
    sock = tmp_path / "skin.sock"
    events = [sys.executable, "-m", "skinframe.cli", "events", "--socket", str(sock), "--follow", "--since", "0"]
    host = start_daemon(layout, "--socket", str(sock))
    plain = reconnecting = None
    try:
        if not wait_until(lambda: serves(sock), 60):
            fail_with_stderr(host, "the daemon did not serve within 60 s")
        plain = subprocess.Popen(events, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        # Ctrl-C as a terminal gives it: a job started in the background (as a CI step may run
        # the suite) inherits SIGINT ignored, and a Python program keeps it so
        reconnecting = subprocess.Popen([*events, "--reconnect"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                        text=True, cwd=REPO,
                                        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        lines: list[dict] = []  # what the reconnecting follower prints, as it prints it
        reader = threading.Thread(target=lambda: lines.extend(json.loads(line) for line in reconnecting.stdout),
                                  daemon=True)
        reader.start()
        time.sleep(3.0)  # both follow
        os.kill(host.pid, signal.SIGKILL)
        host.wait(10)
        out, err = plain.communicate(timeout=30)
        assert plain.returncode == 1 and "lost the daemon after event #" in err and "go on with --since" in err
        assert out  # it followed until then
        host = start_daemon(layout, "--socket", str(sock))  # the same store: numbering goes on after it
        if not wait_until(lambda: serves(sock), 60):
            fail_with_stderr(host, "the restarted daemon did not serve within 60 s")
        # its backoff has grown while the daemon was down (up to 5 s between tries)
        assert wait_until(lambda: len({line["run"] for line in lines}) == 2, 30)
        host.send_signal(signal.SIGTERM)
        assert host.wait(30) in (0, 1)
        time.sleep(1.0)  # it took the last events, and waits for the daemon to come back once more
        reconnecting.send_signal(signal.SIGINT)
        reconnecting.wait(30)
        reader.join(10)
        err = reconnecting.stderr.read()
    finally:
        for process in (host, plain, reconnecting):
            if process is not None and process.poll() is None:
                process.kill()
    assert "reconnecting" in err
    got = [line["seq"] for line in lines]
    assert len({line["run"] for line in lines}) == 2  # it went on with the restarted daemon
    store = EventStore(db, readonly=True)
    stored = [e.seq for e in store.query(limit=10**6)]
    store.close()
    assert got == stored  # every stored event of both runs, once, in order


@pytest.mark.realtime
def test_two_daemons_with_their_own_runtime_dirs_cannot_drive_one_board(tmp_path):
    layout, link = board_on_pty(tmp_path, "serial")
    other = tmp_path / "other.yaml"
    other.write_text(layout.read_text().replace("skin: test", "skin: another-skin"))
    first_env = {**os.environ, "XDG_RUNTIME_DIR": str(tmp_path / "run-a")}
    second_env = {**os.environ, "XDG_RUNTIME_DIR": str(tmp_path / "run-b")}  # as two systemd instances have
    (tmp_path / "run-a").mkdir(mode=0o700)
    (tmp_path / "run-b").mkdir(mode=0o700)
    host = start_daemon(layout, env=first_env)
    try:
        if not wait_until(lambda: link.board.commands > 5, 60.0):
            fail_with_stderr(host, "the first daemon did not drive the board within 60 s")
        second = subprocess.run([sys.executable, "-m", "skinframe.cli", "run", str(other), "--quiet"],
                                capture_output=True, text=True, timeout=60, cwd=REPO, env=second_env)
        assert second.returncode == 1
        assert "(device 'board1') is driven by another daemon already (pid " + str(host.pid) in second.stderr
    finally:
        host.kill()
        host.wait(10)
        link.stop()


@pytest.mark.realtime
def test_bad_filters_and_absurd_requests_get_an_error_reply_and_the_connection_goes_on(tmp_path):
    sock = tmp_path / "skin.sock"
    with daemon_thread(ONE_PATCH, sock):
        requests = [b'{"op": "events", "since": 18446744073709551616}\n', b"[" * 30000 + b"]" * 30000 + b"\n",
                    b'{"op": "events", "phase": "middle"}\n', b'{"op": "events", "kinds": ["zzz"]}\n',
                    b'{"op": "events", "follow": "yes"}\n', b'{"op": "status"}\n']
        replies = raw(sock, *requests)
    errors = [r.get("error", "") for r in replies[:5]]
    assert "'since' must be a sequence number, 0 up to 2^63 - 1" in errors[0]
    assert "malformed request: nested too deeply" in errors[1]
    assert "'phase': no phase 'middle' (expected start, end)" in errors[2]
    assert "'kinds': no kinds 'zzz' (expected contact, fault, control, lost)" in errors[3]
    assert "'follow' must be true or false" in errors[4]
    assert replies[5]["ok"] is True and replies[5]["status"]["skin"] == "test"
