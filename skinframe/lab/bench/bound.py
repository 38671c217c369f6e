"""The least detection delay the physics allows: an oracle's test, for the bench.

The oracle is told what no real observer knows: the cover's no-contact temperature at
every tick, and a contact's heat flow over time, exactly. Only the onset is unknown, and
the readings' noise. Its readings, less the known no-contact temperature and in units of
the reading's std, are then ``mu[i] + noise`` from the onset on, where ``mu`` is the
cover's response to that heat flow. The log-likelihood ratio of an onset ``j`` ticks ago,

    llr_j = sum_i mu_i e_(t-j+1+i) - sum_i mu_i^2 / 2,   i = 0 .. j-1,

taken at its largest over every onset in a window, is the test a known change in white
noise calls for (a CUSUM of known shape; Lorden 1971 for its optimality). At the same
false-alarm rate, no detector that must also learn the baseline and the contact's size can
be quicker on average: the oracle's delay is what the sensor's noise and the cover's
thermal mass leave, whatever the algorithm.
"""

from __future__ import annotations

import numpy as np
import scipy.signal as ss

from skinframe_plugins.heatflow.detector import GlrDetector, every_lag_filters, lag_maximum, threshold_for_rate
from skinframe_plugins.heatflow.kalman import continuous, zoh
from skinframe_plugins.heatflow.network import PatchNetwork

CALIBRATION_H = 6.0  # hours of white noise the oracle's threshold is set on


def cover_response(heat_flow_w: np.ndarray, net: PatchNetwork, heating: bool, dt: float, sigma_c: float
                   ) -> np.ndarray:
    """The cover's rise over its no-contact temperature (in reading std ``sigma_c``) at each
    tick after ``heat_flow_w`` (W, one value per tick, held over it) enters it from rest;
    the pipe's temperature as it was (the water carries away what reaches it)."""
    a, b = continuous("cover", net, heating, 0.0)
    phi, _ = zoh(a, b, dt)
    # rise[k] = phi00 rise[k - 1] + phi01 q[k]: q enters as the model's disturbance state
    return ss.lfilter([phi[0, 1]], [1.0, -phi[0, 0]], np.asarray(heat_flow_w, dtype=float)) / sigma_c


def _known_shape_filters(mu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Matched filters of every onset up to ``len(mu)`` ticks ago, and half their energies."""
    w, energy = every_lag_filters(mu, len(mu))
    return w, 0.5 * energy


def oracle_threshold(mu: np.ndarray, false_alarms_per_h: float, dt: float, seed: int = 2025) -> float:
    """The threshold of the oracle's test for a contact of response ``mu`` at
    ``false_alarms_per_h`` when nobody touches (set on :data:`CALIBRATION_H` of white noise)."""
    w, half_energy = _known_shape_filters(mu)
    channels = 12
    steps = int(round(CALIBRATION_H * 3600.0 / dt / channels))
    noise = np.random.default_rng(seed).standard_normal((steps + w.shape[0] - 1, channels))
    stat = lag_maximum(noise, w, lambda a, c: a - half_energy[c])  # the size known: linear in the output
    return threshold_for_rate(stat, steps * channels * dt / 3600.0, false_alarms_per_h, 1, w.shape[0])


def noisy_contacts(mu: np.ndarray, draws: int, rng: np.random.Generator) -> np.ndarray:
    """``draws`` rows of readings less the no-contact temperature, in reading std: a window
    (``len(mu)`` ticks) of noise alone, then the contact's ``mu`` in noise."""
    window = len(mu)
    data = rng.standard_normal((draws, 2 * window))
    data[:, window:] += mu
    return data


def oracle_delays(mu: np.ndarray, threshold: float, data: np.ndarray) -> np.ndarray:
    """Ticks from the onset to the oracle's alarm (0: on the first reading after it) on each
    row of ``data`` (:func:`noisy_contacts`); ``len(mu)`` where it does not fire within the
    window. Alarms before the onset are not counted."""
    w, half_energy = _known_shape_filters(mu)
    window = len(mu)
    first = np.full(len(data), window)
    waiting = np.ones(len(data), dtype=bool)
    for k in range(window):
        stat = (data[waiting, k + 1:k + 1 + window] @ w - half_energy).max(axis=1)
        fired = np.flatnonzero(waiting)[stat > threshold]
        first[fired] = k
        waiting[fired] = False
        if not waiting.any():
            break
    return first


def glr_delays(step_mu: np.ndarray, lags: np.ndarray, threshold: float, min_on: int, data: np.ndarray) -> np.ndarray:
    """The same for heatflow's test (:class:`.detector.GlrDetector`): told the no-contact
    temperature too, but not the contact's size or shape, only the response ``step_mu`` to a
    1 W step; steps of the skin's sign only, against ``threshold``."""
    window = data.shape[1] // 2
    test = GlrDetector(step_mu, lags, threshold, min_on, len(data))
    first = np.full(len(data), window)
    waiting = np.ones(len(data), dtype=bool)
    enabled = np.ones(len(data), dtype=bool)
    for k in range(data.shape[1]):
        alarm = test.update(data[:, k].astype(np.float32), enabled)
        after = k - window
        fired = alarm.fired & (alarm.theta_w > 0) & waiting & (after >= 0)
        first[fired] = after
        waiting &= ~fired
        if after >= 0 and not waiting.any():
            break
    return first
