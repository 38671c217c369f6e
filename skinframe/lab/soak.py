"""``skinframe bench soak``: the forearm layout for 24 simulated hours (``--quick``: 2).

The run uses the simulated clock, with random touches (grasps and light touches, 1 to
30 s, every few minutes) and random target changes per branch every half hour, and
stores its events in a ``sqlite`` sink. It reports:

- trips (expected: none);
- ticks whose stages took longer than the tick period (what would be deadline overruns in
  real time), with the p99 and worst tick time;
- the process's resident memory each simulated hour, and its growth per hour after the
  first (expected: flat);
- events produced against events stored, and touches played against contacts detected.
"""

from __future__ import annotations

import os
import random
import tempfile
import time
from pathlib import Path

import numpy as np

from skinframe.config.reader import parse_layout
from skinframe.config.scenario import TOUCH_RESISTANCE_K_W
from skinframe.engine.skin import Skin
from skinframe.events.store import EventStore
from skinframe.lab.bench.sim import CONFIGS, machine
from skinframe.spec import Layout, Scenario, TargetChange, Touch

TOUCH_EVERY_S = 240.0
TARGET_EVERY_S = 1800.0


def random_scenario(layout: Layout, seconds: float, seed: int = 1) -> Scenario:
    """Touches on random patches and target changes per branch, over ``seconds``."""
    rng = random.Random(seed)
    patches = [p.name for p in layout.patches()]
    touches = []
    t = 60.0
    while t < seconds - 60:
        kind = rng.choice(("grasp", "touch"))
        touches.append(Touch(rng.choice(patches), t, rng.uniform(1.0, 30.0), rng.uniform(32.0, 35.0),
                             TOUCH_RESISTANCE_K_W[kind], 0.3, kind))
        t += rng.expovariate(1.0 / TOUCH_EVERY_S) + 31.0
    branches = [b for loop in layout.loops.values() for b in loop.branches]
    targets = [TargetChange(k * TARGET_EVERY_S, name, round(rng.uniform(26.0, 34.0), 1))
               for k in range(1, int(seconds // TARGET_EVERY_S) + 1) for b in branches for name in b.patches]
    return Scenario(tuple(touches), (), tuple(targets), "<soak>")


def resident_bytes() -> int:
    """The process's resident memory (Linux ``/proc/self/statm``)."""
    with open("/proc/self/statm", encoding="ascii") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def run(quick: bool = False) -> int:
    hours = 2 if quick else 24
    with tempfile.TemporaryDirectory() as d:
        db = Path(d) / "soak.db"
        text = (CONFIGS / "forearm.yaml").read_text().split("\nscenario:")[0]
        layout = parse_layout(text + f"\nsinks:\n  store: {{kind: sqlite, path: '{db}', synchronous: off}}\n",
                              "<soak: forearm.yaml>")
        scenario = random_scenario(layout, hours * 3600.0)
        skin = Skin(layout, scenario=scenario)
        memory: list[int] = []
        slow: list[float] = []
        sampled: list[float] = []  # every 100th tick's time: enough for a p99, without growing much
        tick_s = layout.tick_s
        print(f"soak: forearm, {hours} simulated hours, {len(scenario.touches)} touches, "
              f"{len(scenario.targets)} target changes ({machine()})", flush=True)

        def watch(info) -> None:
            total = sum(info.timings.values())
            if total > tick_s:
                slow.append(total)
            if info.index % 100 == 0:
                sampled.append(total)
            if info.index % 36000 == 0:
                memory.append(resident_bytes())
                if info.index:
                    print(f"  {info.t / 3600:4.0f} h: resident {memory[-1] / 2**20:.1f} MiB", flush=True)

        wall = time.perf_counter()
        summary = skin.run(hours * 3600.0, on_tick=watch)
        wall = time.perf_counter() - wall
        store = EventStore(db, readonly=True)
        stored = store.count()
        contacts = sum(1 for e in store.query(limit=10**7) if e.kind == "contact" and getattr(e, "phase", "") == "start")
        store.close()
    tick_p99 = float(np.percentile(sampled, 99)) * 1e3
    mib = np.array(memory[1:], dtype=float) / 2**20
    growth = float(np.polyfit(np.arange(len(mib)), mib, 1)[0]) if len(mib) > 2 else float("nan")
    print(f"ran {summary.sim_s / 3600:.0f} h in {wall / 60:.1f} min wall ({summary.speed:.0f}x), {summary.ticks} ticks")
    print(f"trips: {len(summary.trips)}" + "".join(f"\n  {k}: {v}" for k, v in summary.trips.items()))
    print(f"ticks over the {tick_s:g} s period: {len(slow)} (worst {max(slow, default=0) * 1e3:.1f} ms); "
          f"tick time p99 {tick_p99:.2f} ms (every 100th tick)")
    print(f"resident memory: {memory[0] / 2**20:.1f} MiB at the start, {memory[-1] / 2**20:.1f} MiB at the end; "
          f"growth after the first hour {growth * 1024:.0f} KiB per hour")
    print(f"events: {summary.events} produced, {stored} stored; touches {len(scenario.touches)}, contacts detected "
          f"{contacts}")
    return 0 if not summary.trips and stored == summary.events else 1
