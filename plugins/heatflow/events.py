"""Contact events: onset, end, energy, peak and mean heat flow, the label and its confidence.

An end's peak is at least its mean (a level fitted on a contact's first few ticks is known
too roughly to be its peak, and the observer leaves it out).

Label: a grasp is firm contact of a large area, a touch light contact of a fingertip; what
separates them physically is the contact conductance, the heat flow per kelvin between
skin and cover. It is estimated as ``|mean heat flow| / |skin_c - cover temperature|``
(energy over duration, so a short contact is not judged by a filtered peak); at or above
``grasp_w_k`` the contact is a ``grasp``. The confidence is how likely the conductance is on
the side of the boundary it was found on, for an estimate whose logarithm is off by a normal
error of ``spread``: where the observer knows how well it found the heat flow (a peak with its
std) and allows for a skin warmer or cooler than ``skin_c`` by ``skin_spread_c``, the spread
is that (:func:`conductance_spread`); where it cannot know it (through the pipe alone, where
the heat flow is the water model's view of the contact) the confidence is 0.5; where it was not
told, a spread that gives 0.9 at a factor 3 from the boundary (:data:`UNKNOWN_SPREAD`).
A contact longer than a few tens of seconds, or of several levels, on a patch with a surface
sensor is labelled on its end by its peak across the difference at its onset: a long grasp on a thin cover warms it to skin
temperature, and its heat flow falls to a fraction of its start, so neither its mean nor the
difference at its end says how firm it was.
Where the observer has weighed the odds of a grasp against a touch over the contact's
possible timings (a contact of one level, with a surface sensor), the end event's label and
confidence are those odds instead: a short firm grasp and a long light touch of the same
energy look nearly alike through a thick cover, and the confidence then says so.
"""

from __future__ import annotations

import math

from scipy.special import ndtr

from skinframe.events.bus import ContactEvent

UNKNOWN_SPREAD = math.log(3.0) / 1.2816  # a factor 3 from the boundary gives 0.9 (1.2816: the normal's 90 % point)


def across_contact_k(cover_c: float, skin_c: float) -> float:
    """The temperature difference across a contact that the label divides by: at least 1 K
    (a cover near skin temperature would make any heat flow a grasp), 10 K if the cover's
    temperature is unknown."""
    return max(abs(skin_c - cover_c), 1.0) if math.isfinite(cover_c) else 10.0


def conductance_spread(heat_w: float, heat_std_w: float | None, difference_k: float, skin_spread_c: float) -> float:
    """The std of the logarithm of a conductance estimated as ``heat_w`` (known to
    ``heat_std_w``; None: not known how well, :data:`UNKNOWN_SPREAD`; infinite: not at all)
    across ``difference_k``, the skin's temperature known to ``skin_spread_c``."""
    relative_heat = UNKNOWN_SPREAD if heat_std_w is None else heat_std_w / max(abs(heat_w), 1e-9)
    return math.hypot(relative_heat, skin_spread_c / max(difference_k, 1e-9))


def label_of(heat_w: float, cover_c: float, skin_c: float, grasp_w_k: float,
             spread: float = UNKNOWN_SPREAD) -> tuple[str, float]:
    """(label, confidence) from a heat flow and the temperature difference across the contact,
    the conductance's logarithm known to ``spread``."""
    difference = across_contact_k(cover_c, skin_c)
    conductance = max(abs(heat_w) / difference, 1e-9)
    distance = math.log(conductance / grasp_w_k)
    confidence = float(ndtr(abs(distance) / max(spread, 1e-9)))
    return ("grasp" if distance >= 0 else "touch"), round(confidence, 3)


def contact_event(patch: str, phase: str, t: float, onset_s: float, end_s: float | None, peak_w: float,
                  energy_j: float, cover_c: float, skin_c: float, grasp_w_k: float,
                  certain: bool = True, grasp_probability: float | None = None,
                  onset_cover_c: float | None = None, peak_std_w: float | None = None,
                  mean_std_w: float | None = None, skin_spread_c: float = 0.0) -> ContactEvent:
    """A contact event with its mean heat flow, label and confidence (0 when not ``certain``).
    Where the observer weighed how likely the contact is a grasp (``grasp_probability``), the
    label and confidence are that; on an end given the cover's temperature at the onset
    (``onset_cover_c``), from the peak (known to ``peak_std_w``) across the difference then,
    allowing for ``skin_spread_c``; otherwise from the mean heat flow (known to ``mean_std_w``)
    across the difference now (:func:`label_of`; each std as :func:`conductance_spread` takes it)."""
    duration = max((end_s if end_s is not None else t) - onset_s, 1e-3)
    mean = energy_j / duration
    if end_s is not None and abs(mean) > abs(peak_w):  # the heat flow reached its mean at least once
        peak_w = math.copysign(abs(mean), peak_w if peak_w else mean)
    if grasp_probability is not None and math.isfinite(grasp_probability):
        label = "grasp" if grasp_probability >= 0.5 else "touch"
        confidence = round(max(grasp_probability, 1.0 - grasp_probability), 3)
    elif onset_cover_c is not None and math.isfinite(onset_cover_c):
        spread = conductance_spread(peak_w, peak_std_w, across_contact_k(onset_cover_c, skin_c), skin_spread_c)
        label, confidence = label_of(peak_w, onset_cover_c, skin_c, grasp_w_k, spread)
    else:
        spread = conductance_spread(mean, mean_std_w, across_contact_k(cover_c, skin_c), skin_spread_c)
        label, confidence = label_of(mean, cover_c, skin_c, grasp_w_k, spread)
    return ContactEvent(patch, phase, round(t, 3), round(onset_s, 3), None if end_s is None else round(end_s, 3),
                        round(peak_w, 4), round(mean, 4), round(energy_j, 4), label, confidence if certain else 0.0)
