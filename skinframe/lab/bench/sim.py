"""Benchmarks behind ``skinframe bench``: figures for notes, never timed tests.

- ``sim``: simulator speed (simulated seconds per wall second) on the shipped configs, with
  and without their observers; the physics' own time per tick against patches; the
  step-test identification of both simulator presets.
- ``tick``: whole-tick wall time (every stage) against patches per loop.
"""

from __future__ import annotations

import math
import os
import platform
import time
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from skinframe.config.reader import load_layout, parse_layout
from skinframe.engine.clocks import SimulatedClock
from skinframe.engine.skin import Skin
from skinframe.lab.bench.identify import true_step_record
from skinframe.lab.examples import CONFIGS
from skinframe.records import BoardCommand
from skinframe.tune.fopdt import FOPDTFit, StepInput, fit_step


def machine() -> str:
    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def step_test(preset: str, step_c: float = 5.0, duration_s: float = 3000.0) -> tuple[FOPDTFit, FOPDTFit]:
    """Peltier setpoint step (pump at 100 %, valve open) on one simulated patch; FOPDT fits of
    the cover and of the pipe temperature (noise-free, true node temperatures)."""
    layout = parse_layout(f"""
skin: step
devices: {{d: {{kind: sim, preset: {preset}, noise_c: 0}}}}
loops:
  l:
    actuator: d
    peltier: {{min_c: 0, max_c: 60}}
    pump: {{flow_ml_min: 300}}
    controller: {{kind: bangbang}}
    patches: [{{name: p, valve: 0, sensors: {{pipe: d/ch1, surface: d/ch2}}, target_c: 30}}]
""", "<step test>")
    dev = Skin(layout).devices["d"]
    ambient = dev.params.ambient_c  # type: ignore[attr-defined]
    t_step = 10.0
    t_arr, true = true_step_record(dev, lambda t: ambient + (step_c if t >= t_step else 0.0), 100.0, 1, duration_s, 0.1)
    cover, pipe = true["cover"][:, 0], true["pipe"][:, 0]
    step = StepInput(t_step, step_c)
    return tuple(fit_step(t_arr, y - y[0], step, noise_c=1e-4) for y in (cover, pipe))  # type: ignore[return-value]


def scaled_layout(patches: int) -> str:
    """A one-loop layout of ``patches`` patches in up to 16 branches (pipe and surface each)."""
    branches = min(16, patches)
    per = [patches // branches + (1 if b < patches % branches else 0) for b in range(branches)]
    lines = ["skin: scale", "devices: {d: {kind: sim, seed: 1}}", "loops:", "  l:", "    actuator: d",
             "    peltier: {min_c: 10, max_c: 40}", "    pump: {flow_ml_min: 300}",
             "    controller: {kind: bangbang}", "    sensors: {tank: d/ch0}", "    branches:"]
    ch = 1
    for b, n in enumerate(per):
        lines.append(f"      - {{valve: {b}, patches: [")
        for j in range(n):
            lines.append(f"          {{name: p{b}.{j}, sensors: {{pipe: d/ch{ch}, surface: d/ch{ch + 1}}}, "
                         f"target_c: {28 + (b % 4)}}},")
            ch += 2
        lines.append("        ]}")
    return "\n".join(lines) + "\n"


def _run_config(path: Path, duration_s: float, observers: bool = True) -> tuple[float, float]:
    """Simulated seconds per wall second and the wall time of a run of the layout at ``path``
    (as shipped, or with its loops' observers taken out)."""
    if observers:
        layout = load_layout(path)
    else:
        doc = yaml.safe_load(path.read_text())
        for loop in doc.get("loops", {}).values():
            loop["observer"] = "none"  # absent would mean the default observer
        layout = parse_layout(yaml.safe_dump(doc, sort_keys=False), f"{path} (no observers)")
    skin = Skin(layout)
    summary = skin.run(duration_s, clock=SimulatedClock(skin.layout.tick_s))
    return summary.speed, summary.wall_s


def physics_read_us(patches: int, ticks: int, seed: int = 0) -> tuple[float, float, float, int]:
    """The simulator's physics alone: p50, p95 and max wall time (us) of a sim device's read
    per 0.1 s tick on :func:`scaled_layout`, the setpoint moving and the valves switching to
    a random mask every 5 s, and how many matrix exponentials it took."""
    skin = Skin(parse_layout(scaled_layout(patches), f"<{patches} patches>"))
    dev = skin.devices["d"]
    branches = len(skin.layout.loops["l"].branches)
    rng = np.random.default_rng(seed)
    mask, times = (1 << branches) - 1, []
    for k in range(ticks):
        t = k * 0.1
        if k % 50 == 0:
            mask = int(rng.integers(1, 1 << branches))
        start = time.perf_counter()
        dev.read(t)  # type: ignore[attr-defined]
        times.append(time.perf_counter() - start)
        dev.write(BoardCommand(30.0 + 8.0 * math.sin(t / 60.0), True, 100.0, mask), t)  # type: ignore[attr-defined]
        dev.heartbeat(t, True)  # type: ignore[attr-defined]
    us = np.array(times) * 1e6
    return (float(np.percentile(us, 50)), float(np.percentile(us, 95)), float(us.max()),
            dev.net.exponentials_taken)  # type: ignore[attr-defined]


def run_bench(what: str, quick: bool = False) -> int:
    """Print the benchmark ``what`` (``sim`` or ``tick``); returns an exit code."""
    print(f"machine: {machine()}")
    if what == "sim":
        duration = 600.0 if quick else 1800.0
        for name in ("paper.yaml", "forearm.yaml"):
            for observers in (True, False):
                speed, wall = _run_config(CONFIGS / name, duration, observers)
                print(f"{name} ({'as shipped' if observers else 'without observers'}): {duration:.0f} s simulated "
                      f"in {wall:.2f} s wall: {speed:.0f} simulated s per wall s")
        ticks = 1000 if quick else 3000
        print(f"the physics alone (a sim device's read per 0.1 s tick, {ticks} ticks, a random valve mask every 5 s):")
        for n in (1, 10, 100, 500):
            p50, p95, worst, builds = physics_read_us(n, ticks)
            print(f"{n:>5} patches: p50 {p50:.0f} us, p95 {p95:.0f} us, max {worst:.0f} us "
                  f"({builds} matrix exponentials)")
        for preset in ("default", "paper"):
            cover, pipe = step_test(preset, duration_s=1500.0 if quick else 3000.0)
            for node, fit in (("cover", cover), ("pipe", pipe)):
                print(f"step test, preset {preset}, {node}: gain {fit.gain:.3f}, tau {fit.tau_s:.0f} s, "
                      f"dead time {fit.dead_time_s:.1f} s (held-out NRMSE {fit.nrmse:.2%})")
        return 0
    duration = 120.0 if quick else 600.0
    print(f"{'patches':>8} {'tick p50 ms':>12} {'tick p99 ms':>12} {'read p50':>9} {'estimate':>9} {'control':>9} "
          f"{'guard':>9} {'write':>9} {'publish':>9} {'sim s/wall s':>13}")
    for n in (1, 10, 100, 500):
        skin = Skin(parse_layout(scaled_layout(n), f"<{n} patches>"))
        totals: list[float] = []
        summary = skin.run(duration, clock=SimulatedClock(skin.layout.tick_s),
                           on_tick=lambda info: totals.append(sum(info.timings.values())))
        if summary.trips:  # a tripped loop only sends its safe command: its ticks say nothing
            raise RuntimeError(f"tick benchmark with {n} patches tripped: {summary.trips}")
        arr = np.array(totals) * 1e3
        stages = " ".join(f"{summary.stage_stats[s].percentile(50) * 1e3:>9.3f}"
                          for s in ("read", "estimate", "control", "guard", "write", "publish"))
        print(f"{n:>8} {np.percentile(arr, 50):>12.3f} {np.percentile(arr, 99):>12.3f} {stages} {summary.speed:>13.0f}")
    print("stage columns: p50 wall time in ms; read includes the simulator's physics")
    slopes = memory_per_patch(scaled_layout)
    print("memory: " + ", ".join(f"{b / 1024:.1f} KiB per patch from {lo} to {hi}" for lo, hi, b in slopes)
          + " (traced allocations of a built skin after 10 s; equal slopes mean linear growth)")
    return 0


def memory_per_patch(make_layout: "Callable[[int], str]", sizes: tuple[int, ...] = (100, 300, 500),
                     run_s: float = 10.0) -> list[tuple[int, int, float]]:
    """Bytes of Python allocations per added patch between successive sizes: each skin is
    built and run for ``run_s`` under tracemalloc; returns ``(from, to, bytes per patch)``."""
    import gc
    import tracemalloc
    used = []
    for n in sizes:
        gc.collect()
        tracemalloc.start()
        skin = Skin(parse_layout(make_layout(n), f"<{n} patches>"))
        skin.run(run_s)
        gc.collect()
        used.append(tracemalloc.get_traced_memory()[0])
        tracemalloc.stop()
        del skin
    return [(a, b, (ub - ua) / (b - a)) for (a, ua), (b, ub) in zip(zip(sizes, used), zip(sizes[1:], used[1:]))]
