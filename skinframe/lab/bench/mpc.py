"""``skinframe bench mpc``: tracking quality and solve time of the controllers (figures, not tests).

Tracking: Experiment 1 of the prototype on ``configs/paper.yaml`` and the staggered
targets of ``configs/forearm.yaml``, for ``bangbang``, ``paper-mpc`` and ``mpc``:
integrated absolute error, overshoot, settling time to +-0.2 degC. Solve time: ``mpc``
with 1, 10, 100, 500 patches each on its own branch, 120 one-second steps, in closed
loop on the simulator: build time, median and p95 of the QP solve and of a whole plan.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from skinframe.cli.plot import PlotUnavailable, pyplot
from skinframe.config.reader import load_layout, parse_layout
from skinframe.config.scenario import load_scenario
from skinframe.engine.skin import Skin
from skinframe.lab.bench.sim import CONFIGS, machine
from skinframe.plugin.schema import defaults as schema_defaults
from skinframe.spec import Layout
from skinframe_plugins.mpc.qp import AUTO_ARROW_FROM_BRANCHES

CONTROLLERS = ("bangbang", "paper-mpc", "mpc")


def with_controller(layout: Layout, kind: str, registry: Any, **options: Any) -> Layout:
    """The layout with every loop's controller replaced by ``kind`` (its defaults plus ``options``)."""
    defaults = schema_defaults(registry.get("controller", kind).schema)
    loops = {}
    for name, loop in layout.loops.items():
        spec = dataclasses.replace(loop.controller, kind=kind, options={**defaults, **options})
        loops[name] = dataclasses.replace(loop, controller=spec)
    return dataclasses.replace(layout, loops=loops)


@dataclasses.dataclass
class Tracking:
    """Tracking figures of one patch over a run split into target steps."""

    iae_c_s: float
    overshoot_c: float
    settling_s: float  # worst step; inf if a step never settled
    steady_error_c: float  # mean |error| over the last 5 minutes of each step, worst step


def tracking(t: np.ndarray, y: np.ndarray, r: np.ndarray, band_c: float = 0.2) -> Tracking:
    """IAE, worst overshoot and settling time over every step of the target ``r``."""
    dt = float(t[1] - t[0])
    iae = float(np.sum(np.abs(y - r)) * dt)
    changes = np.flatnonzero(np.diff(r) != 0) + 1
    starts = np.concatenate([[0], changes])
    ends = np.concatenate([changes, [len(t)]])
    overshoot, settling, steady = 0.0, 0.0, 0.0
    for s, e in zip(starts, ends):
        before = y[s - 1] if s > 0 else y[0]
        direction = np.sign(r[s] - before)
        if direction != 0:
            overshoot = max(overshoot, float(np.max(direction * (y[s:e] - r[s]))))
        outside = np.flatnonzero(np.abs(y[s:e] - r[s]) > band_c)
        settle = 0.0 if not len(outside) else (np.inf if outside[-1] == e - s - 1 else (outside[-1] + 1) * dt)
        settling = max(settling, settle)
        tail = max(s, e - int(300 / dt))
        steady = max(steady, float(np.mean(np.abs(y[tail:e] - r[s]))))
    return Tracking(iae, max(overshoot, 0.0), settling, steady)


def run_tracking(layout: Layout, duration_s: float, scenario: Any = None) -> tuple[dict[str, np.ndarray], Skin]:
    skin = Skin(layout, scenario=scenario)
    rows: dict[str, list] = {"t": [], "peltier": []}
    names = [p.name for p in layout.patches()]
    for n in names:
        rows[n], rows[n + ".target"] = [], []

    def record(info: Any) -> None:
        if info.index % 10:
            return
        rows["t"].append(info.t)
        lr = skin.loops[0]
        assert lr.state is not None
        rows["peltier"].append(lr.state.peltier_c)
        for p in lr.spec.patches:
            rows[p.name].append(lr.state.controlled_c[p.index])
            rows[p.name + ".target"].append(lr.target[p.index])

    summary = skin.run(duration_s, on_tick=record)
    if summary.trips:  # a tripped loop's trace says nothing about tracking
        raise RuntimeError(f"tracking run on {layout.skin} tripped: {summary.trips}")
    return {k: np.array(v) for k, v in rows.items()}, skin


def bench_tracking(quick: bool, plot: str | None) -> dict[str, dict[str, Tracking]]:
    paper = load_layout(CONFIGS / "paper.yaml")
    registry = Skin(paper).plugins.registry
    scenario = load_scenario(CONFIGS / "scenarios" / "experiment1.yaml", paper)
    duration = 10800.0
    if quick:
        scenario = dataclasses.replace(scenario, targets=scenario.targets[:4])
        duration = 4800.0
    results: dict[str, dict[str, Tracking]] = {}
    traces = {}
    for kind in CONTROLLERS:
        start = time.perf_counter()
        data, _ = run_tracking(with_controller(paper, kind, registry), duration, scenario)
        traces[kind] = data
        results[f"experiment 1, {kind}"] = {"cover": tracking(data["t"], data["cover"], data["cover.target"])}
        print(f"  experiment 1 with {kind}: {time.perf_counter() - start:.0f} s wall", flush=True)
    forearm = load_layout(CONFIGS / "forearm.yaml")
    # tracking without the layout's touches: a touch warms a cover, which is not overshoot
    forearm = dataclasses.replace(forearm, scenario=dataclasses.replace(forearm.scenario, touches=()))
    for kind in CONTROLLERS:
        data, _ = run_tracking(with_controller(forearm, kind, registry), 1800.0 if quick else 3600.0)
        results[f"forearm, {kind}"] = {p.name: tracking(data["t"], data[p.name], data[p.name + ".target"])
                                       for p in forearm.patches()}
    if plot:
        plot_experiment1(traces, plot)
    return results


def plot_experiment1(traces: dict[str, dict[str, np.ndarray]], path: str) -> None:
    """The paper's figure: command dotted, response solid, Peltier temperature below."""
    try:
        plt = pyplot()
    except PlotUnavailable as exc:
        print(f"plot skipped: {exc}")
        return
    fig, axes = plt.subplots(2, len(traces), figsize=(5 * len(traces), 6), sharex=True, squeeze=False,
                             gridspec_kw={"height_ratios": [2, 1]})
    for col, (kind, d) in enumerate(traces.items()):
        minutes = d["t"] / 60
        axes[0][col].plot(minutes, d["cover.target"], ":", color="k", label="command")
        axes[0][col].plot(minutes, d["cover"], "-", color="tab:red", label="cover")
        axes[0][col].set_title(kind)
        axes[0][col].set_ylabel("temperature (degC)")
        axes[1][col].plot(minutes, d["peltier"], color="tab:blue")
        axes[1][col].set_ylabel("Peltier (degC)")
        axes[1][col].set_xlabel("time (min)")
    axes[0][0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    print(f"figure: {path}")


def one_valve_each(n: int, horizon_s: float | None = 120.0, solver: str = "arrow") -> str:
    """A loop of ``n`` patches, each on its own branch, under ``mpc`` (``horizon_s`` None:
    the default horizon)."""
    horizon = "" if horizon_s is None else f" horizon_s: {horizon_s:g},"
    lines = ["skin: scale", "devices: {d: {kind: sim, seed: 1}}", "loops:", "  l:", "    actuator: d",
             "    peltier: {min_c: 10, max_c: 40}", "    pump: {flow_ml_min: 300}",
             f"    controller: {{kind: mpc, period_s: 1.0,{horizon} blocks: 10, solver: {solver}}}",
             "    patches:"]
    for j in range(n):
        lines.append(f"      - {{name: p{j}, valve: {j}, sensors: {{pipe: d/ch{2 * j}, surface: d/ch{2 * j + 1}}}, "
                     f"target_c: {27 + j % 5}}}")
    return "\n".join(lines) + "\n"


SETTLE_SOLVES = 10  # the first periods from rest, while the branches open one after the other


@dataclasses.dataclass
class SolveTimes:
    """One closed-loop run's solves (ms, after the first, which builds the solver)."""

    solve: np.ndarray
    plan: np.ndarray
    iterations: np.ndarray
    build_ms: float
    horizon_s: float

    def row(self) -> str:
        s, p, it = self.solve, self.plan, self.iterations
        outside = np.median(p - s)
        settled = s[SETTLE_SOLVES:] if len(s) > SETTLE_SOLVES else s
        return (f"{self.build_ms:>9.1f} {np.median(s):>9.2f} {np.percentile(s, 95):>9.2f} "
                f"{np.percentile(settled, 95):>10.2f} {s.max():>9.2f} "
                f"{outside:>11.2f} {int(np.median(it)):>7} {int(np.percentile(it, 95)):>7}")


def timed_run(n: int, horizon_s: float | None, solver: str, seconds: float) -> SolveTimes:
    """``n`` patches on their own branches heating up to their targets for ``seconds``."""
    layout = parse_layout(one_valve_each(n, horizon_s, solver), f"<{n} patches>")
    start = time.perf_counter()
    skin = Skin(layout)
    build_ms = (time.perf_counter() - start) * 1e3
    ctrl: Any = skin.loops[0].controller  # an mpc controller: its solver is timed below
    solve_times: list[float] = []
    plan_times: list[float] = []
    iterations: list[int] = []
    solve, plan = ctrl.backend.solve, ctrl.plan

    def timed_solve(*args: Any) -> Any:
        t0 = time.perf_counter()
        out = solve(*args)
        solve_times.append(time.perf_counter() - t0)
        iterations.append(out.iterations)
        return out

    def timed_plan(state: Any) -> Any:
        t0 = time.perf_counter()
        out = plan(state)
        plan_times.append(time.perf_counter() - t0)
        return out

    ctrl.backend.solve, ctrl.plan = timed_solve, timed_plan
    summary = skin.run(seconds)
    if summary.trips or not solve_times:
        raise RuntimeError(f"benchmark run failed: {summary.trips}")
    return SolveTimes(np.array(solve_times[1:]) * 1e3, np.array(plan_times[1:]) * 1e3, np.array(iterations[1:]),
                      build_ms, ctrl.horizon * ctrl.ts)


def bench_solve(quick: bool) -> None:
    """Solve times of the in-place clarabel solver and of arrow, one after the other."""
    seconds = 20.0 if quick else 60.0
    print(f"{'solver':>9} {'horizon':>8} {'patches':>8} {'build ms':>9} {'p50 ms':>9} {'p95 ms':>9} {'p95 after':>10} "
          f"{'max ms':>9} {'outside ms':>11} {'it p50':>7} {'it p95':>7}")
    for horizon_s in (120.0, None):
        for n in (1, 10, 100, 500):
            for solver in ("clarabel", "arrow"):
                times = timed_run(n, horizon_s, solver, seconds)
                print(f"{solver:>9} {times.horizon_s:>7.0f}s {n:>8} " + times.row(), flush=True)
    print(f"(p95 after: without the first {SETTLE_SOLVES} solves, while the branches open one after the other as the "
          "supply warms; outside: the rest of the controller's period, building the problem and reading the plan; "
          "it: interior-point iterations; the default, solver: auto, is clarabel below "
          f"{AUTO_ARROW_FROM_BRANCHES} branches and arrow from {AUTO_ARROW_FROM_BRANCHES})")


def run(quick: bool = False, plot: str | None = None) -> int:
    print(f"machine: {machine()}")
    print(f"solve time, mpc, each patch on its own branch, 10 move blocks, {'20' if quick else '60'} s of heating "
          "from rest (closed loop on the simulator):")
    bench_solve(quick)
    from skinframe.lab.bench.sim import memory_per_patch
    slopes = memory_per_patch(one_valve_each)
    print("memory with mpc: " + ", ".join(f"{b / 1024:.1f} KiB per patch from {lo} to {hi}" for lo, hi, b in slopes)
          + " (each patch on its own branch; equal slopes mean linear growth)")
    print("tracking (IAE in degC s; overshoot degC; settling to +-0.2 degC, worst step; steady |error| over each "
          "step's last 5 min, worst step):")
    results = bench_tracking(quick, plot)
    for name, per_patch in results.items():
        iae = sum(t.iae_c_s for t in per_patch.values())
        over = max(t.overshoot_c for t in per_patch.values())
        settle = max(t.settling_s for t in per_patch.values())
        steady = max(t.steady_error_c for t in per_patch.values())
        print(f"  {name:<26} IAE {iae:9.0f}  overshoot {over:5.2f}  settling {settle:7.0f} s  steady {steady:5.2f}")
    return 0
