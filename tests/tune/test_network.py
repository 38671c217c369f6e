"""``skinframe tune``'s grey-box fit of the observer's network: what the record determines is
right, what it does not is said and kept, and ``--write`` sets it in the layout's text."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from skinframe.config.reader import parse_layout
from skinframe.engine.telemetry import read_telemetry
from skinframe.lab.bench.tune import true_network, two_patch_layout
from skinframe.plugin.manager import load_plugins
from skinframe.spec import Layout
from skinframe.thermal import LumpedNetwork
from skinframe.tune.network import NetworkFit, fit_network, observed_network
from skinframe.tune.runner import ExperimentRun
from skinframe.tune.write import edit_layout

MAIN = ("c_pipe_j_k", "c_cover_j_k", "r_pipe_cover_k_w", "r_pipe_amb_k_w", "r_cover_amb_k_w")


def fitted(run: ExperimentRun, layout: Layout, tuned: tuple[int, ...] = (0, 1)) -> tuple[NetworkFit, LumpedNetwork]:
    loop = next(iter(layout.loops.values()))
    found = observed_network(loop, tuned, load_plugins(()).registry)
    assert found is not None
    return fit_network(read_telemetry(run.record), loop, found[1], found[0], 0.01), found[0]


def assert_network_matches(network: str, run: ExperimentRun, layout: Layout) -> None:
    """Called by the identification test on its tune of :data:`NETWORKS`' ``network``:
    every determined value within 20 % of the truth. On the advective networks (told the
    default preset, which is the truth only for ``default``) every main value is determined;
    on the prototype's, whose cover holds 0.4 J/K, the cover's split of its time constant
    is not, and is reported and kept; its loss to ambient (none) is not measurable."""
    fit, old = fitted(run, layout)
    truth = true_network(network)
    assert fit.error is None
    by_name = {v.name: v for v in fit.values}
    for v in fit.values:
        if v.determined and v.name not in ("tube_c_j_k", "tube_r_amb_k_w"):  # the tube: see below
            assert v.value == pytest.approx(getattr(truth, v.name), rel=0.2), (network, v)
        if not v.writes:
            assert v.why and v.name not in fit.to_write()
    if network == "paper":
        assert {n for n in MAIN if by_name[n].determined} == {"c_pipe_j_k", "r_pipe_amb_k_w"}
        # the cover's capacity kept, its resistance to the pipe follows from the time constant
        assert not by_name["c_cover_j_k"].writes and by_name["c_cover_j_k"].value == old.c_cover_j_k
        assert by_name["r_pipe_cover_k_w"].writes and "c_cover_j_k kept" in by_name["r_pipe_cover_k_w"].why
        assert by_name["r_pipe_cover_k_w"].value == pytest.approx(truth.r_pipe_cover_k_w, rel=0.2)
        assert math.isinf(by_name["r_cover_amb_k_w"].value) and not by_name["r_cover_amb_k_w"].writes
        assert any("r_w_k_w kept at 6" in n for n in fit.notes)
        assert any(n.startswith("c_cover_j_k x r_pipe_cover_k_w = 48") for n in fit.notes), fit.notes
    else:
        assert all(by_name[n].determined for n in MAIN), fit.values
        # the simulator's tube is eight mixed segments, the observer's a pure delay of under a
        # second here: the fit tells it, but does not write it
        assert not by_name["tube_c_j_k"].writes and "tube's volume" in by_name["tube_c_j_k"].why
    for name, (pipe, surface) in fit.residual_c.items():  # the fitted network explains the record
        assert pipe < 0.03 and (np.isnan(surface) or surface < 0.015), (name, pipe, surface)


@pytest.mark.slow
def test_a_pipe_only_loop_says_what_its_record_does_not_determine(tmp_path):
    """Two pipe-only patches on the thin cover, told the default network (a cover of 200 J/K,
    2 K/W to the pipe, against 60 and 1.2): the cover's capacity and resistance come out
    within 20 %; what the pipe alone does not tell apart is reported undetermined with its
    reason, and the network written leaves less unexplained than the one told."""
    from tests.tune.test_tune import tune
    text = re.sub(r", surface: d/ch\d", "", two_patch_layout("thin", observer="{kind: heatflow}"))
    run = tune(text, tmp_path)
    assert run.complete, run.aborted
    fit, old = fitted(run, parse_layout(text))
    truth = true_network("thin")
    by_name = {v.name: v for v in fit.values}
    for name in ("c_cover_j_k", "r_pipe_cover_k_w"):
        assert by_name[name].writes and fit.to_write()[name] == pytest.approx(getattr(truth, name), rel=0.2)
    unsure = [v for v in fit.values if not v.determined]
    assert unsure and all(v.why for v in unsure)
    kept = [v for v in fit.values if not v.writes]
    assert kept and not {v.name for v in kept} & set(fit.to_write())
    assert all(v.value == getattr(old, v.name) for v in kept if not v.name.startswith("tube_"))
    for name, (pipe, _) in fit.residual_c.items():
        assert pipe < 0.5 * fit.old_residual_c[name][0], (name, pipe, fit.old_residual_c[name])


def test_a_record_with_a_valve_closed_while_pumping_is_refused_with_the_reason(tmp_path):
    """The fit assumes what ``skinframe tune`` runs: every valve open while the pump runs
    (before the rest the fit starts from, anything goes)."""
    layout = parse_layout(two_patch_layout("default", observer="{kind: heatflow}"))
    loop = layout.loops["l"]
    t = np.arange(0.0, 400.0, 0.5)
    rec = {"t_s": t, "l.peltier_setpoint_c": np.where(t < 60, 22.0, 27.0), "l.pump_duty_pct": np.full_like(t, 60.0),
           "l.valve_mask": np.where(t < 10, 2.0, np.where(t < 200, 3.0, 1.0)), "l.peltier_c": np.full_like(t, 25.0),
           "l.tank_c": np.full_like(t, 22.0), "cover.pipe_c": np.full_like(t, 22.0),
           "cover.surface_c": np.full_like(t, 22.0), "pipe-only.pipe_c": np.full_like(t, 22.0)}
    old = observed_network(loop, (0, 1), load_plugins(()).registry)
    assert old is not None
    fit = fit_network(rec, loop, (0, 1), old[0], 0.01)
    assert fit.error is not None and "valve was closed while the pump ran" in fit.error
    assert fit.to_write() == {}


OBSERVER_FORMS = {
    "absent": "",
    "flow": "    observer: {kind: heatflow, noise_c: 0.02, c_cover_j_k: 150}  # told by hand\n",
    "block": "    observer:\n      kind: heatflow   # the default\n      c_cover_j_k: 150\n",
}


@pytest.mark.parametrize("form", list(OBSERVER_FORMS))
def test_the_network_is_written_into_the_observer_section_whatever_its_form(form):
    """Values are replaced where the observer section has them and added where not, in its
    own style; every other line of the layout, comments included, stays as it was."""
    base = two_patch_layout("default").replace("    observer: none\n", OBSERVER_FORMS[form])
    text = "# a hand-written layout\n" + base
    values = {"c_cover_j_k": 480.25, "r_cover_amb_k_w": 26.5}
    new = edit_layout(text, parse_layout(text), "unused", "default", {}, "run.csv", {"l": values})
    options = parse_layout(new).loops["l"].patches[0].observer.options
    assert options["c_cover_j_k"] == 480.2 and options["r_cover_amb_k_w"] == 26.5
    if form == "flow":
        assert options["noise_c"] == 0.02 and "# told by hand" in new
    old_lines, new_lines = text.splitlines(), new.splitlines()
    changed = [line for line in old_lines if line not in new_lines]
    assert all("observer" in line or "c_cover_j_k: 150" in line for line in changed), changed
    assert "models:" not in new


def test_a_loop_whose_patch_names_its_own_observer_is_not_written_over():
    """The fitted network is the loop observer's; a patch with an observer of its own would
    not get it, so the write refuses, naming the patch, rather than write half of it."""
    from skinframe.errors import LayoutEditError
    own = "target_c: 30, observer: {kind: heatflow, noise_c: 0.02}}]}\n      - {valve: 1"
    text = two_patch_layout("default", observer="{kind: heatflow}").replace(
        "target_c: 30}]}\n      - {valve: 1", own)
    with pytest.raises(LayoutEditError, match="patch 'cover' of loop 'l' names its own observer"):
        edit_layout(text, parse_layout(text), "unused", "default", {}, "run.csv", {"l": {"c_cover_j_k": 400.0}})
