"""The tune's report: each patch's parameters with their standard errors, how well each
fit predicts its held-out tail, what was rejected and why, and how long each step took."""

from __future__ import annotations

import math
from typing import Sequence

from .analysis import LoopFit
from .experiment import StepTest
from .fopdt import FOPDTFit
from .network import NetworkFit


def _cell(fit: FOPDTFit) -> str:
    return (f"{fit.gain:>6.3f} ± {fit.gain_se:<6.2g} {fit.tau_s:>6.0f} ± {fit.tau_se:<5.2g} "
            f"{fit.dead_time_s:>6.1f} ± {fit.dead_time_se:<5.2g} {fit.nrmse:>6.1%}")


def format_report(fits: Sequence[LoopFit], tests: dict[str, StepTest] | None = None) -> str:
    """The report as text (one block per loop)."""
    lines: list[str] = []
    for lf in fits:
        lines.append(f"loop {lf.loop}:")
        test = tests.get(lf.loop) if tests else None
        taus = [f.tau_s for p in lf.patches for f in (p.heat, p.cool) if f is not None and f.ok]
        slowest = max(taus) if taus else None
        for mode in ("heat", "cool"):
            step = getattr(lf.steps, mode)
            if step is None:
                continue
            end = lf.steps.heat_end_s if mode == "heat" else lf.steps.cool_end_s
            took = end - step.t_s
            share = f", {took / slowest:.1f} of the slowest time constant ({slowest:.0f} s)" if slowest else ""
            lines.append(f"  {mode} step of {step.du_c:+.1f} degC at {step.t_s:.0f} s: {took:.0f} s of record{share}")
        if test is not None:
            for ph in test.phases:
                if ph.note and ph.note not in ("settled", "at rest"):
                    lines.append(f"  note: {ph.name} {ph.note}")
        name_w = max([len(p.name) for p in lf.patches] + [5])
        lines.append(f"  {'patch':<{name_w}} {'on':<7} {'mode':<4} {'gain':>15} {'tau_s':>14} {'dead_time_s':>14} "
                     f"{'NRMSE':>6}")
        rejected: list[str] = []
        notes = [f"  {p.name} {n}" for p in lf.patches for n in p.notes]
        for p in lf.patches:
            for mode in ("heat", "cool"):
                fit = getattr(p, mode)
                if fit is None:
                    continue
                mark = "" if fit.ok else "  (rejected)"
                lines.append(f"  {p.name:<{name_w}} {p.controlled:<7} {mode:<4} {_cell(fit)}{mark}")
                rejected += [f"  {p.name} {mode}: {why}" for why in fit.problems]
            rejected += [f"  {p.name} {e}" for e in p.errors]
        lines.append("  (± one standard error; NRMSE: the held-out last 20 % of each record, as a share of the "
                     "response)")
        if notes:
            lines.append("  notes:")
            lines += ["  " + n for n in notes]
        if rejected:
            lines.append("  rejected, not written (the patch keeps its model):")
            lines += ["  " + r for r in rejected]
    return "\n".join(lines)


def format_network_report(fits: Sequence[NetworkFit]) -> str:
    """The observer networks' report: each parameter with its standard error, old value and
    standing, and what each patch's readings leave unexplained before and after."""
    lines: list[str] = []
    for nf in fits:
        scale = ("the water's heat (flow x c_p) fixes the scale" if nf.coupling == "advective"
                 else "nothing measured fixes the scale")
        lines.append(f"loop {nf.loop}: the observer's network ({nf.coupling} coupling: {scale})")
        if nf.error and not nf.values:
            lines.append(f"  not fitted: {nf.error}")
            continue
        lines.append(f"  {'parameter':<22} {'fitted':>10} {'± se':>8} {'was':>10}  standing")
        for v in nf.values:
            se = f"{v.se / v.value:.1%}" if math.isfinite(v.se) and v.value else "-"
            standing = ("determined" if v.writes else f"determined, but {v.why}") if v.determined else v.why
            mark = "" if v.writes else " (not written)"
            lines.append(f"  {v.name:<22} {v.value:>10.4g} {se:>8} {v.old:>10.4g}  {standing}{mark}")
        lines.append("  RMS the network leaves, pipe / surface (degC), fitted (was):")
        for name, (pipe, surface) in nf.residual_c.items():
            was = nf.old_residual_c.get(name, (math.nan, math.nan))
            lines.append(f"    {name}: {_pair(pipe, surface)} ({_pair(*was)})")
        lines += [f"  note: {n}" for n in nf.notes]
        if nf.error:
            lines.append(f"  rejected, not written: {nf.error}")
    return "\n".join(lines)


def _pair(pipe: float, surface: float) -> str:
    return f"{pipe:.4f} / " + (f"{surface:.4f}" if math.isfinite(surface) else "-")
