"""``skinframe tune``: identify a cover's models on its own devices, report them, and
write them into the layout."""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from skinframe.config.reader import load_layout, parse_layout
from skinframe.engine.telemetry import read_telemetry
from skinframe.errors import ConfigError, SkinframeError
from skinframe.plugin.manager import Plugins, load_plugins
from skinframe.spec import Layout
from skinframe.thermal import MODEL_SETS
from skinframe.tune.analysis import LoopFit, fit_loop, resample
from skinframe.tune.experiment import TunePlan
from skinframe.tune.network import NetworkFit, fit_network, observed_network
from skinframe.tune.report import format_network_report, format_report
from skinframe.tune.runner import ExperimentRun, plan_loops, run_experiments
from skinframe.tune.write import LayoutEditError, edit_layout, patch_entries, replace_file, unified_diff

from .main import EXIT_FAILURE, EXIT_OK
from .plot import pyplot
from .run import _cli_issue, _clock_for, _emulated

Fitted = dict[str, dict[str, dict[str, float]]]
"""Per patch, per mode, the fitted parameters (gain, tau_s, dead_time_s)."""


def run_tune(args: argparse.Namespace) -> int:
    path = Path(args.layout)
    layout = load_layout(path)
    plugins = load_plugins(layout.plugins)
    try:
        chosen = plan_loops(layout, args.loop, args.patch)
        plan = TunePlan(args.mode, args.step_fraction, args.rest_rate, rest_timeout_s=args.rest_timeout,
                        max_step_s=args.max_step, noise_c=args.noise, pump_off_s=args.pump_off)
    except ValueError as exc:
        raise ConfigError([_cli_issue(str(exc))]) from None
    tests = None
    if args.from_record:
        record = Path(args.from_record)
        print(f"fitting {record} (no experiment run)")
    else:
        record = Path(args.record or f"tune-{layout.skin}-{datetime.now().strftime('%Y%m%d-%H%M%S')}.csv")
        run = _experiment(layout, plugins, plan, chosen, record, args)
        tests = run.tests
        print(f"raw data: {record} (fit it again with: skinframe tune {args.layout} --from {record})")
        if not run.complete:
            why = "interrupted" if run.interrupted else "aborted"
            print(f"tune {why}: every loop was left safe (Peltier off, pump off, valves closed); "
                  f"{args.layout} is unchanged", file=sys.stderr)
            return EXIT_FAILURE
    columns = read_telemetry(record)
    fits: list[LoopFit] = []
    for name, idx in chosen.items():
        try:
            fits.append(fit_loop(columns, layout.loops[name], idx, plan.noise_c))
        except ValueError as exc:
            raise SkinframeError(f"{record}: {exc}") from None
    print(format_report(fits, tests))
    networks = network_fits(columns, layout, plugins, chosen, plan.noise_c)
    if networks:
        print(format_network_report(networks))
    if args.plot:
        plot_fits(columns, fits, args.plot, networks)
        print(f"plot: {args.plot}")
    accepted = _accepted(fits, args.mode)
    observers = {nf.loop: values for nf in networks if not nf.error and (values := nf.to_write())}
    if not accepted and not observers:
        print("no fit was accepted: nothing to write", file=sys.stderr)
        return EXIT_FAILURE
    if not args.write:
        print(f"{len(accepted)} patch{'es' if len(accepted) != 1 else ''} identified, observer networks of "
              f"{len(observers)} loop{'s' if len(observers) != 1 else ''}; run with --write to write them into "
              f"{args.layout}")
        return EXIT_OK
    return _write(path, layout, accepted, args.set_name or f"{layout.skin}-tuned", str(record), observers)


def network_fits(columns: dict[str, np.ndarray], layout: Layout, plugins: Plugins, chosen: dict[str, tuple[int, ...]],
                 noise_c: float) -> list[NetworkFit]:
    """Per tuned loop whose observer assumes a lumped network (its kind says which, from
    its options), that network fitted to the record, over the tuned patches it observes."""
    out = []
    for name, idx in chosen.items():
        found = observed_network(layout.loops[name], idx, plugins.registry)
        if found is not None:
            out.append(fit_network(columns, layout.loops[name], found[1], found[0], noise_c))
    return out


def _experiment(layout: Layout, plugins: Plugins, plan: TunePlan, chosen: dict[str, tuple[int, ...]], record: Path,
                args: argparse.Namespace) -> ExperimentRun:
    speed = args.speed
    simulated = all(plugins.registry.get("device", d.kind).simulated for d in layout.devices.values())
    if speed is None:
        speed = math.inf if simulated and not args.emulate else 1.0
    args.speed = speed
    emulated: dict[str, Any] = {}
    if args.emulate:  # an emulated board plays the layout's scenario: not its touches, nobody touches a cover in tune
        untouched = dataclasses.replace(layout, scenario=dataclasses.replace(layout.scenario, touches=()))
        layout, emulated = _emulated(untouched, plugins, args, None)
    try:
        clock = _clock_for(layout, speed, plugins, emulated=frozenset(emulated))
        where = "simulated, as fast as it goes" if math.isinf(speed) else f"{speed:g}x real time"
        print(f"tuning {', '.join(chosen)} of {args.layout} ({where}); Ctrl-C stops it safely")
        return run_experiments(layout, plugins, plan, chosen, clock, record)
    finally:
        for link in emulated.values():
            link.stop()


def _accepted(fits: list[LoopFit], mode: str) -> Fitted:
    """Per patch whose every run mode was fitted and accepted: the fitted parameters by mode.
    With one mode run, the other mode takes the same values."""
    out: Fitted = {}
    for lf in fits:
        for p in lf.patches:
            got = {m: f for m in ("heat", "cool") if (f := getattr(p, m)) is not None}
            if not got or not all(f.ok for f in got.values()) or p.errors:
                continue
            values = {m: {"gain": f.gain, "tau_s": f.tau_s, "dead_time_s": f.dead_time_s} for m, f in got.items()}
            if mode != "both":
                values = {"heat": values[mode], "cool": values[mode]}
            out[p.name] = values
    return out


def _write(path: Path, layout: Layout, accepted: Fitted, set_name: str, source: str,
           observers: dict[str, dict[str, float]]) -> int:
    if set_name in MODEL_SETS:
        raise ConfigError([_cli_issue(f"--set {set_name}: a built-in model set has that name; choose another")])
    base = _base_of(layout, accepted)
    text = path.read_text(encoding="utf-8")
    try:
        new = edit_layout(text, layout, set_name, base, patch_entries(layout, accepted, base), source, observers)
    except LayoutEditError as exc:
        print(f"error: cannot write into {path}: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    try:
        parse_layout(new, str(path))
    except ConfigError as exc:  # never write a layout that does not load
        print(f"error: the edited layout would not load, so {path} is unchanged:\n{exc}", file=sys.stderr)
        return EXIT_FAILURE
    print(unified_diff(text, new, str(path)), end="")
    replace_file(path, new)
    if accepted:
        print(f"wrote model set '{set_name}' for {len(accepted)} patch{'es' if len(accepted) != 1 else ''} into {path}")
    for loop, values in observers.items():
        print(f"wrote {len(values)} parameters of the observer network of loop '{loop}' into {path}")
    return EXIT_OK


def _base_of(layout: Layout, accepted: Fitted) -> str:
    """The built-in set most tuned patches' models come from (``default`` if none does)."""
    counts: dict[str, int] = {}
    for p in layout.patches():
        if p.name in accepted:
            root = p.model.name.split("+")[0].split(":")[0].removesuffix("-pipe")
            if root in MODEL_SETS:
                counts[root] = counts.get(root, 0) + 1
    return max(counts, key=lambda k: counts[k]) if counts else "default"


def plot_fits(columns: dict[str, np.ndarray], fits: list[LoopFit], output: str,
              networks: list[NetworkFit] | None = None) -> None:
    """Each tuned patch's controlled temperature (dots, 1 s means) against what its fitted
    models predict from the same setpoint steps (line), one panel per loop; then per fitted
    observer network, each patch's pipe against what the network predicts from the water
    that fed it."""
    from skinframe.tune.analysis import controlled_column
    plt = pyplot()
    traced = [nf for nf in networks or [] if nf.trace is not None]
    rows = len(fits) + len(traced)
    fig, axes = plt.subplots(rows, 1, figsize=(11, 4.5 * rows), squeeze=False)
    for ax, nf in zip(axes[len(fits):, 0], traced):
        trace = nf.trace
        assert trace is not None
        for k, name in enumerate(trace.names):
            line, = ax.plot(trace.t_s / 60, trace.predicted_pipe_c[:, k], lw=1.2, label=name)
            ax.plot(trace.t_s / 60, trace.measured_pipe_c[:, k], ".", ms=1.5, color=line.get_color(), alpha=0.5)
        state = "rejected" if nf.error else "as written"
        ax.set_title(f"loop {nf.loop}: pipe measured (dots) and predicted by the observer's network, {state} (lines)")
        ax.set_xlabel("time (min)")
        ax.set_ylabel("pipe temperature (degC)")
        ax.legend(fontsize=7, ncol=2)
    for ax, lf in zip(axes[:, 0], fits):
        steps = lf.steps
        for p in lf.patches:
            t, y = resample(columns["t_s"], controlled_column(columns, p.name)[1])
            first = steps.heat or steps.cool
            assert first is not None
            y0 = float(np.nanmean(y[(t < first.t_s) & (t >= first.t_s - 30)]))
            predicted = np.full_like(t, y0)
            for step, fit in ((steps.heat, p.heat), (steps.cool, p.cool)):
                if step is not None and fit is not None:
                    predicted += fit.response(t, step)
            ends = [e for e in (steps.heat_end_s, steps.cool_end_s) if np.isfinite(e)]
            if ends:  # the models say nothing of what follows the steps (the pump-off phase)
                predicted[t > max(ends)] = np.nan
            line, = ax.plot(t / 60, predicted, lw=1.2, label=p.name)
            ax.plot(t / 60, y, ".", ms=1.5, color=line.get_color(), alpha=0.5)
        ax.set_title(f"loop {lf.loop}: measured (dots) and fitted (lines)")
        ax.set_xlabel("time (min)")
        ax.set_ylabel("controlled temperature (degC)")
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(output)
    plt.close(fig)
