"""Record a simulated run once, then replay it into any observer (for benchmarks and tests).

Observers do not act on the plant (the controllers here do not read heat flow), so a
recording of every tick's loop state can be fed to several observers, or to one with
several settings, and each sees exactly the same run. The recording also holds the
simulator's truth: the contact heat flow and energy of every patch.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from skinframe.engine.skin import Skin
from skinframe.events.bus import ContactEvent
from skinframe.plugin.interfaces import ObserverContext
from skinframe.plugin.schema import defaults
from skinframe.records import LoopState
from skinframe.spec import KindSpec, Layout, LoopSpec, PatchSpec, Scenario


def with_observer(layout: Layout, observer: KindSpec | None) -> Layout:
    """The layout with every patch's observer replaced (``None``: no observer)."""
    loops = {}
    for name, loop in layout.loops.items():
        patches = tuple(dataclasses.replace(p, observer=observer) for p in loop.patches)
        loops[name] = dataclasses.replace(loop, patches=patches)
    return dataclasses.replace(layout, loops=loops)


def without_surface(loop: LoopSpec) -> tuple[PatchSpec, ...]:
    """The loop's patches as if they had no surface sensor (the pipe-only mode)."""
    return tuple(dataclasses.replace(p, surface=None) for p in loop.patches)


@dataclass
class Recording:
    """Every tick's state of one loop, and the plant's truth, for one simulated run."""

    layout: Layout
    loop: LoopSpec
    scenario: Scenario
    states: list[LoopState] = field(default_factory=list)
    contact_w: list[np.ndarray] = field(default_factory=list)
    contact_j: list[np.ndarray] = field(default_factory=list)
    trips: dict[str, str] = field(default_factory=dict)  # loop -> reason, for runs that tripped

    @property
    def t(self) -> np.ndarray:
        return np.array([s.t for s in self.states])

    @property
    def hours(self) -> float:
        return (self.states[-1].t - self.states[0].t) / 3600.0 if self.states else 0.0

    def switch_times(self) -> np.ndarray:
        """Times the pump started or stopped or a valve opened or closed."""
        pump = np.array([s.pump_duty_pct > 0 for s in self.states])
        valves = np.array([s.valve_open for s in self.states])
        changed = (pump[1:] != pump[:-1]) | (valves[1:] != valves[:-1]).any(axis=1)
        return self.t[1:][changed]

    def water_switch_times(self) -> dict[str, np.ndarray]:
        """Per patch, the times a switch changed the water through it: the pump's duty while
        its branch's valve is open, its valve while the pump runs, and, while both are on,
        another valve (the pump's flow splits anew)."""
        duty = np.array([s.pump_duty_pct for s in self.states], dtype=float)
        valves = np.array([s.valve_open for s in self.states], dtype=bool)
        open_count = np.maximum(valves.sum(axis=1), 1)
        out = {}
        for branch in self.loop.branches:
            water = np.where(valves[:, branch.valve], duty / open_count, 0.0)  # its share of the pump's flow
            times = self.t[1:][water[1:] != water[:-1]]
            out.update({name: times for name in branch.patches})
        return out

    def touch_energy_j(self, patch_index: int, start_s: float, end_s: float) -> float:
        """The true contact energy into a patch between two times."""
        t = self.t
        i0, i1 = np.searchsorted(t, [start_s, end_s])
        i1 = min(i1, len(t) - 1)
        return float(self.contact_j[i1][patch_index] - self.contact_j[max(i0 - 1, 0)][patch_index])


def _copy_state(s: LoopState) -> LoopState:
    return dataclasses.replace(s, pipe_c=s.pipe_c.copy(), surface_c=s.surface_c.copy(), inlet_c=s.inlet_c.copy(),
                               target_c=s.target_c.copy(), controlled_c=s.controlled_c.copy(), valid=s.valid.copy(),
                               heat_flow_w=s.heat_flow_w.copy(), contact=s.contact.copy(),
                               valve_open=s.valve_open.copy())


def record(layout: Layout, scenario: Scenario, duration_s: float,
           progress: Callable[[float], None] | None = None) -> Recording:
    """Run ``layout`` (one simulated loop, no observer) with ``scenario`` alone (not the
    layout's own); keep every tick."""
    layout = dataclasses.replace(with_observer(layout, None), scenario=Scenario())
    skin = Skin(layout, scenario=scenario)
    loop = next(iter(layout.loops.values()))
    rec = Recording(layout, loop, scenario)
    device: Any = None  # a sim device (true_contact)

    def on_tick(info: Any) -> None:
        nonlocal device
        lr = skin.loops[0]
        if lr.state is None:
            return
        if device is None:
            device = skin.devices[loop.actuator]
        rec.states.append(_copy_state(lr.state))
        truth = device.true_contact()
        rec.contact_w.append(truth["heat_flow_w"])
        rec.contact_j.append(truth["energy_j"])
        if progress is not None and info.index % 6000 == 0:
            progress(info.t)

    rec.trips = dict(skin.run(duration_s, on_tick=on_tick).trips)
    return rec


@dataclass
class Replay:
    """What an observer made of a recording."""

    events: list[ContactEvent]
    heat_flow_w: np.ndarray  # ticks x patches
    contact: np.ndarray  # ticks x patches
    update_s: np.ndarray  # wall time of each update


def build_observer(registry: Any, kind: str, loop: LoopSpec, patches: tuple[PatchSpec, ...],
                   options: Mapping[str, Any], tick_s: float) -> Any:
    """An observer of ``kind`` over ``patches`` (every patch of the loop), its defaults plus
    ``options``, prepared as a skin prepares it before its first tick."""
    k = registry.get("observer", kind)
    ctx = ObserverContext(loop, patches, tuple(p.index for p in patches), {**defaults(k.schema), **options}, tick_s)
    observer = k.factory(ctx)
    observer.prepare()
    return observer


def replay(rec: Recording, observer: Any) -> Replay:
    """Feed every recorded state to ``observer``; its events and heat-flow estimates."""
    events: list[ContactEvent] = []
    flows = np.zeros((len(rec.states), len(rec.loop.patches)))
    contact = np.zeros(flows.shape, dtype=bool)
    times = np.zeros(len(rec.states))
    for i, state in enumerate(rec.states):
        start = time.perf_counter()
        out = observer.update(state)
        times[i] = time.perf_counter() - start
        flows[i], contact[i] = out.heat_flow_w, out.contact
        events.extend(out.events)
    return Replay(events, flows, contact, times)
