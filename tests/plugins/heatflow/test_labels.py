"""``heatflow``'s labels on generated sets of contacts: right, and as sure as they are right."""

from __future__ import annotations

import numpy as np
import pytest

from skinframe.config.reader import load_layout, parse_layout
from skinframe.engine.skin import Skin
from skinframe.lab.bench.detect import targets_for
from skinframe.lab.bench.replay import build_observer, record, replay
from skinframe.lab.bench.scoring import CONFIDENCE_BINS, generate, reliability, score
from tests.helpers.common import CONFIGS, ONE_PATCH

MIN_PER_BIN = 10  # a bin's rate right is judged on at least this many labels


@pytest.mark.slow
@pytest.mark.parametrize(("preset", "seed", "least_right"), [("paper", 27, 0.95), ("default", 28, 0.8)])
def test_labels_are_right_and_their_confidence_is_calibrated_on_a_generated_set(preset, seed, least_right):
    """An hour of generated grasps and soft touches (0.5 to 20 s, one at a time, skin 33 to
    35 degC, setpoint changes) on one patch with a surface sensor, on each simulator preset.
    The labels are mostly right, and their confidence says how often: over all labels and in
    every bin of confidence that holds enough of them, the share right is within 10 points of
    the confidence told. On the prototype's network every grasp was right but told at 0.73 to
    0.85 (its conductance from the distance to the boundary alone). Through the default
    network's 200 J/K cover a contact of a few seconds moves the cover by less than the noise
    for its timing to show: a short firm grasp and a longer light touch of its energy fit
    alike, and those labels are guesses (told as such, near 0.5)."""
    layout = load_layout(CONFIGS / "paper.yaml") if preset == "paper" else parse_layout(ONE_PATCH, "<one patch>")
    loop = next(iter(layout.loops.values()))
    scenario = generate(loop, seed, 3600.0, targets_c=targets_for(preset))  # the bench's ranges per preset
    rec = record(layout, scenario, 3600.0)
    obs = build_observer(Skin(layout).plugins.registry, "heatflow", loop, loop.patches, {"params": preset},
                         layout.tick_s)
    got = score(replay(rec, obs).events, scenario, rec.hours, len(loop.patches), rec.switch_times())
    right, confidence = np.array(got.labels_right), np.array(got.label_confidence)
    told = reliability(right, confidence)
    assert len(right) >= 30, told
    assert right.mean() >= least_right, told
    assert abs(right.mean() - confidence.mean()) <= 0.10, told
    for lo, hi in zip(CONFIDENCE_BINS, CONFIDENCE_BINS[1:]):
        held = (confidence >= lo) & (confidence < hi)
        if np.count_nonzero(held) >= MIN_PER_BIN:
            assert abs(right[held].mean() - confidence[held].mean()) <= 0.10, told
