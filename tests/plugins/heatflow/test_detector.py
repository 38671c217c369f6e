"""The GLR onset test and its calibration, and the contact segments (level, change, end)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from skinframe_plugins.heatflow.detector import (
    GlrDetector,
    Nuisance,
    alarm_count,
    calibrate_threshold,
    glr_statistic,
    onset_lags,
    signature_matrix,
)
from skinframe_plugins.heatflow.kalman import FilterDesign, KalmanBank
from skinframe_plugins.heatflow.network import PatchNetwork
from skinframe_plugins.heatflow.segments import ContactSegments
from skinframe_plugins.sim.presets import PRESETS

DT = 0.1


def twin_signatures():
    net = PatchNetwork.from_params(PRESETS["default"])
    bank = KalmanBank("cover", net, FilterDesign(0.0104, 200 * (1 / 120) ** 2 * 0.0104 * DT ** 0.5, 1e-4, DT), 1, 22)
    d = bank.discrete(True, 0.0)
    return d.signature, d.frozen_signature


@pytest.mark.slow
def test_threshold_gives_the_false_alarm_rate_it_was_set_for_on_white_noise():
    signature, _ = twin_signatures()
    lags = onset_lags(150)
    setting = 20.0
    h = calibrate_threshold(tuple(np.round(signature, 12)), tuple(int(j) for j in lags), 2, setting, DT)
    rng = np.random.default_rng(99)  # other noise than the calibration's
    w = signature_matrix(signature, lags)
    stat = glr_statistic(rng.standard_normal((20000 + w.shape[0] - 1, 100)), w, (w ** 2).sum(axis=0))
    hours = stat.size * DT / 3600
    rate = alarm_count(stat, h, 2, w.shape[0]) / hours
    assert setting / 1.5 < rate < setting * 1.5
    assert calibrate_threshold(tuple(np.round(signature, 12)), tuple(int(j) for j in lags), 2, 0.1, DT) > h


def test_a_test_that_takes_steps_of_one_sign_only_keeps_the_rate_it_was_set_for():
    """Where the skin's side is known a step of the other sign is set aside, so the test runs
    at a lower threshold (set for twice the rate) and still gives the rate it was set for."""
    signature, _ = twin_signatures()
    lags = onset_lags(150)
    setting, channels, ticks = 20.0, 100, 20000
    key = (tuple(np.round(signature, 12)), tuple(int(j) for j in lags), 2)
    h, h_signed = calibrate_threshold(*key, setting, DT), calibrate_threshold(*key, 2 * setting, DT)
    assert h_signed < h
    det = GlrDetector(signature, lags, h, 2, channels, h_signed)
    rng = np.random.default_rng(7)
    everyone = np.ones(channels, dtype=bool)
    alarms = 0
    for _ in range(ticks):
        alarm = det.update(rng.standard_normal(channels), everyone, signed=everyone)
        alarms += int((alarm.fired & (alarm.theta_w > 0)).sum())
        det.clear(alarm.fired)
    rate = alarms / (channels * ticks * DT / 3600)
    assert setting / 1.5 < rate < setting * 1.5


@pytest.mark.slow
def test_learnt_scales_bring_a_slow_misfit_back_to_the_rate_set():
    """Innovations of unit variance whose power sits at low frequencies (a model misfit that
    is slow, as the pipe model's water) make the test fire far more often than set; once it
    has learnt each lag's output variance at rest, it gives about the rate set again."""
    signature, _ = twin_signatures()
    lags = onset_lags(150)
    setting, channels, ticks = 20.0, 100, 30000
    h = calibrate_threshold(tuple(np.round(signature, 12)), tuple(int(j) for j in lags), 2, setting, DT)
    rng = np.random.default_rng(11)
    white = rng.standard_normal((ticks, channels))
    slow = np.zeros_like(white)
    for k in range(1, ticks):  # AR(1), 0.9: unit variance, a fifth of it within the test's lags
        slow[k] = 0.9 * slow[k - 1] + np.sqrt(1 - 0.81) * white[k]

    def rate(learn: bool) -> float:
        """Alarms per channel-hour: without learning over the second half of the ticks only;
        learning, after the first half (five time constants of the scales)."""
        det = GlrDetector(signature, lags, h, 2, channels)
        alarms = 0
        for k in range(0 if learn else ticks // 2, ticks):
            alarm = det.update(slow[k], np.ones(channels, dtype=bool))
            if learn:
                det.learn_scale(np.ones(channels, dtype=bool), DT / 300.0)
            if k >= ticks // 2:
                alarms += int(alarm.fired.sum())
            det.clear(alarm.fired)
        return alarms / (channels * ticks / 2 * DT / 3600)

    assert rate(False) > 5 * setting
    assert setting / 3 < rate(True) < 2 * setting


def test_the_test_finds_a_step_its_size_and_its_onset():
    signature, _ = twin_signatures()
    lags = onset_lags(150)
    det = GlrDetector(signature, lags, 12.0, 2, 1)
    rng = np.random.default_rng(3)
    onset, theta = 300, 2.0
    for k in range(600):
        age = k - onset
        e = rng.standard_normal(1) + (theta * signature[age] if age >= 0 else 0.0)
        alarm = det.update(e, np.ones(1, dtype=bool))
        if alarm.fired[0]:
            break
    assert onset < k < onset + 30
    assert abs((k - alarm.lag[0] + 1) - onset) <= 5
    assert alarm.theta_w[0] == np.clip(alarm.theta_w[0], 0.5 * theta, 2.0 * theta)


def test_a_nuisance_of_unknown_size_is_projected_out_and_a_step_on_it_still_found():
    """The pipe model's cover error at a valve closing leaves a known shape of unknown size in
    the innovations for a minute or more: projected out, it is no contact; a grasp then is."""
    signature, _ = twin_signatures()
    lags = onset_lags(150)
    m = int(lags.max())
    nu = np.exp(-np.arange(3000) / 400.0) * 3.0  # a slow decay, like a pipe relaxing to its cover
    windows = np.lib.stride_tricks.sliding_window_view(np.concatenate([np.zeros(m), nu, np.zeros(m)]), m)
    rng = np.random.default_rng(8)
    h, channels, onset = 12.0, 2, 400

    def first_alarm(with_step: bool, projected: bool) -> int | None:
        det = GlrDetector(signature, lags, h, 2, channels)
        for k in range(900):
            e = rng.standard_normal(channels) + 0.5 * nu[k]  # the nuisance from tick 0, on both channels
            if with_step and k >= onset:
                e += 2.0 * signature[k - onset]
            rows = np.arange(channels)
            nuisance = Nuisance(rows, windows[np.full(channels, k) + 1]) if projected else None
            if det.update(e, np.ones(channels, dtype=bool), nuisance=nuisance).fired.any():
                return k
        return None

    assert first_alarm(False, projected=False) is not None  # read as a contact when not projected
    assert first_alarm(False, projected=True) is None
    found = first_alarm(True, projected=True)
    assert found is not None and onset < found < onset + 40


def test_a_switch_soon_after_another_takes_the_first_ones_error_out_of_the_window_and_raises_no_alarm():
    """Valves switching seconds apart (bang-bang near its targets): the first switch's shape is
    projected out until the second, whose own shape is projected from then on. What the first
    left in the window must go with it (fitted, at the second switch), or it reads as a step."""
    signature, _ = twin_signatures()
    lags = onset_lags(150)
    m = int(lags.max())
    nu = np.exp(-np.arange(3000) / 400.0) * 3.0
    windows = np.lib.stride_tricks.sliding_window_view(np.concatenate([np.zeros(m), nu, np.zeros(m)]), m)
    h, channels, second = 12.0, 4, 120

    def alarms(fitted: bool, seed: int) -> int:
        rng = np.random.default_rng(seed)
        det = GlrDetector(signature, lags, h, 2, channels)
        rows, count = np.arange(channels), 0
        for k in range(second + 300):
            since = k if k < second else k - second  # the last switch's age
            e = rng.standard_normal(channels) + (1.5 * nu[k] if k < second else -1.0 * nu[since])
            if k == second and fitted:
                det.fit_out(np.ones(channels, dtype=bool))
            count += int(det.update(e, np.ones(channels, dtype=bool),
                                    nuisance=Nuisance(rows, windows[np.full(channels, since) + 1])).fired.sum())
        return count

    assert sum(alarms(False, seed) for seed in range(3)) > 0  # the first switch's error, no longer projected
    assert sum(alarms(True, seed) for seed in range(3)) == 0


def test_the_test_says_how_much_of_each_innovation_its_nuisance_explains():
    """What the spread of the innovations at rest is learnt from: a switch's cover error is no
    noise. The fitted nuisance's newest value, on the rows that have one; None without any."""
    signature, _ = twin_signatures()
    lags = onset_lags(150)
    m = int(lags.max())
    nu = np.exp(-np.arange(3000) / 400.0) * 3.0
    windows = np.lib.stride_tricks.sliding_window_view(np.concatenate([np.zeros(m), nu, np.zeros(m)]), m)
    det = GlrDetector(signature, lags, 12.0, 2, 3)
    rng = np.random.default_rng(3)
    for k in range(200):
        e = 0.05 * rng.standard_normal(3) + np.array([2.0, 0.0, 0.0]) * nu[k]
        det.update(e, np.ones(3, dtype=bool), nuisance=Nuisance(np.array([0, 1]), windows[np.full(2, k) + 1]))
        assert det.explained is not None and det.explained[2] == 0.0  # a row without a nuisance: nothing explained
    assert det.explained[0] == pytest.approx(2.0 * nu[199], rel=0.02)  # its size fitted on the window
    assert abs(det.explained[1]) < 0.01 * nu[199]
    det.update(np.zeros(3), np.ones(3, dtype=bool))
    assert det.explained is None


def run_segments(level_w: list[tuple[int, float]], ticks: int, seed: int = 4, across_k: float | None = None,
                 skin_spread_c: float = 0.0):
    """Innovations of a frozen twin for a piecewise-constant contact level starting at tick 100
    (the test is told of the onset there), through ContactSegments. With ``across_k`` (skin
    less cover, the skin known to ``skin_spread_c``), the odds of a grasp when the contact ends too."""
    _, frozen = twin_signatures()
    lags = onset_lags(600, count=24)
    seg = ContactSegments(frozen, lags, 12.0, 2, 1, end_hold=15)  # the observer's: confirm_s of 1.5 s
    rng = np.random.default_rng(seed)
    out: list = []
    steps = [(tick, level - (level_w[i - 1][1] if i else 0.0)) for i, (tick, level) in enumerate(level_w)]
    known: list[tuple[int, float]] = []  # what the twin has been told: closed segments
    last = len(frozen) - 1  # settled by then: the segments hold it from there on, as here
    for k in range(ticks):
        e = rng.standard_normal() + sum(d * frozen[min(k - tick, last)] for tick, d in steps if k >= tick) \
            - sum(d * frozen[min(k - tick, last)] for tick, d in known if k >= tick)
        seg.record(np.array([e]))
        if k == 110:
            seg.start(np.ones(1, dtype=bool), k, np.array([11]))
            continue
        if not seg.active[0]:
            continue
        p = seg.update(k, np.array([e]))
        if p.changed[0] or p.ended[0]:
            out.append(("end" if p.ended[0] else "change", k - p.lag[0], p.before_w[0], p.after_w[0]))
            if p.ended[0] and across_k is not None:
                sign = float(np.sign(p.before_w[0]))
                out.append(("odds", seg.grasp_probability(0, k, int(p.lag[0]), sign, 150, 600, across_k, 0.25,
                                                            skin_spread_c)))
            if p.ended[0]:
                seg.stop(p.ended)
                break
            # the twin is told of the closed segment; the innovations kept follow suit
            known += [(int(seg.onset_tick[0]), p.before_w[0]), (k - int(p.lag[0]) + 1, -p.before_w[0])]
            seg.change(p.changed, k, p.lag, p.before_w)
        out.append(("level", k, seg.theta_w[0], seg.theta_std_w[0])) if k % 100 == 0 else None
    return out


def test_segments_fit_the_level_and_find_the_end():
    out = run_segments([(100, 3.0), (400, 0.0)], 900)
    ends = [o for o in out if o[0] == "end"]
    assert len(ends) == 1
    _, at, before, _ = ends[0]
    assert abs(at - 400) <= 10 and abs(before - 3.0) < 0.3
    levels = [o for o in out if o[0] == "level" and o[1] == 300]
    assert levels and abs(levels[0][2] - 3.0) < 0.3 and levels[0][3] < 0.2


def test_segments_follow_a_grip_that_tightens_then_find_its_end():
    out = run_segments([(100, 3.0), (350, 6.0), (600, 0.0)], 1100)
    kinds = [o[0] for o in out if o[0] in ("change", "end")]
    assert kinds[0] == "change" and kinds[-1] == "end" and kinds.count("end") == 1
    change = next(o for o in out if o[0] == "change")
    assert abs(change[1] - 350) <= 15 and abs(change[2] - 3.0) < 0.3 and change[3] > 4.0  # later changes refine it
    end = next(o for o in out if o[0] == "end")
    assert abs(end[1] - 600) <= 10 and abs(end[2] - 6.0) < 0.5


@pytest.mark.slow
def test_segments_follow_a_contact_that_decays_for_ten_minutes_and_end_once_at_its_end():
    """A grasp's heat flow falls as the cover warms: here from 3 W to 1.1 W over 6000 ticks,
    then it stops. A level fitted since long before runs high for the last seconds, and with
    the noise "ended" came over its threshold for a tick or two: it ended the contact in
    mid-grasp (at tick 5370). An end must hold for 15 ticks, and the one end is the true one."""
    decay = [(100 + 20 * i, 3.0 * math.exp(-20 * i / 6000)) for i in range(300)]
    for seed in (4, 5):
        out = run_segments(decay + [(6100, 0.0)], 6700, seed=seed)
        ends = [o for o in out if o[0] == "end"]
        assert len(ends) == 1 and abs(ends[0][1] - 6100) <= 10, ends
        assert ends[0][2] == pytest.approx(3.0 * math.exp(-1), rel=0.1)  # the level it ended from


def test_the_odds_of_a_grasp_are_right_mostly_and_unsure_when_wrong():
    """Contacts of 0.1-5 W and 0.5-15 s, 4 K across them, the boundary at 0.25 W/K (1 W):
    the odds give the right label most of the time, and are less sure when they are wrong
    (through a 200 J/K cover a short firm grasp and a long light touch of the same energy
    fit nearly alike). A long firm grasp is sure."""
    def odds(levels: list[tuple[int, float]], seed: int) -> float:
        got = [o[1] for o in run_segments(levels, 1500, seed, across_k=4.0) if o[0] == "odds"]
        assert len(got) == 1
        return got[0]

    assert min(odds([(100, 3.0), (200, 0.0)], seed) for seed in range(3)) > 0.9
    rng = np.random.default_rng(1)
    right, confidence = [], []
    for seed in range(60):
        level = float(np.exp(rng.uniform(np.log(0.1), np.log(5.0))))
        ticks = int(np.exp(rng.uniform(np.log(5), np.log(150))))
        p = odds([(100, level), (100 + ticks, 0.0)], seed)
        right.append((p >= 0.5) == (level >= 1.0))
        confidence.append(max(p, 1.0 - p))
    right_, confidence_ = np.array(right), np.array(confidence)
    assert right_.mean() >= 0.7
    assert confidence_[~right_].mean() < confidence_[right_].mean() - 0.1


def test_the_odds_of_a_grasp_just_over_the_boundary_allow_for_the_skins_spread():
    """A firm contact of 300 ticks, 1.3 times the boundary's heat (4 K across, 1 W): its level
    is known well, so the odds are sure of a grasp if the skin's temperature is; with the skin
    known only to 2 K of those 4, the conductance is known to half itself, and they are not."""
    def odds(spread_c: float) -> float:
        got = [o[1] for o in run_segments([(100, 1.3), (400, 0.0)], 900, 2, across_k=4.0, skin_spread_c=spread_c)
               if o[0] == "odds"]
        assert len(got) == 1
        return got[0]

    assert odds(0.0) > 0.95
    assert 0.55 < odds(2.0) < 0.85


def test_onset_lags_start_at_three_ticks_and_reach_the_window():
    lags = onset_lags(150)
    assert lags[0] == 3 and lags[-1] == 150 and np.all(np.diff(lags) > 0)
