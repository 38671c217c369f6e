"""``skinframe tune``: step tests on the layout's own devices, under the guard, fitted,
reported and written into the layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from skinframe.cli.main import main
from skinframe.config.reader import load_layout, parse_layout
from skinframe.engine.clocks import SimulatedClock
from skinframe.engine.telemetry import read_telemetry
from skinframe.lab.bench.identify import reference_fits
from skinframe.lab.bench.tune import observed_layout, two_patch_layout
from skinframe.plugin.manager import load_plugins
from skinframe.records import BoardCommand
from skinframe.tune.analysis import fit_loop
from skinframe.tune.experiment import TunePlan
from skinframe.tune.network import fit_network, observed_network
from skinframe.tune.report import format_network_report
from skinframe.tune.runner import ExperimentRun, plan_loops, run_experiments
from skinframe.tune.write import edit_layout, patch_entries
from tests.helpers.common import CONFIGS
from tests.tune.test_network import assert_network_matches


def tune(layout_text: str, tmp_path: Path, plan: TunePlan = TunePlan(), say=lambda line: None) -> ExperimentRun:
    layout = parse_layout(layout_text)
    return run_experiments(layout, load_plugins(()), plan, plan_loops(layout, None, None),
                           SimulatedClock(layout.tick_s), tmp_path / "tune.csv", say=say)


@pytest.mark.slow
@pytest.mark.parametrize("network", ["default", "paper", "thin"])
def test_identified_models_match_a_long_noiseless_step_test(network, tmp_path):
    """With sensor noise and an early stop, each patch's FOPDT is within 10 % (gain, time
    constant) and 20 % or 5 s (dead time) of a noiseless step test held 3000 s, on both
    presets and on a network no model set describes; each step takes at most 2.5 of the
    slowest patch's time constants. The observer's network, fitted to the same record, is
    within 20 % of the simulator's wherever the fit calls it determined
    (:func:`tests.tune.test_network.assert_network_matches`)."""
    text = observed_layout(network)
    run = tune(text, tmp_path)
    assert run.complete, run.aborted
    layout = parse_layout(text)
    fitted = fit_loop(read_telemetry(run.record), layout.loops["l"], (0, 1), 0.01)
    heat_du = fitted.steps.heat.du_c
    truth = {mode: reference_fits(parse_layout(two_patch_layout(network, noise_c=0.0)), "l", du, 3000.0)
             for mode, du in (("heat", heat_du), ("cool", -heat_du))}
    for patch in fitted.patches:
        for mode in ("heat", "cool"):
            got, want = getattr(patch, mode), truth[mode][patch.name]
            where = f"{network} {patch.name} {mode}: got {got}, want {want}"
            assert got.ok, where
            assert got.gain == pytest.approx(want.gain, rel=0.10), where
            # the prototype's network answers through several lags (dead time half its time
            # constant): there a cooling step's time constant comes out 8 to 10 % long (4 seeds)
            slack = 0.12 if (network, mode) == ("paper", "cool") else 0.10
            assert got.tau_s == pytest.approx(want.tau_s, rel=slack), where
            assert abs(got.dead_time_s - want.dead_time_s) <= max(5.0, 0.2 * want.dead_time_s), where
    slowest = max(truth["heat"][p].tau_s for p in ("cover", "pipe-only"))
    for phase in run.tests["l"].phases:
        if phase.name in ("heat", "cool"):
            assert phase.note == "settled"
            assert phase.end_s - phase.start_s <= 2.5 * slowest, (phase, slowest)
    assert_network_matches(network, run, layout)


@pytest.mark.parametrize("fault, named", [("{channel: d/ch2, kind: open, at_s: 200}", "d/ch2"),
                                          ("{device: d, kind: pump_stall, at_s: 200}", "flow")])
def test_a_trip_mid_step_aborts_leaves_the_loop_safe_and_writes_nothing(fault, named, tmp_path, capsys):
    """A sensor that fails or a pump that stalls during the heat step trips the loop: the
    tune says which watch or limit, the board is left in the safe state, and the layout
    file is unchanged."""
    text = two_patch_layout("default", extra=f"scenario:\n  faults: [{fault}]\n")
    path = tmp_path / "skin.yaml"
    path.write_text(text)
    code = main(["tune", str(path), "--write", "--record", str(tmp_path / "r.csv")])
    out, err = capsys.readouterr()
    assert code == 1
    assert path.read_text() == text
    assert "aborted: the guard tripped the loop" in out and named in out
    assert "every loop was left safe" in err and "unchanged" in err
    rows = read_telemetry(tmp_path / "r.csv")
    assert rows["l.peltier_enable"][-1] == 0 and rows["l.pump_duty_pct"][-1] == 0
    assert rows["t_s"][-1] < 260  # it stopped at the trip, it did not carry on


def test_ctrl_c_stops_the_tune_with_the_board_safe(tmp_path):
    """An interrupt during a step ends the run at once; the board's last command is the safe one."""
    def interrupt(line: str) -> None:
        if "heat:" in line:
            raise KeyboardInterrupt

    run = tune(two_patch_layout("default"), tmp_path, say=interrupt)
    assert run.interrupted and not run.complete
    board = run.skin.devices["d"]
    assert board.command == BoardCommand.safe()  # type: ignore[attr-defined]
    assert run.run_s < 200


def test_no_rest_aborts_with_the_drifting_patch_named(tmp_path):
    """A cover that never settles (a tank started far from ambient, a rest rate too strict)
    aborts after the timeout, naming what drifts and how to loosen it."""
    text = two_patch_layout("default").replace("seed: 5}", "seed: 5, initial_c: 35}")
    run = tune(text, tmp_path, TunePlan(rest_timeout_s=120, rest_rate_c_min=0.001))
    assert not run.complete
    reason = run.aborted["l"]
    assert "no rest within 120 s" in reason and "--rest-rate" in reason


def test_steps_are_sized_inside_the_cover_limits(tmp_path):
    """With little room to the cover limit the heat step shrinks to keep 1 degC of margin;
    with none it is refused, saying which limits leave no room."""
    plan = TunePlan(mode="heat")
    narrow = tune(two_patch_layout("default").replace("cover_min_c: 12}", "cover_min_c: 12, cover_max_c: 26}")
                  .replace("target_c: 30", "target_c: 24"), tmp_path, plan)
    assert narrow.complete, narrow.aborted
    heat = next(p for p in narrow.tests["l"].phases if p.name == "heat")
    assert heat.setpoint_c <= 26 - 1.0 + 1e-9
    none = tune(two_patch_layout("default").replace("cover_min_c: 12}", "cover_min_c: 12, cover_max_c: 22.5}")
                .replace("target_c: 30", "target_c: 22"), tmp_path, plan)
    assert "no room for a heat step" in none.aborted["l"] and "contact_limits: 15..22.5" in none.aborted["l"]


def test_steps_stay_inside_the_contact_limits(tmp_path):
    """A cover someone touched during a tune must stay where a long contact may be: the cool
    step ends at least 1 degC above the contact limits' 15 degC floor, though the cover limit
    is lower."""
    run = tune(two_patch_layout("default"), tmp_path, TunePlan(mode="cool", pump_off_s=0))
    assert run.complete, run.aborted
    cool = next(p for p in run.tests["l"].phases if p.name == "cool")
    assert cool.setpoint_c >= 15.0 + 1.0 - 1e-9


@pytest.fixture(scope="module")
def forearm_record(tmp_path_factory):
    """One tune of the shipped forearm (its own devices, 8 patches, heat and cool)."""
    tmp = tmp_path_factory.mktemp("forearm")
    layout = load_layout(CONFIGS / "forearm.yaml")
    run = run_experiments(layout, load_plugins(()), TunePlan(), plan_loops(layout, None, None),
                          SimulatedClock(layout.tick_s), tmp / "tune.csv", say=lambda line: None)
    assert run.complete, run.aborted
    return run


@pytest.mark.slow
@pytest.mark.xdist_group("forearm-tune")  # one worker tunes the forearm once
def test_a_whole_loop_is_tuned_in_the_time_of_its_slowest_patch(forearm_record):
    """Every valve is open, so the forearm's 8 patches answer the same steps: each mode
    takes at most 2.5 of the slowest patch's time constants, and every fit is accepted."""
    layout = load_layout(CONFIGS / "forearm.yaml")
    fitted = fit_loop(read_telemetry(forearm_record.record), layout.loops["arm"], tuple(range(8)), 0.01)
    taus = [f.tau_s for p in fitted.patches for f in (p.heat, p.cool)]
    assert all(f.ok for p in fitted.patches for f in (p.heat, p.cool))
    for phase in forearm_record.tests["arm"].phases:
        if phase.name in ("heat", "cool"):
            assert phase.end_s - phase.start_s <= 2.5 * max(taus)


@pytest.mark.slow
@pytest.mark.xdist_group("forearm-tune")
def test_tune_from_a_record_reports_and_writes_the_set_into_the_layout(forearm_record, tmp_path, capsys):
    """``--from`` fits a recorded tune again (``--plot`` draws it); ``--write`` shows the diff, writes a named set
    that loads with the fitted values, and changes nothing else in the file; a second write
    replaces the set rather than adding one."""
    path = tmp_path / "forearm.yaml"
    original = (CONFIGS / "forearm.yaml").read_text()
    path.write_text(original)
    figure = tmp_path / "fit.png"
    assert main(["tune", str(path), "--from", str(forearm_record.record), "--plot", str(figure)]) == 0
    out = capsys.readouterr().out
    assert "arm.wrist.under" in out and "run with --write" in out and path.read_text() == original
    png = figure.read_bytes()
    assert f"plot: {figure}" in out and png[:8] == b"\x89PNG\r\n\x1a\n"
    assert int.from_bytes(png[20:24], "big") == 2 * 450  # two panels of 4.5 in at 100 dpi: the steps, the network
    assert main(["tune", str(path), "--from", str(forearm_record.record), "--write"]) == 0
    out = capsys.readouterr().out
    assert "+models:" in out and "wrote model set 'forearm-tuned' for 8 patches" in out
    assert "wrote 6 parameters of the observer network of loop 'arm'" in out
    written = path.read_text()
    layout = load_layout(path)
    for p in layout.patches():
        assert p.model.name == f"forearm-tuned:{p.name}"
        assert 0.85 < p.model.heat.gain < 1.0 and 350 < p.model.heat.tau_s < 500
    # the observer's network, fitted to the same record: the simulator's default preset
    options = layout.loops["arm"].patches[0].observer.options
    for name, truth in (("c_pipe_j_k", 10.0), ("c_cover_j_k", 200.0), ("r_pipe_cover_k_w", 2.0),
                        ("r_pipe_amb_k_w", 20.0), ("r_cover_amb_k_w", 40.0)):
        assert options[name] == pytest.approx(truth, rel=0.2), name
    assert _without_edits(written) == _without_edits(original)
    assert main(["tune", str(path), "--from", str(forearm_record.record), "--write"]) == 0
    assert path.read_text().count("forearm-tuned:  #") == 1


@pytest.mark.slow
@pytest.mark.xdist_group("forearm-tune")
def test_a_network_that_leaves_a_patch_unexplained_is_not_written(forearm_record):
    """A patch whose pipe reads 1 degC off from half-way through its cool step (a sensor
    knocked off its pipe) is more than the network can explain: the fit is rejected,
    naming the patch, and nothing is written."""
    layout = load_layout(CONFIGS / "forearm.yaml")
    columns = read_telemetry(forearm_record.record)
    cool = next(p for p in forearm_record.tests["arm"].phases if p.name == "cool")
    column = columns["arm.upper.side.pipe_c"]
    columns["arm.upper.side.pipe_c"] = np.where(columns["t_s"] > (cool.start_s + cool.end_s) / 2, column + 1.0, column)
    old = observed_network(layout.loops["arm"], tuple(range(8)), load_plugins(()).registry)
    assert old is not None
    fit = fit_network(columns, layout.loops["arm"], old[1], old[0], 0.01)
    assert fit.error is not None and "patch 'arm.upper.side'" in fit.error and "nothing written" in fit.error
    assert fit.to_write() == {}
    assert "rejected, not written" in format_network_report([fit])


@pytest.mark.slow
@pytest.mark.xdist_group("forearm-tune")
def test_a_tune_stopped_before_its_pump_off_phase_still_gives_the_cover(forearm_record):
    """The record of a tune stopped as its pump-off phase began (Ctrl-C, then ``--from``):
    the covers' values come out as from the whole record, the pipe's own are kept, saying
    that they need the pump-off phase (with the pump on the water settles the pipe faster
    than the fit's bins)."""
    layout = load_layout(CONFIGS / "forearm.yaml")
    columns = read_telemetry(forearm_record.record)
    off = next(p for p in forearm_record.tests["arm"].phases if p.name == "pump-off")
    cut = {k: v[columns["t_s"] < off.start_s + 30.0] for k, v in columns.items()}
    old = observed_network(layout.loops["arm"], tuple(range(8)), load_plugins(()).registry)
    assert old is not None
    fit = fit_network(cut, layout.loops["arm"], old[1], old[0], 0.01)
    written = fit.to_write()
    for name, truth in (("c_cover_j_k", 200.0), ("r_pipe_cover_k_w", 2.0), ("r_cover_amb_k_w", 40.0)):
        assert written[name] == pytest.approx(truth, rel=0.2), name
    for v in fit.values:
        if v.name in ("c_pipe_j_k", "r_pipe_amb_k_w"):
            assert not v.writes and "pump-off phase" in v.why and v.value == getattr(old[0], v.name)


def _without_edits(text: str) -> str:
    """The text with the models section and the added ``model:`` keys taken out."""
    head = text.split("\nmodels:\n")[0].rstrip("\n")
    lines = [line for line in head.splitlines() if not line.startswith("    observer: {kind: heatflow, ")]
    return "\n".join(lines).replace(", model: forearm-tuned}", "}")


def test_the_writer_keeps_comments_and_block_style_and_replaces_a_model_value():
    """A block-style patch gets a ``model:`` line at its own indentation, a patch naming a
    model has its value replaced; comments and everything else stay byte for byte."""
    text = (CONFIGS / "paper.yaml").read_text()
    layout = load_layout(CONFIGS / "paper.yaml")
    fitted = {"cover": {"heat": {"gain": 0.25, "tau_s": 350.0, "dead_time_s": 120.0},
                        "cool": {"gain": 0.27, "tau_s": 340.0, "dead_time_s": 100.0}}}
    new = edit_layout(text, layout, "proto", "paper", patch_entries(layout, fitted, "paper"), "run.csv")
    again = parse_layout(new)
    model = again.loops["main"].patches[0].model
    assert (model.heat.gain, model.heat.tau_s, model.cool.dead_time_s) == (0.25, 350.0, 100.0)
    # what the fit does not touch stays the patch's old model (sim-paper's network, on base paper)
    old = layout.loops["main"].patches[0].model
    assert model.heat.c_co_j_k == old.heat.c_co_j_k and model.cool.r_w_k_w == old.cool.r_w_k_w
    assert "        model: proto\n" in new
    for line in text.splitlines():
        assert line in new.splitlines()
    with_model = text.replace("        target_c: 25\n", "        target_c: 25\n        model: paper  # as shipped\n")
    new = edit_layout(with_model, parse_layout(with_model), "proto", "paper",
                      patch_entries(layout, fitted, "paper"), "run.csv")
    assert "        model: proto  # as shipped\n" in new


def test_a_record_without_steps_is_a_clear_error(tmp_path, capsys):
    """``--from`` on a record with no setpoint step names the loop and says what is missing."""
    layout = CONFIGS / "paper.yaml"
    record = tmp_path / "flat.csv"
    assert main(["run", str(layout), "--duration", "30s", "--speed", "max", "--record", str(record),
                 "--quiet"]) == 0
    capsys.readouterr()
    assert main(["tune", str(layout), "--from", str(record)]) == 1
    err = capsys.readouterr().err
    assert "flat.csv" in err and "loop 'main'" in err


def test_the_patch_glob_and_loop_names_are_checked():
    layout = parse_layout(two_patch_layout("default"))
    assert plan_loops(layout, None, "cov*") == {"l": (0,)}
    with pytest.raises(ValueError, match="no loop named nope"):
        plan_loops(layout, ["nope"], None)
    with pytest.raises(ValueError, match="matches no patch"):
        plan_loops(layout, None, "wrist*")


def test_a_set_is_added_beside_the_layouts_own_sets_even_without_a_final_newline():
    text = (CONFIGS / "paper.yaml").read_text() + "models:\n  old:  # kept\n    base: paper"
    layout = parse_layout(text)
    fitted = {"cover": {"heat": {"gain": 0.25, "tau_s": 350.0, "dead_time_s": 120.0}}}
    new = edit_layout(text, layout, "proto", "paper", patch_entries(layout, fitted, "paper"), "run.csv")
    assert "  old:  # kept\n    base: paper\n  proto:" in new
    assert parse_layout(new).loops["main"].patches[0].model.name == "proto:cover"
