"""Generated contact scenarios and how an observer's events score against their truth."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from skinframe.config.scenario import TOUCH_RESISTANCE_K_W
from skinframe.events.bus import ContactEvent
from skinframe.spec import LoopSpec, Scenario, TargetChange, Touch

DURATION_BINS_S = (0.5, 1.0, 2.0, 3.0, 5.0, 10.0, 20.0)
MATCH_AFTER_END_S = 30.0  # a start this long after a touch ended still counts as its detection
SWITCH_WINDOW_S = 3.0  # a false alarm with its onset this soon after a pump or valve switch is blamed on it


def generate(loop: LoopSpec, seed: int, duration_s: float, *, touches: bool = True, first_s: float = 120.0,
             targets_c: tuple[float, float] = (26.0, 32.0)) -> Scenario:
    """Random touches (0.5-20 s, log-uniform; grasp or soft touch; skin 33-35 degC), one at a
    time on random patches, and a branch's target changed every 4-7 minutes."""
    rng = np.random.default_rng(seed)
    names = [p.name for p in loop.patches]
    made: list[Touch] = []
    t = first_s
    while touches:
        d = float(np.exp(rng.uniform(np.log(DURATION_BINS_S[0]), np.log(DURATION_BINS_S[-1]))))
        if t + d + MATCH_AFTER_END_S > duration_s:
            break
        kind = "grasp" if rng.random() < 0.5 else "touch"
        made.append(Touch(names[int(rng.integers(len(names)))], round(t, 1), round(d, 2),
                          round(float(rng.uniform(33.0, 35.0)), 2), TOUCH_RESISTANCE_K_W[kind], 0.3, kind))
        t += d + float(rng.uniform(45.0, 75.0))
    changes = []
    t = float(rng.uniform(200.0, 300.0))
    while t < duration_s:
        branch = loop.branches[int(rng.integers(len(loop.branches)))]
        target = round(float(rng.uniform(*targets_c)), 1)
        changes += [TargetChange(round(t, 1), name, target) for name in branch.patches]
        t += float(rng.uniform(240.0, 420.0))
    return Scenario(tuple(made), (), tuple(changes), f"generated, seed {seed}")


@dataclass
class Score:
    """How an observer did on a scenario."""

    touches: int
    detected: list[bool] = field(default_factory=list)
    durations_s: list[float] = field(default_factory=list)
    kinds: list[str] = field(default_factory=list)
    delays_s: list[float] = field(default_factory=list)  # detected only
    onset_errors_s: list[float] = field(default_factory=list)
    energy_ratio: list[float] = field(default_factory=list)  # estimated / true, detected ones with an end
    labels_right: list[bool] = field(default_factory=list)
    label_confidence: list[float] = field(default_factory=list)  # of each label judged in labels_right
    false_alarms: int = 0
    false_after_switch: int = 0  # with the onset within SWITCH_WINDOW_S after any pump or valve switch
    false_after_water_switch: int = 0  # ... after one that changed the water through that patch
    hours: float = 0.0
    patches: int = 1

    def recall(self, lo: float, hi: float, kind: str | None = None) -> tuple[float, int]:
        """Recall of touches with duration in [lo, hi) (of one kind if given), and their count."""
        sel = [det for det, d, k in zip(self.detected, self.durations_s, self.kinds)
               if lo <= d < hi and (kind is None or k == kind)]
        return (float(np.mean(sel)) if sel else float("nan")), len(sel)

    @property
    def false_per_h(self) -> float:
        return self.false_alarms / self.hours if self.hours else float("nan")

    def shortest_detected(self, kind: str | None = None, recall: float = 0.9) -> float:
        """The shortest bin edge from which every longer bin has at least ``recall`` (inf: none)."""
        edges = DURATION_BINS_S
        best = float("inf")
        for i in range(len(edges) - 2, -1, -1):
            r, count = self.recall(edges[i], edges[i + 1] + (1e-9 if i == len(edges) - 2 else 0), kind)
            if count == 0:
                continue
            if r >= recall:
                best = edges[i]
            else:
                break
        return best

    def median_delay(self, kind: str | None = None, min_duration_s: float = 0.0) -> float:
        """Median detection delay of the detected touches (of a kind, at least so long)."""
        found = [(dur, k) for dur, k, det in zip(self.durations_s, self.kinds, self.detected) if det]
        sel = [delay for delay, (dur, k) in zip(self.delays_s, found)
               if dur >= min_duration_s and (kind is None or k == kind)]
        return float(np.median(sel)) if sel else float("nan")


def after_switch(onset_s: float, switches: np.ndarray) -> bool:
    """Whether an onset falls within SWITCH_WINDOW_S after one of ``switches`` (or half a second before)."""
    return bool(len(switches) and np.any((switches <= onset_s + 0.5) & (switches >= onset_s - SWITCH_WINDOW_S)))


def score(events: list[ContactEvent], scenario: Scenario, hours: float, patches: int,
          switches: np.ndarray, true_energy: Callable[..., Any] | None = None,
          water_switches: "dict[str, np.ndarray] | None" = None) -> Score:
    """Match start events to the scenario's touches (same patch, from onset until 30 s after
    the end); every other start is a false alarm (on another patch: an echo or a misplaced one).
    False alarms are counted against ``switches`` (any pump or valve switch) and, per patch,
    against ``water_switches`` (those that changed its water), where given."""
    starts = sorted((e for e in events if e.phase == "start"), key=lambda e: e.t)
    ends = {(e.patch, e.onset_s): e for e in events if e.phase == "end"}
    used: set[int] = set()
    s = Score(len(scenario.touches), hours=hours, patches=patches)
    for touch in scenario.touches:
        lo, hi = touch.onset_s, touch.onset_s + touch.duration_s + MATCH_AFTER_END_S
        hit = next((k for k, e in enumerate(starts) if k not in used and e.patch == touch.patch and lo <= e.t <= hi),
                   None)
        s.durations_s.append(touch.duration_s)
        s.kinds.append(touch.label)
        s.detected.append(hit is not None)
        if hit is None:
            continue
        used.add(hit)
        e = starts[hit]
        s.delays_s.append(e.t - touch.onset_s)
        s.onset_errors_s.append(e.onset_s - touch.onset_s)
        end = ends.get((e.patch, e.onset_s))
        if end is not None:
            s.labels_right.append(end.label == touch.label)
            s.label_confidence.append(end.confidence)
            if true_energy is not None:
                truth = true_energy(touch)
                if abs(truth) > 1e-9:
                    s.energy_ratio.append(end.energy_j / truth)
    for k, e in enumerate(starts):
        if k in used:
            continue
        s.false_alarms += 1
        s.false_after_switch += after_switch(e.onset_s, switches)
        if water_switches is not None:
            s.false_after_water_switch += after_switch(e.onset_s, water_switches.get(e.patch, np.zeros(0)))
    return s


CONFIDENCE_BINS = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0 + 1e-9)


def reliability(right: np.ndarray, confidence: np.ndarray) -> str:
    """How often a label told at each confidence was right, per bin of confidence: a
    calibrated label is right about as often as it says."""
    cells = []
    for lo, hi in zip(CONFIDENCE_BINS, CONFIDENCE_BINS[1:]):
        told = (confidence >= lo) & (confidence < hi)
        if told.any():
            cells.append(f"{lo:.1f}-{min(hi, 1.0):.1f}: {np.mean(right[told]):.0%} of {int(told.sum())}")
    return ", ".join(cells) if cells else "no label told"
