"""``skinframe bench tune``: what ``skinframe tune`` identifies, how long it takes, and
how the controller tracks with what it identified.

- Identification on the simulator's two presets and on two networks no model set
  describes (a thin fast cover on a small tank, a slow thick one), with 0.01 degC noise,
  against a noiseless step test held 3000 s (:func:`~.identify.reference_fits`).
- The shipped forearm (8 patches): time per mode, in its slowest patch's time constants.
- Closed loop on the networks no set describes: ``mpc`` with the tuned models against
  ``mpc`` with the reference models (IAE, overshoot, steady error over target steps).
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path
from textwrap import dedent
from typing import Mapping

import numpy as np

from skinframe.config.reader import load_layout, parse_layout
from skinframe.engine.clocks import SimulatedClock
from skinframe.engine.telemetry import read_telemetry
from skinframe.lab.examples import CONFIGS
from skinframe.plugin.manager import load_plugins
from skinframe.spec import Layout, frozen_map
from skinframe.thermal import LumpedNetwork
from skinframe.tune.analysis import LoopFit, fit_loop
from skinframe.tune.experiment import TunePlan
from skinframe.tune.fopdt import FOPDTFit
from skinframe.tune.network import NetworkFit, fit_network, observed_network
from skinframe.tune.runner import ExperimentRun, plan_loops, run_experiments
from skinframe_plugins.heatflow.observer import HeatFlowObserver

from .detect import evaluate, forearm, recorded
from .identify import reference_fits
from .mpc import tracking
from .replay import without_surface
from .scoring import generate
from .sim import machine

NETWORKS = {
    "default": ("preset: default", "default", "{min_c: 10, max_c: 40}"),
    "paper": ("preset: paper", "sim-paper", "{min_c: 0, max_c: 55}"),
    "thin": ("preset: default, c_cover_j_k: 60, r_pipe_cover_k_w: 1.2, c_tank_j_k: 700", "default",
             "{min_c: 10, max_c: 40}"),
    "thick": ("preset: default, c_cover_j_k: 500, r_pipe_cover_k_w: 3.0, r_cover_amb_k_w: 25", "default",
              "{min_c: 10, max_c: 40}"),
}
"""The simulated networks: device options, the model set a user would start from, Peltier range."""
PATCHES = ("cover", "pipe-only")
Models = Mapping[str, Mapping[str, FOPDTFit]]
"""Per patch, per mode (heat, cool), a model."""


def two_patch_layout(network: str, noise_c: float = 0.01, seed: int = 5, extra: str = "",
                     models: Models | None = None, controller: str = "{kind: bangbang}",
                     observer: str = "none") -> str:
    """A loop of a surface-sensed patch and a pipe-only one, on one of :data:`NETWORKS`
    (ticking every 0.5 s: the fits see 1 s means, and the runs take a fifth of the time);
    ``models`` gives the patches' FOPDTs instead of the start set."""
    device, model, peltier = NETWORKS[network]

    def own(patch: str) -> str:
        if models is None:
            return ""
        m = models[patch]
        modes = ", ".join(f"{mode}: {{gain: {f.gain:.5g}, tau_s: {f.tau_s:.5g}, dead_time_s: {f.dead_time_s:.5g}}}"
                          for mode, f in m.items())
        return f", model: {{base: {model.removeprefix('sim-')}, {modes}}}"
    return dedent(f"""\
        skin: tune-test
        tick_s: 0.5
        devices:
          d: {{kind: sim, {device}, noise_c: {noise_c}, seed: {seed}, watchdog_s: 2}}
        loops:
          l:
            actuator: d
            peltier: {peltier}
            pump: {{flow_ml_min: 600}}
            controller: {controller}
            sensors: {{tank: d/ch0}}
            observer: {observer}
            model: {model}
            branches:
              - {{valve: 0, patches: [{{name: cover, sensors: {{pipe: d/ch1, surface: d/ch2}}, target_c: 30{own("cover")}}}]}}
              - {{valve: 1, patches: [{{name: pipe-only, sensors: {{pipe: d/ch3}}, target_c: 30{own("pipe-only")}}}]}}
        safety: {{cover_min_c: 12}}
        """) + extra


def tune_layout(layout: Layout, record: Path, plan: TunePlan = TunePlan()) -> tuple[ExperimentRun, list[LoopFit]]:
    """Run ``skinframe tune``'s experiments and fits on ``layout`` (simulated clock)."""
    chosen = plan_loops(layout, None, None)
    run = run_experiments(layout, load_plugins(()), plan, chosen, SimulatedClock(layout.tick_s), record,
                          say=lambda line: None)
    if not run.complete:
        raise RuntimeError(f"tune of {layout.skin} did not finish: {run.aborted or 'interrupted'}")
    columns = read_telemetry(record)
    return run, [fit_loop(columns, layout.loops[n], idx, plan.noise_c) for n, idx in chosen.items()]


def true_network(network: str) -> LumpedNetwork:
    """The simulated plant of :data:`NETWORKS`' ``network`` as an observer's network."""
    given = dict(item.split(": ") for item in NETWORKS[network][0].split(", "))
    preset = given.pop("preset")
    return HeatFlowObserver.assumed_network({"params": preset, **{k: float(v) for k, v in given.items()}})


def observed_layout(network: str, seed: int = 5) -> str:
    """:func:`two_patch_layout` with a ``heatflow`` observer told the preset a user would
    start from (the prototype's for ``paper``, else the default)."""
    return two_patch_layout(network, seed=seed,
                            observer=f"{{kind: heatflow, params: {'paper' if network == 'paper' else 'default'}}}")


def identify(network: str, seed: int, tmp: Path) -> tuple[LoopFit, Models, dict[str, float], NetworkFit]:
    """Tune the two-patch loop on ``network``; its fits, the reference models, each phase's
    length and the observer's network fitted."""
    layout = parse_layout(observed_layout(network, seed))
    record = tmp / f"{network}.csv"
    run, (fitted,) = tune_layout(layout, record)
    found = observed_network(layout.loops["l"], (0, 1), load_plugins(()).registry)
    assert found is not None
    network_fit = fit_network(read_telemetry(record), layout.loops["l"], found[1], found[0], 0.01)
    du = fitted.steps.heat.du_c if fitted.steps.heat else 5.0
    noiseless = parse_layout(two_patch_layout(network, noise_c=0.0, seed=seed))
    ref = {mode: reference_fits(noiseless, "l", sign * du, 3000.0) for mode, sign in (("heat", 1), ("cool", -1))}
    truth = {p: {mode: ref[mode][p] for mode in ("heat", "cool")} for p in PATCHES}
    phases = {ph.name: (ph.end_s or 0.0) - ph.start_s for ph in run.tests["l"].phases}
    return fitted, truth, phases, network_fit


def closed_loop(network: str, models: Models, duration_s: float) -> dict[str, tuple[float, float, float]]:
    """``mpc`` on ``network`` with ``models``, targets 30 then 27 degC at the half: per patch
    IAE (degC s), overshoot and steady error (degC)."""
    from .mpc import run_tracking
    half = duration_s / 2
    extra = f"scenario:\n  targets: [{{at_s: {half:g}, patch: cover, target_c: 27}}, " \
            f"{{at_s: {half:g}, patch: pipe-only, target_c: 27}}]\n"
    layout = parse_layout(two_patch_layout(network, models=models, extra=extra, controller="{kind: mpc}"))
    rows, _ = run_tracking(layout, duration_s)
    out = {}
    for p in PATCHES:
        tr = tracking(rows["t"], rows[p], rows[p + ".target"])
        out[p] = (tr.iae_c_s, tr.overshoot_c, tr.steady_error_c)
    return out


def _fits_of(fitted: LoopFit) -> dict[str, dict[str, FOPDTFit]]:
    return {p.name: {m: f for m in ("heat", "cool") if (f := getattr(p, m)) is not None} for p in fitted.patches}


def run(quick: bool = False) -> int:
    """Print the benchmark."""
    print(f"machine: {machine()}")
    networks = ("default", "thin") if quick else tuple(NETWORKS)
    tuned: dict[str, dict[str, dict[str, FOPDTFit]]] = {}
    truths: dict[str, Models] = {}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        print("identification, 0.01 degC noise, against a noiseless step test held 3000 s "
              "(tuned / reference, error):")
        for net in networks:
            started = time.perf_counter()
            fitted, truth, phases, network_fit = identify(net, 5, tmp)
            tuned[net], truths[net] = _fits_of(fitted), truth
            slowest = max(f.tau_s for m in truth.values() for f in m.values())
            print(f"  {net}: heat {phases.get('heat', 0):.0f} s, cool {phases.get('cool', 0):.0f} s "
                  f"({phases.get('heat', 0) / slowest:.1f} and {phases.get('cool', 0) / slowest:.1f} of the slowest "
                  f"time constant, {slowest:.0f} s); {time.perf_counter() - started:.1f} s wall with the reference")
            for patch, modes in tuned[net].items():
                for mode, f in modes.items():
                    r = truth[patch][mode]
                    print(f"    {patch:<9} {mode}: gain {f.gain:.3f} / {r.gain:.3f} ({f.gain / r.gain - 1:+.1%}), "
                          f"tau {f.tau_s:.0f} / {r.tau_s:.0f} s ({f.tau_s / r.tau_s - 1:+.1%}), "
                          f"dead time {f.dead_time_s:.1f} / {r.dead_time_s:.1f} s "
                          f"({f.dead_time_s - r.dead_time_s:+.1f} s){'' if f.ok else ' REJECTED'}")
            real = true_network(net)
            print("    observer network, fitted / simulated: " + ", ".join(
                f"{v.name} {v.value:.4g} / {getattr(real, v.name):.4g} ("
                + (f"{v.value / getattr(real, v.name) - 1:+.1%}" if v.determined else
                   "written, not determined alone" if v.writes else "kept, undetermined") + ")"
                for v in network_fit.values if not v.name.startswith("tube_")))
        forearm = load_layout(CONFIGS / "forearm.yaml")
        started = time.perf_counter()
        run_, (fits,) = tune_layout(forearm, tmp / "forearm.csv")
        taus = [f.tau_s for p in fits.patches for f in (p.heat, p.cool) if f is not None]
        lengths = {ph.name: (ph.end_s or 0.0) - ph.start_s for ph in run_.tests["arm"].phases}
        print(f"forearm.yaml (8 patches, default preset): rest {lengths['rest']:.0f} s, heat {lengths['heat']:.0f} s, "
              f"cool {lengths['cool']:.0f} s = {lengths['heat'] / max(taus):.1f} and {lengths['cool'] / max(taus):.1f} "
              f"of its slowest time constant ({max(taus):.0f} s); {time.perf_counter() - started:.1f} s wall")
    duration = 2400.0 if quick else 3600.0
    print(f"closed loop, mpc, targets 30 then 27 degC ({duration:.0f} s): tuned models / reference models")
    for net in [n for n in networks if n in ("thin", "thick")]:
        with_tuned = closed_loop(net, tuned[net], duration)
        with_truth = closed_loop(net, truths[net], duration)
        for p in PATCHES:
            (a, b, c), (x, y, z) = with_tuned[p], with_truth[p]
            print(f"  {net} {p:<9}: IAE {a:.0f} / {x:.0f} degC s ({a / x - 1:+.1%}), overshoot {b:.2f} / {y:.2f}, "
                  f"steady error {c:.3f} / {z:.3f} degC")
    observer_with_tuned_network(quick)
    return 0


PLANT = {"c_cover_j_k": 500.0, "r_pipe_cover_k_w": 3.0, "r_cover_amb_k_w": 25.0}
"""The forearm's plant for the observer figures: the thick cover, which no preset describes."""


def observer_with_tuned_network(quick: bool) -> None:
    """``heatflow`` on the forearm whose cover is :data:`PLANT`, told the default network,
    the network ``skinframe tune`` fitted, and the true one: detection delay, recall,
    false alarms and energy on generated touches and a no-contact run (surface sensors and
    pipe only)."""
    raw = forearm("default")
    board = next(iter(raw.devices.values()))
    layout = dataclasses.replace(raw, devices={board.name: dataclasses.replace(
        board, options=frozen_map({**board.options, **PLANT, "seed": 21}))})
    loop = next(iter(layout.loops.values()))
    with tempfile.TemporaryDirectory() as d:
        started = time.perf_counter()
        record = Path(d) / "forearm-thick.csv"
        tune_layout(layout, record)
        plugins = load_plugins(())
        old, watched = observed_network(loop, tuple(range(len(loop.patches))), plugins.registry) or (None, ())
        assert old is not None
        fit = fit_network(read_telemetry(record), loop, watched, old, 0.01)
    tuned = fit.to_write()
    plant = ", ".join(f"{k} {v:g}" for k, v in PLANT.items())
    print(f"heatflow on the forearm with a cover no preset describes ({plant}), tuned in "
          f"{time.perf_counter() - started:.0f} s wall:")
    print("  network fitted / true: " + ", ".join(f"{k} {tuned.get(k, getattr(old, k)):.4g} / "
                                                  f"{PLANT.get(k, getattr(old, k)):.4g}" for k in
                                                  ("c_pipe_j_k", "c_cover_j_k", "r_pipe_cover_k_w", "r_pipe_amb_k_w",
                                                   "r_cover_amb_k_w")))
    duration = 1200.0 if quick else 3600.0
    contact = recorded(layout, generate(loop, 31, duration), duration)
    quiet = recorded(layout, generate(loop, 32, duration, touches=False), duration)
    true = {**PLANT, "r_pipe_cover_cool_k_w": PLANT["r_pipe_cover_k_w"]}
    print(f"  {len(contact.scenario.touches)} touches in {duration / 60:.0f} min, and {duration / 60:.0f} min without "
          "contact; told the default network / the tuned one / the true one:")
    for sensors, patches in (("surface sensors", loop.patches), ("pipe sensor only", without_surface(loop))):
        scores = [evaluate(plugins.registry, "heatflow", {"params": "default", **extra}, patches, contact, quiet)
                  for extra in ({}, tuned, true)]
        cells = {
            "grasp delay (s)": [c.median_delay("grasp") for c, _, _ in scores],
            "touch delay (s)": [c.median_delay("touch") for c, _, _ in scores],
            "recall": [float(np.mean(c.detected)) if c.detected else float("nan") for c, _, _ in scores],
            "false alarms per patch-hour": [(c.false_alarms + q.false_alarms) / (c.hours + q.hours) / q.patches
                                            for c, q, _ in scores],
            "energy / true": [float(np.median(c.energy_ratio)) if c.energy_ratio else float("nan")
                              for c, _, _ in scores],
        }
        print(f"    {sensors}:")
        for what, (told, with_tuned, with_true) in cells.items():
            rel = f" (tuned {with_tuned / with_true - 1:+.0%} of true)" if with_true else ""
            print(f"      {what:<28} {told:7.2f} / {with_tuned:7.2f} / {with_true:7.2f}{rel}")
        # how much the figures move for an error smaller than any tune's: the true network, c_pipe 0.3 % off
        nudged = [evaluate(plugins.registry, "heatflow", {"params": "default", **true, "c_pipe_j_k": c},
                           patches, contact, quiet) for c in (0.997 * old.c_pipe_j_k, 1.003 * old.c_pipe_j_k)]
        print("      the true network with c_pipe_j_k -0.3 % / +0.3 %: false alarms per patch-hour " + " / ".join(
            f"{(c.false_alarms + q.false_alarms) / (c.hours + q.hours) / q.patches:.2f}" for c, q, _ in nudged)
            + ", grasp delay " + " / ".join(f"{c.median_delay('grasp'):.2f}" for c, _, _ in nudged) + " s")

