"""How soon the heat-flow test can find a contact on a patch, from its physics alone.

A hand pressed on a cover at rest at its target draws heat through its contact
conductance ``G``: at first ``G (skin - target)``, then less as the cover warms towards the
skin, down to what the cover passes on to its pipe and to ambient (the network's
``g_cover + g_cover_amb``; the water is taken to hold the pipe). On the prototype's cover,
whose capacity is small, most of a grasp's heat comes in its first second.

The test (:class:`.detector.GlrDetector`) reads innovations of unit spread at the stated
noise; a heat flow ``q`` moves them along its signature (the innovations' response to a
step of one watt), so the contact's are the signature's increments convolved with ``q``.
Without noise, the test's statistic on those innovations is what it is expected to read;
the contact is expected to be found once that is over the threshold (for a known skin
side) for ``min_on`` ticks. Where a patch's sensors see contact only faintly (the pipe
alone, behind the cover; noisy readings; a target near skin temperature) that takes long,
and shorter contacts go unseen: the observer says so once, at start-up.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from skinframe.config.scenario import TOUCH_RESISTANCE_K_W

from .detector import GlrDetector
from .network import PatchNetwork

GRASP_W_K = 1.0 / TOUCH_RESISTANCE_K_W["grasp"]
"""Contact conductance of a firm grasp (W/K), as the simulator's scenarios take it."""

TOUCH_W_K = 1.0 / TOUCH_RESISTANCE_K_W["touch"]
"""Contact conductance of a light touch (W/K), the same."""


def contact_heat_w(net: PatchNetwork, conductance_w_k: float, across_k: float, tick_s: float, ticks: int,
                   heating: bool = True) -> np.ndarray:
    """Heat flow (W) into a cover at rest, per tick from the onset (at each tick's middle),
    of a contact of ``conductance_w_k`` with the skin ``across_k`` warmer than the cover
    (negative: cooler); the pipe held where it was."""
    g_rest = net.g_cover[0 if heating else 1] + net.g_cover_amb
    total = conductance_w_k + g_rest
    t = (np.arange(ticks) + 0.5) * tick_s
    warmed = conductance_w_k / total * (1.0 - np.exp(-t * total / net.c_cover))  # the share of across_k it took
    return conductance_w_k * across_k * (1.0 - warmed)


def expected_statistic(test: GlrDetector, heat_w: np.ndarray) -> np.ndarray:
    """The test's statistic without noise, per tick from the onset of a contact whose heat
    flow is ``heat_w`` (W per tick from the onset, :func:`contact_heat_w`; as far as the
    signature reaches). It grows with the square of the heat: a contact ``c`` times as warm
    reads ``c^2`` times as much."""
    m, n = test.m, min(len(heat_w), len(test.signature))
    impulse = np.diff(np.asarray(test.signature[:n], dtype=float), prepend=0.0)  # the response to one tick's watt
    innovations = np.convolve(impulse, np.asarray(heat_w[:n], dtype=float))[:n]
    # every tick's window (oldest first, zeros before the onset), through the test's filters at once
    windows = np.lib.stride_tricks.sliding_window_view(np.concatenate([np.zeros(m - 1), innovations]), m)
    outputs = windows @ np.asarray(test.w, dtype=float)
    return 0.5 * np.max(outputs ** 2 / np.asarray(test.energy, dtype=float), axis=1)


def expected_delays_s(test: GlrDetector, statistic: np.ndarray, scale: np.ndarray, tick_s: float) -> np.ndarray:
    """Per entry of ``scale``: the expected time (s) from the onset to detection of the
    contact whose statistic (:func:`expected_statistic`) is ``scale`` times ``statistic``
    in amplitude, once it has held over the threshold (for a known skin side) for
    ``min_on`` ticks; infinity if it does not within the statistic's ticks."""
    scale = np.atleast_1d(np.asarray(scale, dtype=float))
    above = (scale[:, None] ** 2) * statistic[None, :] > test.h_signed
    held = np.lib.stride_tricks.sliding_window_view(above, test.min_on, axis=1).all(axis=2) if test.min_on > 1 \
        else above
    first = np.argmax(held, axis=1)
    return np.where(held.any(axis=1), (first + test.min_on) * tick_s, np.inf)


def expected_delay_s(test: GlrDetector, heat_w: np.ndarray, tick_s: float) -> float:
    """Expected time (s) from the onset of a contact whose heat flow is ``heat_w`` to its
    detection by ``test`` (:func:`expected_delays_s`), or infinity."""
    return float(expected_delays_s(test, expected_statistic(test, heat_w), np.ones(1), tick_s)[0])


def poor_patch_warnings(names: Sequence[str], sensors: str, test: GlrDetector, net: PatchNetwork, tick_s: float,
                        targets_c: np.ndarray, skin_c: float, poor_delay_s: float) -> list[tuple[str, str]]:
    """``(name, sentence)`` for each of a bank's patches on which a firm grasp at its target
    is expected to take longer than ``poor_delay_s`` to be found: how late it and a light
    touch are found, and what would help. One statistic per contact and mode for the bank:
    a patch's scales with its skin-to-target difference."""
    targets_c = np.asarray(targets_c, dtype=float)
    across = skin_c - targets_c
    heating = targets_c >= net.ambient_c
    ticks = test.m
    grasp, touch = np.full(len(names), np.inf), np.full(len(names), np.inf)
    for mode in (True, False):
        rows = np.flatnonzero(heating == mode)
        if len(rows):
            for delays, conductance in ((grasp, GRASP_W_K), (touch, TOUCH_W_K)):
                unit = expected_statistic(test, contact_heat_w(net, conductance, 1.0, tick_s, ticks, mode))
                delays[rows] = expected_delays_s(test, unit, across[rows], tick_s)
    window_s = ticks * tick_s
    remedies = "quieter readings (noise_c) or a target further from skin temperature would shorten that"
    remedies = ("A surface sensor on the patch, " + remedies) if sensors != "surface sensor" else remedies.capitalize()
    # seen through the pipe, a contact of minutes comes out in pieces with gaps of minutes (the
    # step model's signature does not follow a grasp's): the guard does not time it
    long_contacts = ("" if sensors == "surface sensor" else
                     ". A contact of minutes may also be told in pieces or end early, so the safety guard does not "
                     "time this patch's contacts: it holds it to every safety.contact_limits row at all times")
    out = []
    for j in np.flatnonzero(grasp > poor_delay_s):
        found = (f"is expected to be found about {_seconds(grasp[j])} after it begins" if math.isfinite(grasp[j])
                 else f"is not expected to be found within the test's window of {window_s:.0f} s")
        light = (f"a light touch after about {_seconds(touch[j])}" if math.isfinite(touch[j])
                 else "a light touch not at all")
        out.append((names[j], f"patch '{names[j]}' ({sensors}): a firm grasp (skin at {skin_c:g} degC, the cover at "
                              f"its target of {targets_c[j]:g}) {found}, {light}; a contact that ends sooner brings "
                              f"less heat and may go unseen. {remedies}{long_contacts}"))
    return out


def _seconds(s: float) -> str:
    return f"{s:.1f} s" if s < 10 else f"{s:.0f} s"
