"""``skinframe bench detect``: contact detection by ``heatflow`` and ``heatflow-paper`` (figures, not tests).

For the simulator's ``default`` and ``paper`` presets, on ``configs/forearm.yaml`` with
bang-bang control (so the pump and the valves switch): one run with generated touches
(0.5-20 s, grasp or soft touch, random patches, setpoint changes, sensor noise 0.01 degC,
fixed seeds) and one hour-long run with setpoint changes and no contact. Each run is
simulated once and replayed into every observer, so all see the same run. Reported per
observer: recall per touch duration, false alarms per hour (and those right after a switch
that changed the patch's water, and after any pump or valve switch), median detection
delay from onset, onset-time error, energy against the truth, the label, and the shortest
touch found with 90 % recall; then the least delay possible on the run's grasps (an oracle's,
:mod:`.bound`), and heatflow's test on the same noise. ``heatflow-paper`` gets its fixed threshold from a third,
no-contact calibration run: the lowest giving at most one false alarm per patch and hour.
Then ten-minute grasps on both presets, surface and pipe only (:func:`bench_long_contacts`);
the false alarms of the forearm seen through its pipes alone and the heat flow it is told at
rest (:func:`bench_pipe_only_layout`);
what sensor noise a 1 s touch needs, and the grasp delay at each noise,
the observer's update time against patches, and the prototype's Experiment 2.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
import yaml

from skinframe.cli.plot import PlotUnavailable, pyplot
from skinframe.config.reader import load_layout, parse_layout
from skinframe.config.scenario import TOUCH_RESISTANCE_K_W, load_scenario
from skinframe.engine.skin import Skin
from skinframe.lab.bench.sim import CONFIGS, machine
from skinframe.plugin.schema import defaults
from skinframe.spec import Layout, Scenario, Touch
from skinframe_plugins.heatflow.detector import calibrate_threshold
from skinframe_plugins.heatflow.network import heating as network_heating
from skinframe_plugins.heatflow.observer import reading_noise

from .bound import cover_response, glr_delays, noisy_contacts, oracle_delays, oracle_threshold
from .replay import Recording, Replay, build_observer, record, replay, without_surface
from .scoring import DURATION_BINS_S, SWITCH_WINDOW_S, Score, generate, reliability, score

OBSERVERS = ("heatflow", "heatflow-paper")
PAPER_FALSE_ALARMS_PER_H = 1.0
REST_SETTLED_S = 1800.0  # the pipe twin's baseline has settled by then (three of its time constants)
REST_WINDOW_S = 600.0


def recorded(layout: Layout, scenario: Scenario, duration_s: float) -> Recording:
    """:func:`record`, refusing a run that tripped (its readings are no scenario's any more)."""
    rec = record(layout, scenario, duration_s)
    if rec.trips:
        raise RuntimeError(f"detection run on {layout.skin} tripped: {rec.trips}")
    return rec


def forearm(preset: str, noise_c: float = 0.01) -> Layout:
    """``configs/forearm.yaml`` on a simulator preset, its sensors' noise and resolution both
    ``noise_c``. On the ``paper`` preset the patches get the model a step test identifies there
    (``sim-paper``, as ``configs/paper.yaml``) and the Peltier the wider range that network needs."""
    path = CONFIGS / "forearm.yaml"
    raw = yaml.safe_load(path.read_text())
    raw["devices"]["board1"].update(preset=preset, noise_c=noise_c, quantum_c=noise_c)
    if preset == "paper":
        for loop in raw["loops"].values():
            loop["model"] = "sim-paper"
            loop["peltier"].update(min_c=0, max_c=55)
    return parse_layout(yaml.safe_dump(raw, sort_keys=False), f"{path} (preset {preset})")


def targets_for(preset: str) -> tuple[float, float]:
    return (23.0, 27.0) if preset == "paper" else (26.0, 32.0)


def paper_threshold(registry: Any, rec: Recording, patches: tuple, per_h: float) -> float:
    """The lowest |q| threshold with at most ``per_h`` up-crossings per patch and hour on ``rec``."""
    obs = build_observer(registry, "heatflow-paper", rec.loop, patches, {"threshold_w": 1e9}, rec.layout.tick_s)
    q = np.abs(replay(rec, obs).heat_flow_w[int(60 / rec.layout.tick_s):])  # after a minute of settling
    allowed = per_h * rec.hours * q.shape[1]
    for threshold in np.geomspace(max(q.max(), 1e-9) * 1e-3, max(q.max(), 1e-9) * 1.01, 400):
        above = q > threshold
        crossings = int((above[1:] & ~above[:-1]).sum() + above[0].sum())
        if crossings <= allowed:
            return float(threshold)
    return float(q.max() * 1.01)


def evaluate(registry: Any, kind: str, options: dict[str, Any], patches: tuple[Any, ...], contact: Recording,
             quiet: Recording) -> tuple[Score, Score, float]:
    """Scores of one observer on the contact and the no-contact run, and its median update (ms)."""
    out = []
    update_ms = 0.0
    for rec in (contact, quiet):
        obs = build_observer(registry, kind, rec.loop, patches, options, rec.layout.tick_s)
        r = replay(rec, obs)
        update_ms = max(update_ms, float(np.median(r.update_s)) * 1e3)
        index = {p.name: p.index for p in rec.loop.patches}
        out.append(score(r.events, rec.scenario, rec.hours, len(patches), rec.switch_times(),
                         lambda touch, rec=rec: rec.touch_energy_j(index[touch.patch], touch.onset_s,
                                                                   touch.onset_s + touch.duration_s + 1.0),
                         rec.water_switch_times()))
    return out[0], out[1], update_ms


def report(name: str, contact: Score, quiet: Score, update_ms: float) -> None:
    bins = list(zip(DURATION_BINS_S, DURATION_BINS_S[1:]))
    print(f"  {name}")
    print("    recall by duration   " + " ".join(f"{lo:>4g}-{hi:<4g}" for lo, hi in bins) + "   shortest at 90 %")
    for kind in ("grasp", "touch"):
        cells = []
        for i, (lo, hi) in enumerate(bins):
            r, count = contact.recall(lo, hi + (1e-9 if i == len(bins) - 1 else 0.0), kind)
            cells.append(f"{r:>4.0%}/{count:<3d}" if count else f"{'-':>8}")
        shortest = contact.shortest_detected(kind)
        print(f"    {kind:<20} " + " ".join(cells) + (f"   {shortest:g} s" if np.isfinite(shortest) else "   none"))
    onset = np.array(contact.onset_errors_s) if contact.onset_errors_s else np.array([np.nan])
    energy = np.array(contact.energy_ratio) if contact.energy_ratio else np.array([np.nan])
    labels = np.mean(contact.labels_right) if contact.labels_right else float("nan")
    print(f"    median delay from onset: grasp {contact.median_delay('grasp'):.2f} s (>= 3 s: "
          f"{contact.median_delay('grasp', 3.0):.2f} s), touch {contact.median_delay('touch'):.2f} s; "
          f"onset error median {np.median(onset):+.2f} s (|err| {np.median(np.abs(onset)):.2f} s)")
    right, confidence = np.array(contact.labels_right, dtype=bool), np.array(contact.label_confidence)
    trust = "".join(f", mean confidence {np.mean(confidence[sel]):.2f} when {name}"
                    for name, sel in (("right", right), ("wrong", ~right)) if sel.any())
    print(f"    energy estimated/true median {np.median(energy):.2f} (IQR {np.percentile(energy, 25):.2f}-"
          f"{np.percentile(energy, 75):.2f}); label right {labels:.0%}{trust}")
    if len(confidence):
        print("    label reliability (right / told, by confidence): " + reliability(right, confidence))
    for what, s in (("contact run", contact), ("no-contact run", quiet)):
        print(f"    false alarms, {what}: {s.false_alarms} in {s.hours:.2f} h = {s.false_per_h:.1f}/h for the "
              f"skin, {s.false_per_h / s.patches:.2f}/h per patch; within {SWITCH_WINDOW_S:g} s after a "
              f"switch that changed that patch's water: {s.false_after_water_switch} (after any pump or "
              f"valve switch: {s.false_after_switch})")
    print(f"    observer update: median {update_ms:.3f} ms per tick for {contact.patches} patches")


def bench_presets(registry: Any, quick: bool) -> None:
    duration = 1200.0 if quick else 3600.0
    for preset in ("default", "paper"):
        layout = forearm(preset)
        loop = next(iter(layout.loops.values()))
        start = time.perf_counter()
        contact = recorded(layout, generate(loop, 11, duration, targets_c=targets_for(preset)), duration)
        quiet = recorded(layout, generate(loop, 12, duration, touches=False, targets_c=targets_for(preset)), duration)
        calib = recorded(layout, generate(loop, 13, 1200.0, touches=False, targets_c=targets_for(preset)), 1200.0)
        print(f"\npreset {preset}: {len(contact.scenario.touches)} touches in {duration / 60:.0f} min, "
              f"{duration / 60:.0f} min without contact ({len(quiet.switch_times())} pump/valve switches); "
              f"simulated in {time.perf_counter() - start:.0f} s")
        threshold = paper_threshold(registry, calib, loop.patches, PAPER_FALSE_ALARMS_PER_H)
        runs: list[tuple[str, str, dict[str, Any], tuple[Any, ...]]] = [("heatflow (surface sensors)", "heatflow", {"params": preset}, loop.patches),
                ("heatflow (pipe sensor only)", "heatflow", {"params": preset}, without_surface(loop)),
                (f"heatflow-paper (threshold {threshold:.3g} W)", "heatflow-paper", {"threshold_w": threshold},
                 loop.patches)]
        for name, kind, options, patches in runs:
            report(name, *evaluate(registry, kind, options, patches, contact, quiet))
        delay_bound(registry, contact, preset)


def delay_bound(registry: Any, rec: Recording, preset: str, draws: int = 200,
                min_duration_s: float = 3.0) -> dict[str, np.ndarray]:
    """The least delay any detector could give on the run's grasps of ``min_duration_s`` or
    more (surface sensors): the oracle's (:mod:`.bound`) at the false-alarm rate heatflow is
    set for, and heatflow's test on the same ``draws`` draws of the noise, told the
    no-contact temperature too (what learning it costs is left out). Printed, and returned:
    per test (``oracle``, ``heatflow``), the median delay over the grasps for each draw (s);
    empty if the run has no such grasp."""
    loop, dt = rec.loop, rec.layout.tick_s
    obs = build_observer(registry, "heatflow", loop, loop.patches, {"params": preset}, dt)
    test = next(bank.test for bank in obs.banks if bank.filters.model == "cover")
    per_h, sigma = obs.o["false_alarms_per_h"], reading_noise(obs.o)
    window = int(test.lags.max())
    names = [p.name for p in loop.patches]
    t, contact_w = rec.t, np.array(rec.contact_w)
    rng = np.random.default_rng(31)
    oracle: list[np.ndarray] = []
    glr: list[np.ndarray] = []
    for touch in rec.scenario.touches:
        if touch.label != "grasp" or touch.duration_s < min_duration_s:
            continue
        p, i0 = names.index(touch.patch), int(np.searchsorted(t, touch.onset_s))
        if i0 < 1 or i0 + window >= len(t):
            continue
        heats = network_heating(rec.states[i0], True)
        q = contact_w[i0 - 1:i0 + window, p]
        held = 0.5 * (q[1:] + q[:-1])  # over the tick ending at each reading from the onset on
        mu = cover_response(held, obs.net, heats, dt, sigma)
        step = cover_response(np.ones(window), obs.net, heats, dt, sigma)
        # steps of the skin's sign only: the rate set for both signs, doubled (as heatflow does)
        h = calibrate_threshold(tuple(np.round(step, 12)), tuple(int(j) for j in test.lags), test.min_on,
                                2.0 * per_h, dt)
        data = noisy_contacts(mu, draws, rng)
        for delays, ticks in ((oracle, oracle_delays(mu, oracle_threshold(mu, per_h, dt), data)),
                              (glr, glr_delays(step, test.lags, h, test.min_on, data))):
            delays.append(t[np.minimum(i0 + ticks, len(t) - 1)] - touch.onset_s)
    if not oracle:
        return {}
    print(f"    least delay possible on the {len(oracle)} grasps >= {min_duration_s:g} s (surface; {draws} draws of "
          f"the noise, {per_h:g} false alarm per patch-hour; the median over the grasps, draw by draw):")
    out: dict[str, np.ndarray] = {}
    for key, name, per_grasp in (
            ("oracle", "an oracle told the no-contact cover temperature and each grasp's heat flow", oracle),
            ("heatflow", "heatflow's test told the no-contact temperature (size and onset unknown)", glr)):
        out[key] = medians = np.median(np.array(per_grasp), axis=0)
        print(f"      {name}: {np.mean(medians):.2f} s on average (quartiles {np.percentile(medians, 25):.2f}-"
              f"{np.percentile(medians, 75):.2f} s), under 1.5 s in {np.mean(medians < 1.5 - 1e-9):.0%} of draws")
    return out


LONG_CONTACT_S = 600.0  # ten minutes: the contacts a duration-aware ``safety.contact_limits`` row is for
LONG_ONSET_S = 1200.0  # after the twins' baselines have settled
EARLY_END_S = 10.0  # an end told this much before the true one is early


@dataclasses.dataclass(frozen=True)
class LongContact:
    """What an observer made of one long grasp: the contacts it told overlapping it, how many
    ended early, and the longest stretch the contact flag held (what a contact limit times)."""

    contacts: int
    early_ends: int
    longest_s: float
    onset_error_s: float
    end_error_s: float


def long_contact(rec: Recording, r: Replay, truth: Touch) -> LongContact:
    """Score what an observer made of ``rec`` (``r``) on its long grasp ``truth``."""
    stop = truth.onset_s + truth.duration_s
    told = {e.onset_s: e for e in r.events if e.patch == truth.patch}  # each contact: its end if told
    ends = [e for e in told.values() if e.phase == "end" and e.onset_s <= stop + 5.0
            and e.end_s is not None and e.end_s >= truth.onset_s - 5.0]
    starts = sorted([e.onset_s for e in ends] + [e.onset_s for e in told.values()
                                                  if e.phase == "start" and truth.onset_s - 5.0 <= e.onset_s <= stop])
    i = [p.name for p in rec.loop.patches].index(truth.patch)
    during = (rec.t >= truth.onset_s) & (rec.t <= stop)
    flag = r.contact[during, i]
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], flag.astype(int), [0]]))))[::2]
    longest = float(runs.max() * rec.layout.tick_s) if len(runs) else 0.0
    end_times = [float(e.end_s) for e in sorted(ends, key=lambda e: e.onset_s) if e.end_s is not None]
    return LongContact(len(starts), sum(end < stop - EARLY_END_S for end in end_times), longest,
                       starts[0] - truth.onset_s if starts else float("nan"),
                       end_times[-1] - stop if end_times else float("nan"))


def bench_long_contacts(registry: Any, quick: bool) -> None:
    """Ten-minute grasps on both presets, surface sensors and pipe only: one contact each, or
    how it split. One grasp per run (a different patch, skin temperature and setpoint
    changes per seed), after the baselines have settled."""
    seeds = (41,) if quick else (41, 42, 43)
    print(f"\nten-minute grasps ({len(seeds)} per preset and sensor set; onset at {LONG_ONSET_S:g} s, "
          f"the forearm with bang-bang control and setpoint changes):")
    print(f"  {'preset':<8} {'sensors':<10} {'contacts':>9} {'early ends':>11} {'longest unbroken':>17} "
          f"{'onset error':>12} {'end error':>10}  contact limits")
    for preset in ("default", "paper"):
        layout = forearm(preset)
        loop = next(iter(layout.loops.values()))
        results: dict[str, list[LongContact]] = {"surface": [], "pipe only": []}
        timed: dict[str, bool] = {}  # whether the observer lets the guard time the touched patches' contacts
        for seed in seeds:
            rng = np.random.default_rng(seed)
            patch = loop.patches[int(rng.integers(len(loop.patches)))].name
            truth = Touch(patch, LONG_ONSET_S, LONG_CONTACT_S, round(float(rng.uniform(33.5, 35.0)), 1),
                          TOUCH_RESISTANCE_K_W["grasp"], 0.3, "grasp")
            duration = LONG_ONSET_S + LONG_CONTACT_S + 200.0
            changes = generate(loop, seed, duration, touches=False, targets_c=targets_for(preset)).targets
            rec = recorded(layout, Scenario((truth,), (), changes), duration)
            for sensors, patches in (("surface", loop.patches), ("pipe only", without_surface(loop))):
                obs = build_observer(registry, "heatflow", loop, patches, {"params": preset}, layout.tick_s)
                says = obs.times_contacts()
                timed[sensors] = timed.get(sensors, True) and (
                    says is None or bool(says[[p.name for p in loop.patches].index(patch)]))
                results[sensors].append(long_contact(rec, replay(rec, obs), truth))
        for sensors, got in results.items():
            contacts = "/".join(str(g.contacts) for g in got)
            early = sum(g.early_ends for g in got)
            longest = "/".join(f"{g.longest_s:.0f}" for g in got)
            onset = np.nanmedian([g.onset_error_s for g in got])
            end = np.nanmedian([g.end_error_s for g in got])
            limits = "timed from the contact" if timed[sensors] else "held at all times"
            print(f"  {preset:<8} {sensors:<10} {contacts:>9} {early:>11} {longest + ' s':>17} {onset:>+11.1f}s "
                  f"{end:>+9.1f}s  {limits}")


def pipe_only_forearm(seed: int, noise_c: float) -> Layout:
    """``configs/forearm.yaml`` without its surface sensors (bang-bang then runs on the pipes,
    and switches valves seconds apart near its targets) and without its scenario, the board's
    seed and sensor noise set; its observers are told the default noise."""
    path = CONFIGS / "forearm.yaml"
    raw = yaml.safe_load(path.read_text())
    raw.pop("scenario", None)
    raw["devices"]["board1"].update(seed=seed, noise_c=noise_c)
    for loop in raw["loops"].values():
        for branch in loop["branches"]:
            for patch in branch["patches"]:
                patch["sensors"].pop("surface", None)
    return parse_layout(yaml.safe_dump(raw, sort_keys=False), f"{path} (pipe sensors only, seed {seed})")


@dataclasses.dataclass(frozen=True)
class RestFlow:
    """The heat flow an observer reported on a run with no contact anywhere (W): the mean of
    its size from the warm-up's end to ``settled_s`` and after, and the largest size of one
    patch's median over any ``window_s`` (a bias, not noise)."""

    early_w: float
    late_w: float
    worst_median_w: float

    @classmethod
    def of(cls, t: np.ndarray, flow_w: np.ndarray, warmup_s: float, settled_s: float = REST_SETTLED_S,
           window_s: float = REST_WINDOW_S) -> "RestFlow":
        """From each tick's time since the start ``t`` and the reported flows (ticks x patches)."""
        size = np.abs(flow_w)
        early, late = (t >= warmup_s) & (t < settled_s), t >= settled_s
        starts = np.arange(warmup_s, max(float(t[-1]) - window_s, warmup_s) + 1e-9, window_s)
        medians = [np.median(flow_w[(t >= a) & (t < a + window_s)], axis=0) for a in starts]
        return cls(float(size[early].mean()) if early.any() else float("nan"),
                   float(size[late].mean()) if late.any() else float("nan"),
                   float(np.abs(medians).max()) if medians else float("nan"))


@dataclasses.dataclass(frozen=True)
class PipeOnlyRest:
    """What ``heatflow`` told on :func:`pipe_only_forearm` at rest with setpoint changes: its
    false alarms per patch-hour after its warm-up, the heat flow it reported (:class:`RestFlow`)
    and how many times a valve switched."""

    false_alarms_per_patch_hour: float
    flow: RestFlow
    switches: int


def pipe_only_rest(registry: Any, seed: int, noise_c: float, hours: float = 1.0) -> PipeOnlyRest:
    """Simulate the forearm seen through its pipes alone for ``hours`` without a contact, its
    setpoints changed every 2 to 4 minutes (board seed and scenario from ``seed``), and replay
    it into ``heatflow`` at its defaults."""
    warmup_s = float(defaults(registry.get("observer", "heatflow").schema)["pipe_warmup_s"])
    layout = pipe_only_forearm(seed, noise_c)
    loop = next(iter(layout.loops.values()))
    changes = generate(loop, seed, hours * 3600.0, touches=False).targets
    rec = recorded(layout, Scenario((), (), changes), hours * 3600.0)
    opened = np.array([s.valve_open for s in rec.states], dtype=bool)
    obs = build_observer(registry, "heatflow", loop, loop.patches, {}, layout.tick_s)
    r = replay(rec, obs)
    told = [e for e in r.events if e.phase == "start"]
    return PipeOnlyRest(len(told) / ((rec.hours - warmup_s / 3600) * len(loop.patches)),  # none in the warm-up
                        RestFlow.of(rec.t - rec.t[0], r.heat_flow_w, warmup_s),
                        int(np.count_nonzero((opened[1:] != opened[:-1]).any(axis=1))))


def bench_pipe_only_layout(registry: Any, quick: bool, hours: float = 1.0) -> None:
    """False alarms per patch-hour on a layout seen through the pipes alone, at rest with
    setpoint changes every 2 to 4 minutes, at the told noise and at twice it; and the heat
    flow reported there (:class:`RestFlow`)."""
    seeds = (3,) if quick else (3, 4, 5, 6)
    print(f"\npipe-only forearm (no surface sensors: bang-bang on the pipes), {hours:g} h at rest per seed with "
          f"setpoint changes, heatflow at its default setting of 1 false alarm per patch-hour:")
    for noise_c, what in ((0.01, "noise as told (0.01 degC)"), (0.02, "noise twice as told")):
        runs = [pipe_only_rest(registry, seed, noise_c, hours) for seed in seeds]
        rates = [run.false_alarms_per_patch_hour for run in runs]
        flows = [run.flow for run in runs]
        switches = sum(run.switches for run in runs)
        print(f"  {what:<26} false alarms per patch-hour " + " / ".join(f"{r:.2f}" for r in rates) +
              f" (seeds {'/'.join(str(s) for s in seeds)}; mean {np.mean(rates):.2f}; "
              f"{switches / len(seeds) / hours:.0f} valve switches an hour)")
        print(f"  {'':<26} heat flow reported at rest: mean size {np.mean([f.early_w for f in flows]):.2f} W "
              f"in the first {REST_SETTLED_S / 60:g} min, {np.mean([f.late_w for f in flows]):.2f} W after; one "
              f"patch's {REST_WINDOW_S / 60:g}-minute median up to {max(f.worst_median_w for f in flows):.2f} W")


def bench_noise(registry: Any, quick: bool) -> None:
    """Recall of 1 s touches, and the delay for grasps of 3 s or more, against sensor noise
    (default preset, surface sensors)."""
    print("\nwhat a 1 s contact needs, and what sets the delay (default preset; sensor noise and resolution")
    print("both the value, and the observer told so; 1 s touches only, then the generated durations):")
    print(f"  {'noise degC':>10} {'1 s grasps':>11} {'1 s touches':>12} {'false/h/patch':>14} "
          f"{'grasp >= 3 s, median delay':>28}")
    duration = 900.0 if quick else 1800.0
    for noise in (0.01, 0.005, 0.002, 0.001):
        layout = forearm("default", noise)
        loop = next(iter(layout.loops.values()))
        base = generate(loop, 21, duration)
        touches = tuple(dataclasses.replace(t, duration_s=1.0) for t in base.touches)
        scores = []
        for scenario in (dataclasses.replace(base, touches=touches), base):
            rec = recorded(layout, scenario, duration)
            obs = build_observer(registry, "heatflow", loop, loop.patches, {"noise_c": noise, "quantum_c": noise},
                                 layout.tick_s)
            scores.append(score(replay(rec, obs).events, rec.scenario, rec.hours, len(loop.patches),
                                rec.switch_times()))
        short, mixed = scores
        grasp, touch = short.recall(0.9, 1.1, "grasp")[0], short.recall(0.9, 1.1, "touch")[0]
        print(f"  {noise:>10g} {grasp:>11.0%} {touch:>12.0%} {short.false_per_h / short.patches:>14.2f} "
              f"{mixed.median_delay('grasp', 3.0):>26.2f} s")


def bench_update_time(registry: Any) -> None:
    """Median observer update against patches, once both filters run at their steady gains.

    The pipe-only twin reaches them after three of its baseline's time constants (30 min at
    the default): it is measured with ``pipe_baseline_tau_s`` 120 s, as the surface one, which
    changes what the filters learn, not what a steady update costs. Before, while the twins'
    covariances are still propagated, the update is measured over the same minute with the
    default."""
    from skinframe.lab.bench.sim import scaled_layout
    settled_s = 30.0 + 3 * 120.0  # warm-up, then the baseline's settling: both filters at their steady gains
    print(f"\nobserver update (heatflow, 60 s after the first {settled_s:.0f} s):")
    runs: tuple[tuple[str, bool, dict[str, Any]], ...] = (
        ("surface", False, {}), ("pipe only", True, {"pipe_baseline_tau_s": 120.0}), ("pipe only, first 30 min", True, {}))
    for n in (10, 100, 500):
        layout = parse_layout(scaled_layout(n), f"<{n} patches>")
        loop = next(iter(layout.loops.values()))
        rec = recorded(layout, Scenario(), settled_s + 60.0)
        for label, pipe_only, options in runs:
            obs = build_observer(registry, "heatflow", loop, without_surface(loop) if pipe_only else loop.patches,
                                 options, layout.tick_s)
            times = replay(rec, obs).update_s[int(settled_s / layout.tick_s):]
            print(f"  {n:>4} patches, {label:<23}: median {np.median(times) * 1e3:.3f} ms, "
                  f"p99 {np.percentile(times, 99) * 1e3:.3f} ms")


def experiment2(registry: Any, plot: str | None) -> None:
    """The prototype's Experiment 2 (configs/paper-pipe.yaml), both observers on one run."""
    layout = load_layout(CONFIGS / "paper-pipe.yaml")
    scenario = load_scenario(CONFIGS / "scenarios" / "experiment2.yaml", layout)
    loop = next(iter(layout.loops.values()))
    rec = recorded(layout, scenario, 330.0)
    calib = recorded(layout, dataclasses.replace(scenario, touches=()), 1200.0)
    threshold = paper_threshold(registry, calib, loop.patches, PAPER_FALSE_ALARMS_PER_H)
    print(f"\nexperiment 2 (configs/paper-pipe.yaml, pipe sensor only; heatflow-paper threshold {threshold:.3g} W):")
    for touch in scenario.touches:
        print(f"  truth: {touch.label} at {touch.onset_s:g}-{touch.onset_s + touch.duration_s:g} s, "
              f"{rec.touch_energy_j(0, touch.onset_s, touch.onset_s + touch.duration_s + 1):.1f} J")
    traces = {}
    for kind, options in (("heatflow", {"params": "paper"}), ("heatflow-paper", {"threshold_w": threshold})):
        r = replay(rec, build_observer(registry, kind, loop, loop.patches, options, layout.tick_s))
        traces[kind] = r
        for e in r.events:
            print(f"  {kind}: {e.phase} at {e.t:.1f} s (onset {e.onset_s:.1f} s"
                  + (f", end {e.end_s:.1f} s" if e.end_s is not None else "")
                  + f"), {e.label}, energy {e.energy_j:.2f} J")
        if not r.events:
            print(f"  {kind}: no contact found")
    if plot:
        plot_experiment2(rec, traces, threshold, plot)


def plot_experiment2(rec: Recording, traces: dict, threshold: float, path: str) -> None:
    """The paper's figure: pipe temperature and target above, estimated heat flow below, contacts shaded."""
    try:
        plt = pyplot()
    except PlotUnavailable as exc:
        print(f"plot skipped: {exc}")
        return
    t = rec.t
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True, gridspec_kw={"height_ratios": [2, 1.2, 1.2]})
    axes[0].plot(t, [s.target_c[0] for s in rec.states], ":", color="k", label="command")
    axes[0].plot(t, [s.pipe_c[0] for s in rec.states], "-", color="tab:red", label="pipe")
    axes[0].set_ylabel("temperature (degC)")
    axes[0].legend(loc="upper left")
    for ax, (kind, r) in zip(axes[1:], traces.items()):
        ax.plot(t, r.heat_flow_w[:, 0], color="tab:blue", lw=0.8, label=f"{kind} estimate")
        if kind == "heatflow-paper":
            for sign in (1, -1):
                ax.axhline(sign * threshold, color="tab:gray", ls="--", lw=0.8)
        for e in r.events:
            if e.phase == "end":
                ax.axvspan(e.onset_s, e.end_s, color="tab:orange", alpha=0.3)
        ax.set_ylabel("heat flow (W)")
        ax.legend(loc="upper left")
    for ax in axes:
        for touch in rec.scenario.touches:
            ax.axvspan(touch.onset_s, touch.onset_s + touch.duration_s, color="tab:green", alpha=0.25)
    axes[-1].set_xlabel("time (s); green: true contact, orange: detected contact")
    fig.tight_layout()
    fig.savefig(path)
    print(f"figure written to {path}")


def run(quick: bool = False, plot: str | None = None) -> int:
    """Print every figure; ``plot``: also draw Experiment 2."""
    print(f"machine: {machine()}")
    registry = Skin(load_layout(CONFIGS / "forearm.yaml")).plugins.registry
    start = time.perf_counter()
    bench_presets(registry, quick)
    bench_long_contacts(registry, quick)
    bench_pipe_only_layout(registry, quick)
    bench_noise(registry, quick)
    bench_update_time(registry)
    experiment2(registry, plot)
    print(f"\nbench detect: {time.perf_counter() - start:.0f} s wall")
    return 0
