"""The Zenoh transport and client, over loopback only: peer sessions with scouting off and
explicit tcp/127.0.0.1 endpoints (nothing multicast, nothing beyond 127.0.0.0/8)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("zenoh")

from skinframe.service.zenoh.client import ZenohClient  # noqa: E402
from tests.helpers.common import REPO, free_port, wait_until  # noqa: E402
from tests.helpers.daemons import burst_layout, daemon_thread, fail_with_stderr, start_daemon  # noqa: E402

GEOMETRY = "        geometry: {link: l_forearm, position_m: [0.1, 0.02, 0.03], normal: [0, 0, 2], area_m2: 0.002}\n"


def zenoh_layout(tmp_path: Path, skin: str, port: int, total: int, store: bool = True, per_tick: int = 5,
                 start_s: float = 0.5) -> Path:
    """A burst layout (``total`` contact events, ``per_tick`` a tick) with geometry, a store,
    and a zenoh transport listening on 127.0.0.1:``port``."""
    text = burst_layout(tmp_path / f"{skin}.db" if store else None, per_tick=per_tick, total=total,
                        start_s=start_s, skin=skin)
    text = text.replace("        target_c: 30\n", "        target_c: 30\n" + GEOMETRY, 1)
    text += f"transports:\n  bus: {{kind: zenoh, listen: [tcp/127.0.0.1:{port}], telemetry_hz: 5}}\n"
    path = tmp_path / f"{skin}.yaml"
    path.write_text(text)
    return path


@pytest.fixture
def env(tmp_path):
    """Each test's daemons keep their sockets and numbering in its own folders."""
    e = dict(os.environ, XDG_RUNTIME_DIR=str(tmp_path / "run"), XDG_STATE_HOME=str(tmp_path / "state"))
    for key in ("XDG_RUNTIME_DIR", "XDG_STATE_HOME"):
        Path(e[key]).mkdir(parents=True, exist_ok=True)
    return e


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def client(*ports: int, **options) -> ZenohClient:
    return ZenohClient(connect=[f"tcp/127.0.0.1:{p}" for p in ports], **options)


def by_skin(lines: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for line in lines:
        out.setdefault(line["skin"], []).append(line)
    return out


def test_two_daemons_contacts_reach_a_subscriber_in_another_process_once_in_order_with_geometry(tmp_path, env):
    ports = free_port(), free_port()
    layouts = [zenoh_layout(tmp_path, f"arm{i}", port, total=150) for i, port in enumerate(ports)]
    follower = subprocess.Popen([sys.executable, "-m", "skinframe.cli", "events", "--zenoh", "--follow",
                                 "--since", "0", *[f"--zenoh-connect=tcp/127.0.0.1:{p}" for p in ports]],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=env,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    daemons = [start_daemon(layout, "--duration", "20s", env=env) for layout in layouts]
    lines: list[dict] = []
    try:
        os.set_blocking(follower.stdout.fileno(), True)
        deadline = time.monotonic() + 60
        while len(lines) < 300 and time.monotonic() < deadline:
            line = follower.stdout.readline()
            if not line:
                break
            lines.append(json.loads(line))
        if len(lines) < 300:
            for d in daemons:
                if d.poll() is not None:
                    fail_with_stderr(d, "a daemon ended early")
            fail_with_stderr(follower, f"the subscriber had {len(lines)} of 300 events after 60 s")
    finally:
        for d in daemons:
            stop(d)
        stop(follower, signal.SIGINT)
    skins = by_skin(lines)
    assert sorted(skins) == ["arm0", "arm1"]
    for skin, events in skins.items():
        assert [e["seq"] for e in events] == list(range(1, 151)), skin  # every one, once, in order
        first = events[0]
        assert first["kind"] == "contact" and first["patch"] == "arm.front" and first["host"].endswith(
            tuple(str(d.pid) for d in daemons))
        assert first["link"] == "l_forearm" and first["position_m"] == [0.1, 0.02, 0.03]
        assert first["normal"] == [0.0, 0.0, 1.0] and first["area_m2"] == 0.002


def test_a_late_subscriber_and_one_whose_daemon_restarts_lose_nothing_and_get_nothing_twice(tmp_path, env):
    port = free_port()
    layout = zenoh_layout(tmp_path, "arm", port, total=100)
    first = start_daemon(layout, env=env)
    try:
        with client(port, timeout_s=5.0) as body:
            # joins late: every event is out before it subscribes
            assert wait_until(lambda: body.daemons().get("arm") and body.history("arm", 99)[0], 30), \
                "the daemon did not store its 100 events"
            got = []
            stream = body.events(since=0, idle_s=20.0)
            for item in stream:
                got.append(item.event.seq)
                if len(got) == 100:
                    break
            assert got == list(range(1, 101))
            # the daemon restarts (a new run with the same store): the follower, still there,
            # gets the new run's events after the old ones, whatever it missed while the
            # daemon was away filled from the history
            stop(first)
            layout.write_text(layout.read_text().replace("total: 100", "total: 60"))
            second = start_daemon(layout, env=env)
            try:
                for item in stream:
                    got.append(item.event.seq)
                    if len(got) == 160:
                        break
                # what the daemon holds, as a client that does not follow reads it (every page)
                stored = [item.event.seq for item in body.events(0, follow=False)]
            finally:
                stop(second)
    finally:
        stop(first)
    assert len(got) == 160 and got == sorted(set(got)) and got == stored


def test_the_events_of_the_last_ticks_reach_the_subscriber_before_the_daemon_stops(tmp_path):
    port = free_port()
    text = zenoh_layout(tmp_path, "arm", port, total=0, per_tick=5).read_text()  # a burst every tick, to the end
    with client(port) as body:
        stream = body.events(since=0, idle_s=10.0)
        with daemon_thread(text, tmp_path / "s.sock") as d:
            got = [next(stream).event.seq]  # following
            time.sleep(1.0)
        stored = d.endpoint.feed.last_seq
        for item in stream:
            got.append(item.event.seq)
            if item.event.seq >= stored:
                break
    assert got == list(range(1, stored + 1))


def test_history_answers_between_times_and_refuses_bad_parameters(tmp_path):
    port = free_port()
    text = zenoh_layout(tmp_path, "arm", port, total=40, per_tick=2).read_text()
    with daemon_thread(text, tmp_path / "s.sock", speed=2.0) as d, client(port) as body:
        assert wait_until(lambda: d.endpoint.feed.last_seq >= 40, 20)
        assert [e.seq for e in body.history("arm", 0)[0]] == list(range(1, 41))
        middle = body.history("arm", 0)[0][19].wall_t
        replies = list(body.session.get(f"skin/arm/@history?from={middle};to={middle + 3600}", timeout=5))
        lines = replies[0].ok.payload.to_bytes().splitlines()
        assert json.loads(lines[0])["seq"] <= 21 and json.loads(lines[-1])["end"]
        bad = list(body.session.get("skin/arm/@history?since=x", timeout=5))
        assert bad[0].err is not None and "'since' must be a whole number" in bad[0].err.payload.to_bytes().decode()


def test_each_loops_state_is_published_at_the_transports_rate(tmp_path):
    port = free_port()
    text = zenoh_layout(tmp_path, "arm", port, total=1, store=False).read_text()  # telemetry_hz: 5
    states: list[dict] = []
    with daemon_thread(text, tmp_path / "s.sock") as d, client(port) as body:
        sub = body.session.declare_subscriber("skin/arm/*/state", lambda s: states.append(
            (str(s.key_expr), json.loads(s.payload.to_bytes()))))
        assert wait_until(lambda: len(states) >= 6, 10)
        sub.undeclare()
        target = d.skin.loops[0].state.target_c[0]
    keys = {k for k, _ in states}
    values = [v for _, v in states]
    assert keys == {"skin/arm/arm/state"}
    assert values[0]["patches"] == ["arm.front"] and values[0]["target_c"] == [target]
    assert {"controlled_c", "pipe_c", "heat_flow_w", "contact", "tank_c", "peltier_c", "tripped"} <= set(values[0])
    times = [v["t"] for v in values]
    assert all(b - a >= 0.15 for a, b in zip(times, times[1:])), times  # 5 Hz, not every tick


def test_control_through_zenoh_needs_the_token_and_stays_within_the_safety_limits(tmp_path):
    port = free_port()
    text = zenoh_layout(tmp_path, "arm", port, total=1, store=False).read_text()
    with daemon_thread(text, tmp_path / "s.sock", token="s3cret") as d:
        with client(port) as anyone:
            assert anyone.request("arm", "status")["status"]["skin"] == "arm"  # status is open, as events are
            with pytest.raises(Exception, match="not authorised: a wrong or missing token"):
                anyone.set_target("arm", "arm.front", 32.0)
        with client(port, token="wrong") as wrong, pytest.raises(Exception, match="not authorised"):
            wrong.pause("arm", "arm")
        with client(port, token="s3cret") as owner:
            with pytest.raises(Exception, match="outside the safety limits"):
                owner.set_target("arm", "arm.front", 45.0)
            owner.set_target("arm", "arm.front", 32.0)
            assert wait_until(lambda: d.skin.status()["loops"]["arm"]["patches"]["arm.front"]["target_c"] == 32.0, 5)
            owner.pause("arm", "arm")
            assert wait_until(lambda: "arm" in d.skin.guard.paused, 5)
    with daemon_thread(text, tmp_path / "s2.sock") as d, client(port, token="anything") as owner:
        with pytest.raises(Exception, match="refused: the daemon has no token"):
            owner.set_target("arm", "arm.front", 32.0)


def test_a_killed_daemon_leaves_the_zenoh_status_within_two_seconds(tmp_path, env):
    port = free_port()
    host = start_daemon(zenoh_layout(tmp_path, "arm", port, total=1, store=False), env=env)
    try:
        with client(port) as body:
            assert wait_until(lambda: "arm" in body.daemons(), 30), "the daemon never appeared"
            shown = subprocess.run([sys.executable, "-m", "skinframe.cli", "status", "--zenoh",
                                    f"--zenoh-connect=tcp/127.0.0.1:{port}"], capture_output=True, text=True,
                                   cwd=REPO, env=env, timeout=30)
            assert shown.returncode == 0 and f"-{host.pid}] skin 'arm'" in shown.stdout, shown.stderr
            host.kill()
            killed = time.monotonic()
            assert wait_until(lambda: "arm" not in body.daemons(0.5), 10)
            assert time.monotonic() - killed < 2.0
        shown = subprocess.run([sys.executable, "-m", "skinframe.cli", "status", "--zenoh",
                                f"--zenoh-connect=tcp/127.0.0.1:{port}"], capture_output=True, text=True,
                               cwd=REPO, env=env, timeout=30)
        assert shown.returncode == 0 and "no skinframe daemon on the Zenoh network" in shown.stdout
    finally:
        stop(host)


def _listening() -> set[str]:
    out = subprocess.run(["ss", "-ltnup"], capture_output=True, text=True).stdout.splitlines()
    return {line.split()[4] for line in out if f"pid={os.getpid()}," in line}


@pytest.mark.skipif(not shutil.which("ss"), reason="needs ss (iproute2) to list listening sockets")
def test_a_session_that_only_connects_opens_no_port():
    before = _listening()
    with client(free_port()):
        time.sleep(0.3)
        opened = _listening() - before
    assert opened == set(), opened  # Zenoh's default would listen on a random port of every interface
