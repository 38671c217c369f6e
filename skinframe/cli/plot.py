"""``skinframe plot``: a telemetry file as a figure (PNG or PDF).

Per loop, three panels over time: the patches' temperatures (solid) against their
targets (dashed); the Peltier plate and its setpoint with the pump duty; and the
estimated contact heat flow, with the contacts the observers reported shaded. Needs
matplotlib (``pip install 'skinframe[plot]'``).
"""

from __future__ import annotations

import argparse
import fnmatch
import sys
from pathlib import Path
from typing import Any

import numpy as np

from skinframe.engine.telemetry import LOOP_COLUMNS, PATCH_COLUMNS, read_telemetry
from skinframe.errors import PlotUnavailable, SkinframeError


def pyplot() -> Any:
    """matplotlib's pyplot on a file backend; :class:`PlotUnavailable` with the fix if missing."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise PlotUnavailable("plotting needs matplotlib: pip install 'skinframe[plot]'") from None
    return plt


def _spans(flag: np.ndarray, t: np.ndarray) -> list[tuple[float, float]]:
    """Time spans where ``flag`` is set."""
    on = np.flatnonzero(np.diff(np.concatenate([[0], (flag > 0.5).astype(int), [0]])))
    return [(t[a], t[min(b, len(t) - 1)]) for a, b in zip(on[::2], on[1::2])]


def plot_telemetry(columns: dict[str, np.ndarray], output: str | Path, patch_glob: str = "*") -> int:
    """Draw ``columns`` to ``output``; returns how many patches were drawn."""
    plt = pyplot()
    loops = sorted({c.rsplit(".", 1)[0] for c in columns if c.endswith("." + LOOP_COLUMNS[0])})
    patches = [c.rsplit(".", 1)[0] for c in columns if c.endswith("." + PATCH_COLUMNS[0])]
    chosen = [p for p in patches if fnmatch.fnmatchcase(p, patch_glob)]
    if not chosen:
        raise SkinframeError(f"no patch matches '{patch_glob}' (patches: {', '.join(patches)})")
    t = columns["t_s"] / 60.0
    fig, axes = plt.subplots(3, 1, figsize=(11, 8.5), sharex=True, gridspec_kw={"height_ratios": [2, 1.2, 1.2]})
    temps, drive, heat = axes
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, p in enumerate(chosen):
        colour = colours[i % len(colours)]
        measured = columns[f"{p}.surface_c"]
        if np.all(np.isnan(measured)):
            measured = columns[f"{p}.pipe_c"]
        temps.plot(t, measured, "-", color=colour, lw=1.2, label=p)
        temps.plot(t, columns[f"{p}.target_c"], "--", color=colour, lw=0.9)
        heat.plot(t, columns[f"{p}.heat_flow_w"], "-", color=colour, lw=1.0)
        for a, b in _spans(columns[f"{p}.contact"], t):
            heat.axvspan(a, b, color=colour, alpha=0.15, lw=0)
    for loop in loops:
        drive.plot(t, columns[f"{loop}.peltier_c"], "-", lw=1.2, label=f"{loop} Peltier")
        drive.plot(t, columns[f"{loop}.peltier_setpoint_c"], ":", lw=1.0, label=f"{loop} setpoint")
    pump = drive.twinx()
    for loop in loops:
        pump.step(t, columns[f"{loop}.pump_duty_pct"], where="post", lw=0.8, alpha=0.6, color="grey")
    pump.set_ylabel("pump duty (%)")
    pump.set_ylim(-5, 105)
    temps.set_ylabel("temperature (degC)")
    temps.set_title("cover (solid; pipe where there is no cover sensor) against target (dashed)")
    temps.legend(loc="best", fontsize="small", ncol=2)
    drive.set_ylabel("Peltier (degC)")
    drive.legend(loc="upper left", fontsize="small")
    heat.set_ylabel("heat flow (W)")
    heat.set_title("estimated contact heat flow (shaded: contact)")
    heat.set_xlabel("time (min)")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(output)
    plt.close(fig)
    return len(chosen)


def run_plot(args: argparse.Namespace) -> int:
    """``skinframe plot FILE [--patch GLOB] [-o OUT]``."""
    output = args.output or str(Path(args.telemetry).with_suffix(".png"))
    try:
        n = plot_telemetry(read_telemetry(args.telemetry), output, args.patch)
    except (PlotUnavailable, SkinframeError, OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"{output}: {n} patch{'es' if n != 1 else ''}")
    return 0
