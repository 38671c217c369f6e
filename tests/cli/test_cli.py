"""The skinframe command, end to end; and the README's two commands (the rest of the docs: tests/test_docs.py)."""

from __future__ import annotations

import re
import subprocess
import sys
import time

import numpy as np
import pytest

from skinframe.cli.main import main, parse_duration
from skinframe.config.reader import parse_layout
from tests.helpers.common import CONFIGS, ONE_PATCH, REPO


@pytest.mark.slow
def test_forearm_demo_runs_drives_patches_toward_targets_and_ends_safe(tmp_path, capsys):
    record = tmp_path / "forearm.csv"
    code = main(["run", str(CONFIGS / "forearm.yaml"), "--duration", "20m", "--speed", "max",
                 "--record", str(record)])
    captured = capsys.readouterr()
    out = captured.out
    assert code == 0
    assert "1200.0 s simulated" in out and "loop arm: ran without trips" in out
    # the scenario's 5 s grasp, told with its label, how sure that is, and its heat
    assert re.search(r"contact end arm\.upper\.front \(grasp \d+%, peak \d+\.\d\d W, \d+\.\d J\)", captured.err)
    assert "left in its safe state" in out
    data = np.genfromtxt(record, delimiter=",", names=True, deletechars="")
    assert len(data) == 12001
    for name in ("arm.upper.front", "arm.lower.front", "arm.wrist.top"):
        target = data[f"{name}.target_c"]
        surface = data[f"{name}.surface_c"]
        assert abs(surface[-1] - target[-1]) < 1.5 < abs(surface[0] - target[0])
    assert data["arm.peltier_enable"].max() == 1.0 and data["arm.tripped"].max() == 0.0


@pytest.mark.slow
def test_paper_runs_30_minutes(capsys):
    called = time.monotonic()
    assert main(["run", str(CONFIGS / "paper.yaml"), "--duration", "30m", "--speed", "max", "--quiet"]) == 0
    within_s = time.monotonic() - called
    out = capsys.readouterr().out
    # called by a program that imported skinframe long before: its start-up counts from the call
    after_s = float(re.search(r"start-up: first tick (\d+\.\d+) s after the command started", out).group(1))
    assert 0.0 < after_s < within_s
    assert "1800.0 s simulated" in out and "loop main: ran without trips; left in its safe state" in out
    cover = float(re.search(r"cover: (\d+\.\d+) degC \(target 25\)", out).group(1))
    assert abs(cover - 25.0) < 0.5  # from 22 degC: the prototype's patch reaches its target


@pytest.mark.realtime
def test_the_start_up_line_counts_from_the_command_not_from_the_shell_that_execs_it():
    """A shell runs the last command of a chain (the README's demo line) by exec in the process
    it forked for the chain: the kernel's start time of that process is the fork's. The
    start-up line counted from it, and a fresh clone's demo said its first tick came 33 s
    after it started: the venv and pip install before it."""
    wait_s = 3.0
    start = time.monotonic()
    out = subprocess.run(["bash", "-c", f"sleep {wait_s} && exec {sys.executable} -m skinframe.cli run "
                          f"{CONFIGS / 'forearm.yaml'} --duration 1s --speed max --quiet"],
                         capture_output=True, text=True, check=True).stdout
    command_s = time.monotonic() - start - wait_s
    after_s = float(re.search(r"start-up: first tick (\d+\.\d+) s after the command started", out).group(1))
    assert 0.0 < after_s < command_s  # the sleep before the exec not counted


@pytest.mark.realtime
def test_check_prints_a_summary_or_located_errors_without_traceback(tmp_path):
    ok = subprocess.run([sys.executable, "-m", "skinframe.cli", "check", str(CONFIGS / "forearm.yaml")],
                        capture_output=True, text=True)
    assert ok.returncode == 0 and "8 patch(es)" in ok.stdout and "layout OK" in ok.stdout
    assert "detection:" not in ok.stdout  # surface sensors: every patch finds a grasp in a second or two
    pipe = subprocess.run([sys.executable, "-m", "skinframe.cli", "check", str(CONFIGS / "paper-pipe.yaml")],
                          capture_output=True, text=True)
    assert pipe.returncode == 0 and "layout OK" in pipe.stdout
    assert "detection: patch 'cover' (pipe sensor only): a firm grasp" in pipe.stdout  # what the run will warn of
    with_sink = tmp_path / "with-sink.yaml"
    with_sink.write_text((CONFIGS / "paper-pipe.yaml").read_text()
                         + "sinks:\n  log: {kind: jsonl, path: events.jsonl}\n")
    sunk = subprocess.run([sys.executable, "-m", "skinframe.cli", "check", str(with_sink)], capture_output=True,
                          text=True)
    assert sunk.returncode == 0 and "detection: patch 'cover'" in sunk.stdout
    assert not (tmp_path / "events.jsonl").exists()  # checking makes no sink, opens no file
    assert "safety:" not in sunk.stdout.replace("  safety: targets", "")  # the default rows ask nothing more
    limited = tmp_path / "limited.yaml"
    limited.write_text((CONFIGS / "paper-pipe.yaml").read_text()
                       + "safety:\n  contact_limits: [{after_s: 600, max_c: 22.5}]\n")
    held = subprocess.run([sys.executable, "-m", "skinframe.cli", "check", str(limited)], capture_output=True,
                          text=True)
    assert held.returncode == 0 and (
        "safety: patch 'cover': its observer does not time its contacts, so the guard holds it to every "
        "safety.contact_limits row at all times: its cover is kept at or below 22.5 degC, and 0.5 degC beyond that "
        "trips the loop; its target of 23 degC is outside that and will not be reached") in held.stdout
    bad = tmp_path / "bad.yaml"
    bad.write_text(ONE_PATCH.replace("flow_ml_min", "flow_ml_mn").replace("target_c: 30", "target_c: off"))
    out = subprocess.run([sys.executable, "-m", "skinframe.cli", "check", str(bad)], capture_output=True, text=True)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert f"{bad}:9:12: loops.arm.pump.flow_ml_mn: unknown key (did you mean 'flow_ml_min'?)" in out.stderr
    assert f"{bad}:16:19: loops.arm.patches[0].target_c: 'off' is a YAML boolean" in out.stderr
    assert "2 problems found" in out.stderr


def test_plugins_lists_every_builtin_kind(capsys):
    assert main(["plugins", "--options"]) == 0
    out = capsys.readouterr().out
    for kind, category in (("sim", "device (actuator+sensors)"), ("bangbang", "controller"), ("jsonl", "sink")):
        assert re.search(rf"^{kind}\s+{re.escape(category)}\s+skinframe_plugins\.\w+\s+0\.1\.0", out, re.M), out
    assert "noise_c: a number in 0..5, default 0.01" in out


def test_bad_command_lines(capsys, tmp_path):
    assert main(["run", str(CONFIGS / "paper.yaml"), "--speed", "max"]) == 2
    assert "--speed max needs --duration" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", str(CONFIGS / "paper.yaml"), "--duration", "soon"])
    scenario = tmp_path / "s.yaml"
    scenario.write_text("touches: [{patch: nobody, onset_s: 1, duration_s: 2}]\n")
    assert main(["run", str(CONFIGS / "paper.yaml"), "--duration", "1m", "--speed", "max",
                 "--scenario", str(scenario)]) == 2
    assert f"{scenario}:1:19: touches[0].patch: no patch named 'nobody'" in capsys.readouterr().err


def test_scenario_file_and_seed(tmp_path, capsys):
    scenario = tmp_path / "s.yaml"
    scenario.write_text("faults: [{channel: proto/ch1, kind: open, at_s: 5}]\n")
    events = tmp_path / "ev.jsonl"
    layout = tmp_path / "p.yaml"
    layout.write_text((CONFIGS / "paper.yaml").read_text() + f"sinks:\n  log: {{kind: jsonl, path: {events}}}\n")
    assert main(["run", str(layout), "--duration", "10s", "--speed", "max", "--seed", "5",
                 "--scenario", str(scenario)]) == 1  # a loop tripped: the run failed
    out = capsys.readouterr()
    assert "TRIPPED: pipe sensor proto/ch1 of patch 'cover': open circuit" in out.out
    assert "fault loop main: pipe sensor proto/ch1" in out.err
    import json
    lines = [json.loads(l) for l in events.read_text().splitlines()]
    assert lines[0]["kind"] == "fault" and lines[0]["seq"] == 1 and lines[0]["latched"] is True


def test_durations():
    assert parse_duration("30m") == 1800 and parse_duration("1.5h") == 5400 and parse_duration("90") == 90


def _readme() -> str:
    return (REPO / "README.md").read_text()


def test_readme_has_the_two_commands_and_ci_runs_the_test_command():
    readme = _readme()
    blocks = re.findall(r"```sh\n(.*?)\n```", readme, re.S)
    assert "skinframe run configs/forearm.yaml" in blocks[0] and "pip install -e ." in blocks[0]
    assert "pytest" in blocks[1]
    assert blocks[1] in (REPO / ".ci" / "run").read_text()


def test_status_line_shows_time_temperatures_targets_and_events(capsys):
    from skinframe.cli.run import StatusLine
    from skinframe.config.reader import parse_layout
    from skinframe.engine.scheduler import TickInfo
    from skinframe.engine.skin import Skin
    from skinframe.events.bus import FaultEvent
    skin = Skin(parse_layout(ONE_PATCH))
    skin.run(1.0)
    line = StatusLine(skin, enabled=True)
    line.event(FaultEvent(1.0, "safety", "pipe sensor board1/ch1 of patch 'arm.front': open circuit", "arm",
                          ("arm.front",), True, seq=7))
    line.tick(TickInfo(10, 1.0))
    err = capsys.readouterr().err
    assert "#7 fault loop arm: pipe sensor board1/ch1 of patch 'arm.front': open circuit (safety)" in err
    assert "t      1.0 s" in err and "arm.front 22.0" in err and "/30" in err and "events 1" in err


FAILING_TICK_PLUGIN = '''
from skinframe import hookimpl

@hookimpl(wrapper=True)
def skinframe_tick(skin, tick):
    result = yield
    if tick.index == 10:
        raise RuntimeError("the plugin's own bug")
    return result
'''


def test_a_run_where_a_plugin_failed_and_tripped_exits_1_and_says_so(tmp_path, capsys, monkeypatch):
    (tmp_path / "buggy_tick_plugin.py").write_text(FAILING_TICK_PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    layout = tmp_path / "layout.yaml"
    layout.write_text(ONE_PATCH.replace("tick_s: 0.1\n", "tick_s: 0.1\nplugins: [buggy_tick_plugin]\n"))
    assert main(["run", str(layout), "--speed", "max", "--duration", "5s", "--quiet"]) == 1
    out = capsys.readouterr().out
    assert "loop arm: TRIPPED: plugin 'buggy_tick_plugin': skinframe_tick raised RuntimeError: the plugin's own bug" in out
    assert "trip at 1.0 s (plugin 'buggy_tick_plugin')" in out and "still latched" in out


def test_the_summary_lists_a_trip_that_was_cleared_and_the_run_still_failed():
    from skinframe.cli.run import format_summary
    from skinframe.engine.skin import Skin
    skin = Skin(parse_layout(ONE_PATCH))

    def operator(info):
        if info.index == 20:
            skin.guard.trip("arm", info.t, "safety", "a trip for the test")
        if info.index == 40:
            skin.reset("arm")
    summary = skin.run(10.0, on_tick=operator)
    assert summary.trips == {} and summary.failed
    assert [(h["loop"], h["t"], h["cleared_t"]) for h in summary.trip_history] == [("arm", 2.0, 4.0)]
    text = format_summary(skin, summary, None, first_tick_after_s=1.5)
    assert "start-up: first tick 1.50 s after the command started, taking " in text
    assert f"tick time: p50 {summary.tick_time.percentile(50) * 1e3:.2f} ms" in text
    assert "loop arm: tripped 1 time(s), cleared" in text
    assert "trip at 2.0 s (safety): a trip for the test; cleared at 4.0 s" in text
    assert f"{summary.events} events (#1 to #{summary.events})" in text


def test_a_jsonl_path_is_relative_to_the_layout_and_a_bad_one_fails_before_the_run(tmp_path, capsys, monkeypatch):
    folder = tmp_path / "lab"
    folder.mkdir()
    layout = folder / "layout.yaml"
    layout.write_text(ONE_PATCH + "sinks:\n  log: {kind: jsonl, path: events.jsonl}\n"
                      "scenario:\n  targets: [{at_s: 1, patch: arm.front, target_c: 31}]\n")
    monkeypatch.chdir(tmp_path)  # not the layout's folder
    assert main(["run", str(layout), "--speed", "max", "--duration", "3s", "--quiet"]) == 0
    assert '"kind":"control","t":1.0,"source":"scenario","action":"set"' in (folder / "events.jsonl").read_text()
    (folder / "blocked").write_text("a file, not a folder")
    layout.write_text(ONE_PATCH + "sinks:\n  log: {kind: jsonl, path: blocked/events.jsonl}\n")
    assert main(["run", str(layout), "--speed", "max", "--duration", "3s", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "sink" in err and f"cannot append events to {folder / 'blocked' / 'events.jsonl'}" in err


def test_events_db_on_a_file_that_is_not_a_store_says_so(tmp_path, capsys):
    (tmp_path / "notes.db").write_text("not sqlite")
    assert main(["events", "--db", str(tmp_path / "notes.db")]) == 1
    assert f"{tmp_path / 'notes.db'} is not an event store" in capsys.readouterr().err


@pytest.mark.parametrize("args, message", [(["--duration", "0"], "expected more than 0"),
                                           (["--duration", "10s", "--record-max-mb", "-5"], "above 0")])
def test_durations_and_sizes_that_make_no_sense_are_refused(args, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["run", str(CONFIGS / "forearm.yaml"), "--speed", "max", *args])
    assert exit_info.value.code == 2 and message in capsys.readouterr().err


def test_the_dashboard_s_options_are_checked_before_anything_opens(tmp_path, capsys):
    layout = tmp_path / "one.yaml"
    layout.write_text(ONE_PATCH)
    assert main(["run", str(layout), "--speed", "max", "--duration", "1s", "--web", "0", "--no-serve"]) == 2
    assert "--web serves the dashboard beside the daemon's socket: drop --no-serve" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", str(layout), "--web", "70000"])
    assert "invalid port 70000" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", str(layout), "--web-rate", "0"])
    assert "above 0" in capsys.readouterr().err


@pytest.mark.parametrize("flag", ["--web", "--metrics"])
def test_a_dashboard_or_metrics_port_in_use_is_one_clear_error(flag, tmp_path, capsys):
    import socket as sockets
    layout = tmp_path / "one.yaml"
    layout.write_text(ONE_PATCH)
    with sockets.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        code = main(["run", str(layout), "--speed", "max", "--duration", "1s", "--quiet", "--socket",
                     str(tmp_path / "s.sock"), flag, f"127.0.0.1:{port}"])
    assert code == 1  # the machine's state, not the command line: like a skin another daemon drives
    assert f"{flag} 127.0.0.1:{port}: Address already in use" in capsys.readouterr().err
    assert not (tmp_path / "s.sock").exists()  # nothing left behind
