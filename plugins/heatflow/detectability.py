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


def expected_delay_s(test: GlrDetector, heat_w: np.ndarray, tick_s: float) -> float:
    """Expected time (s) from the onset of a contact whose heat flow is ``heat_w`` (W per
    tick from the onset, :func:`contact_heat_w`) to its detection by ``test``, or infinity
    if it is not found within ``len(heat_w)`` ticks (nor the signature's length)."""
    m, n = test.m, min(len(heat_w), len(test.signature))
    impulse = np.diff(np.asarray(test.signature[:n], dtype=float), prepend=0.0)  # the response to one tick's watt
    innovations = np.convolve(impulse, heat_w[:n])[:n]
    filters = np.asarray(test.w, dtype=float)
    energy = np.asarray(test.energy, dtype=float)
    held = 0
    for ticks in range(1, n + 1):
        window = np.zeros(m)
        seen = innovations[max(0, ticks - m): ticks]
        window[m - len(seen):] = seen
        llr = 0.5 * float(np.max((window @ filters) ** 2 / energy))
        held = held + 1 if llr > test.h_signed else 0
        if held >= test.min_on:
            return ticks * tick_s
    return math.inf


def poor_patch_warning(name: str, sensors: str, test: GlrDetector, net: PatchNetwork, tick_s: float,
                       target_c: float, skin_c: float, poor_delay_s: float) -> str | None:
    """A sentence for a patch on which a firm grasp at its target is expected to take longer
    than ``poor_delay_s`` to be found (None where it is not): how late it and a light touch
    are found, and what would help."""
    across = skin_c - target_c
    heating = target_c >= net.ambient_c
    ticks = test.m
    grasp = expected_delay_s(test, contact_heat_w(net, GRASP_W_K, across, tick_s, ticks, heating), tick_s)
    if grasp <= poor_delay_s:
        return None
    window_s = ticks * tick_s
    found = (f"is expected to be found about {_seconds(grasp)} after it begins" if math.isfinite(grasp)
             else f"is not expected to be found within the test's window of {window_s:.0f} s")
    touch = expected_delay_s(test, contact_heat_w(net, TOUCH_W_K, across, tick_s, ticks, heating), tick_s)
    light = f"a light touch after about {_seconds(touch)}" if math.isfinite(touch) else "a light touch not at all"
    remedies = "quieter readings (noise_c) or a target further from skin temperature would shorten that"
    remedies = ("A surface sensor on the patch, " + remedies) if sensors != "surface sensor" else remedies.capitalize()
    return (f"patch '{name}' ({sensors}): a firm grasp (skin at {skin_c:g} degC, the cover at its target of "
            f"{target_c:g}) {found}, {light}; a contact that ends sooner brings less heat and may go unseen. "
            f"{remedies}")


def _seconds(s: float) -> str:
    return f"{s:.1f} s" if s < 10 else f"{s:.0f} s"
