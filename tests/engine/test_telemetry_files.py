"""Telemetry files: rotation, and the plot drawn from them."""

from __future__ import annotations

import builtins

import numpy as np
import pytest

from skinframe.cli.main import main
from skinframe.config.reader import parse_layout
from skinframe.engine.skin import Skin
from skinframe.engine.telemetry import TelemetryRecorder
from tests.helpers.common import ONE_PATCH

SCENARIO = "scenario:\n  touches: [{patch: arm.front, onset_s: 100, duration_s: 20, kind: grasp}]\n"


def record(path, seconds: float, **options) -> TelemetryRecorder:
    skin = Skin(parse_layout(ONE_PATCH + SCENARIO))
    recorder = TelemetryRecorder(path, skin.loops, **options)
    skin.run(seconds, recorder=recorder)
    return recorder


def test_a_rotated_telemetry_file_keeps_its_newest_files_each_with_its_header(tmp_path):
    path = tmp_path / "run.csv"
    recorder = record(path, 300.0, max_bytes=40_000, keep=2, flush_rows=100)
    assert recorder.rotations >= 3
    files = sorted(tmp_path.glob("run*.csv"))
    assert [f.name for f in files] == ["run.1.csv", "run.2.csv", "run.csv"]  # older ones dropped
    times = []
    for f in (tmp_path / "run.2.csv", tmp_path / "run.1.csv", path):
        data = np.genfromtxt(f, delimiter=",", names=True, deletechars="")
        assert "arm.front.surface_c" in data.dtype.names
        times.append(np.atleast_1d(data["t_s"]))
    joined = np.concatenate(times)
    assert np.allclose(np.diff(joined), 0.1) and joined[-1] == pytest.approx(300.0)  # the newest rows, in order


@pytest.mark.slow
def test_skinframe_plot_draws_temperatures_drive_and_contacts(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    record(tmp_path / "run.csv", 150.0)
    out = tmp_path / "run.pdf"
    assert main(["plot", str(tmp_path / "run.csv"), "--patch", "arm.*", "-o", str(out)]) == 0
    assert out.read_bytes()[:5] == b"%PDF-" and "1 patch" in capsys.readouterr().out
    assert main(["plot", str(tmp_path / "run.csv")]) == 0
    assert (tmp_path / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["plot", str(tmp_path / "run.csv"), "--patch", "leg.*"]) == 1
    assert "no patch matches 'leg.*' (patches: arm.front)" in capsys.readouterr().err


def test_skinframe_plot_without_matplotlib_says_how_to_get_it(tmp_path, capsys, monkeypatch):
    record(tmp_path / "run.csv", 5.0)
    real_import = builtins.__import__

    def no_matplotlib(name, *args, **kwargs):
        if name.startswith("matplotlib"):
            raise ImportError("No module named 'matplotlib'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    assert main(["plot", str(tmp_path / "run.csv")]) == 1
    assert "plotting needs matplotlib: pip install 'skinframe[plot]'" in capsys.readouterr().err


def test_a_file_that_is_not_telemetry_is_refused_clearly(tmp_path, capsys):
    (tmp_path / "x.csv").write_text("a,b\n1,2\n")
    assert main(["plot", str(tmp_path / "x.csv")]) == 1
    assert "is not a skinframe telemetry file" in capsys.readouterr().err


def test_an_existing_telemetry_file_is_rotated_not_overwritten_unless_forced(tmp_path, capsys):
    layout = tmp_path / "layout.yaml"
    layout.write_text(ONE_PATCH)
    path = tmp_path / "run.csv"
    path.write_text("t_s\n1\n")  # an earlier run's recording
    assert main(["run", str(layout), "--speed", "max", "--duration", "2s", "--quiet", "--record", str(path)]) == 0
    assert (tmp_path / "run.1.csv").read_text() == "t_s\n1\n"
    assert path.read_text().startswith("t_s,arm.peltier_setpoint_c")
    assert main(["run", str(layout), "--speed", "max", "--duration", "2s", "--quiet", "--record", str(path),
                 "--force"]) == 0
    assert (tmp_path / "run.1.csv").read_text() == "t_s\n1\n" and not (tmp_path / "run.2.csv").exists()


def test_a_telemetry_file_whose_last_row_was_cut_reads_without_it(tmp_path, capsys):
    from skinframe.cli.plot import read_telemetry
    from skinframe.errors import SkinframeError
    path = tmp_path / "run.csv"
    record(path, 5.0)
    whole = path.read_text()
    path.write_text(whole[:-40])  # the writer was killed mid-row
    columns = read_telemetry(path)
    assert len(columns["t_s"]) == whole.count("\n") - 2 and "the last row is cut short" in capsys.readouterr().err
    lines = whole.splitlines()
    path.write_text("\n".join(lines[:3] + ["1.0,x"] + lines[3:]) + "\n")  # a bad row before the end is an error
    with pytest.raises(SkinframeError, match=r"run.csv:4: not a telemetry row"):
        read_telemetry(path)


@pytest.mark.realtime
def test_a_daemon_killed_mid_run_leaves_its_last_second_of_telemetry(tmp_path):
    import os
    import signal
    import time

    from skinframe.service.client import Client
    from tests.helpers.daemons import serves, start_daemon
    layout = tmp_path / "layout.yaml"
    layout.write_text(ONE_PATCH)
    path = tmp_path / "run.csv"
    sock = tmp_path / "s.sock"
    host = start_daemon(layout, "--socket", str(sock), "--record", str(path))
    try:
        deadline = time.monotonic() + 60
        while not serves(sock):
            assert time.monotonic() < deadline and host.poll() is None, "the daemon never served"
            time.sleep(0.05)
        time.sleep(2.0)
        run_t = Client(sock).status()["t"]
        os.kill(host.pid, signal.SIGKILL)
    finally:
        if host.poll() is None:
            host.kill()
        host.wait(10)
    rows = np.genfromtxt(path, delimiter=",", names=True, deletechars="", invalid_raise=False)
    recorded = np.atleast_1d(rows["t_s"]) if rows.size else np.zeros(0)
    assert recorded.size and recorded[-1] >= run_t - 1.5, \
        f"the file ends at {recorded[-1] if recorded.size else 'no row'}, the run was at {run_t:.1f} s"
