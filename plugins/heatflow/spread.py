"""The spread of each patch's innovations at rest, learnt from the innovations themselves.

The filters normalise their innovations by the noise the layout states (``noise_c``); a
sensor noisier than stated, or a model that misses some of the plant, leaves them wider
than that. The tests read the innovations divided by the spread learnt here, so they ask
for more evidence rather than fire more often, and the levels they find are scaled back
to watts, so what an event says of a contact does not depend on it.

The stated noise is the prior: a spread of 1, worth ``prior_samples`` samples, and never
gone below (an overstated noise costs sensitivity, not false alarms). From there the
spread is the plain mean of the squared innovations until it has as many samples as its
time scale holds, then an exponential average over that time scale: it is right within
seconds of the warm-up, and follows slow changes after. While it has few samples its
estimate is uncertain, and :meth:`NoiseSpread.threshold_factor` raises the tests'
thresholds by that much, so the false-alarm rate holds while it learns.
"""

from __future__ import annotations

import numpy as np

from skinframe.arrays import all_set, any_set

CLIP_SIGMA = 5.0  # an innovation counts at most this many spreads wide: one outlier does not set the spread
UNCERTAINTY_SIGMAS = 3.0  # the thresholds are raised by this many std of the spread's relative error


class NoiseSpread:
    """Per patch: the variance of the normalised innovations at rest (1 if the model holds)."""

    def __init__(self, count: int, prior_samples: float, samples_per_tau: np.ndarray) -> None:
        self.variance = np.ones(count)
        self.samples = np.zeros(count)  # at rest, learnt from
        self.prior = float(prior_samples)
        self.full = np.maximum(np.asarray(samples_per_tau, dtype=float), self.prior + 1.0)  # then an average over tau
        self.settled = False  # every patch has a time scale's worth of samples (they only grow)

    def learn(self, rows: np.ndarray, calm: np.ndarray, innovation: np.ndarray) -> None:
        """Take this tick's ``innovation`` of the patches ``rows`` where ``calm`` (at rest)."""
        if all_set(calm):  # most ticks: no subset to take
            at, innovation = rows, np.asarray(innovation)
        elif any_set(calm):
            at, innovation = rows[calm], innovation[calm]
        else:
            return
        var = self.variance[at]
        squared = np.minimum(innovation * innovation, CLIP_SIGMA ** 2 * np.maximum(var, 1.0))
        rate = 1.0 / np.minimum(self.samples[at] + self.prior + 1.0, self.full[at])
        self.variance[at] = var + rate * (squared - var)
        self.samples[at] += 1.0

    def sigma(self, rows: np.ndarray) -> np.ndarray:
        """The std the tests divide the innovations of ``rows`` by (never below the stated noise)."""
        return np.sqrt(np.maximum(self.variance[rows], 1.0))

    def threshold_factor(self, rows: np.ndarray) -> np.ndarray | None:
        """How much higher the tests' thresholds are while the spread of ``rows`` is still uncertain:
        its relative error is about sqrt(2 / n) after n samples; 1 once it has a time scale's worth
        (None once every one of ``rows`` has)."""
        if self.settled:
            return None
        n = np.minimum(self.samples[rows] + self.prior, self.full[rows])
        if (n >= self.full[rows]).all():
            self.settled = bool((self.samples + self.prior >= self.full).all())
            return None
        extra = UNCERTAINTY_SIGMAS * (np.sqrt(2.0 / np.maximum(n, 1.0)) - np.sqrt(2.0 / self.full[rows]))
        return 1.0 + np.maximum(extra, 0.0)
