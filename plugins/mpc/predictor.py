"""Parallel patch models with output-disturbance estimates (offset-free predictions).

Each patch's FOPDT model runs alongside the plant on the inputs actually applied; the
difference between measurement and model, filtered, is taken as a constant disturbance
over the horizon (the DMC scheme), which removes steady-state offset from model error.
Heating and cooling sets share the state; only their parameters differ.
"""

from __future__ import annotations

import numpy as np

from .model import DiscreteFOPDT, InputHistory, free_response


class PatchPredictor:
    """Models of ``len(channel_of)`` patches; patch j is driven by input channel ``channel_of[j]``."""

    def __init__(self, heat: list[DiscreteFOPDT], cool: list[DiscreteFOPDT], channel_of: np.ndarray,
                 channels: int, disturbance_gain: float) -> None:
        self.sets = {True: heat, False: cool}
        self.params = {key: (np.array([m.a for m in ms]), np.array([m.b for m in ms]), np.array([m.d for m in ms]))
                       for key, ms in self.sets.items()}
        self.lags = {key: np.array([m.lag for m in ms]) for key, ms in self.sets.items()}
        self.channel_of = np.asarray(channel_of, dtype=int)
        depth = int(max(max(m.d for m in heat), max(m.d for m in cool))) + 1
        self.history = InputHistory(channels, depth)
        self.channels = channels
        self.alpha = disturbance_gain
        n = len(channel_of)
        self.x = np.zeros(n)
        self.p = np.zeros(n)  # the fast nodes' states (inputs at equilibrium)
        self.disturbance = np.zeros(n)
        self.started = False

    def update(self, measured: np.ndarray, valid: np.ndarray, applied: np.ndarray, heating_set: bool,
               initial_input: float | None = None, fast_measured: np.ndarray | None = None) -> None:
        """Advance one period with the inputs ``applied`` over the last one, then correct.

        The first call starts the models at equilibrium: with ``initial_input`` (the input
        known to have been applied for long), at that input's steady state with the rest of
        the measurement taken as disturbance; without it, at the measurements.
        ``fast_measured``: the fast nodes' states where a sensor gives them (NaN elsewhere),
        which then replace the models' (the heat a pipe still holds after its valve closed).
        """
        a, b, d = self.params[heating_set]
        lag = self.lags[heating_set]
        if not self.started and initial_input is not None:
            self.history.values[:] = initial_input
            self.p = np.full(len(self.x), float(initial_input))
            self.x = b / (1.0 - a) * initial_input
            self.disturbance = np.where(valid, measured - self.x, 0.0)
            self.started = True
        if not self.started:
            gain = b / (1.0 - a)
            start = np.where(valid, measured, 0.0)
            self.x = start.copy()
            per_channel = np.zeros(self.channels)
            counts = np.bincount(self.channel_of, minlength=self.channels)
            np.add.at(per_channel, self.channel_of, start / gain)
            self.history.values[:] = (per_channel / np.maximum(counts, 1))[:, None]
            self.p = self.history.values[self.channel_of, -1].copy()
            self.started = True
        self.history.push(applied)
        hist = self.history.values
        arriving = hist[self.channel_of, hist.shape[1] - 1 - d]
        self.p = lag * self.p + (1.0 - lag) * arriving
        if fast_measured is not None:
            self.p = np.where(np.isfinite(fast_measured), fast_measured, self.p)
        self.x = a * self.x + b * self.p
        error = measured - self.x - self.disturbance
        self.disturbance = np.where(valid, self.disturbance + self.alpha * error, self.disturbance)

    def holding_input(self, heating_set: bool) -> np.ndarray:
        """Per channel, the input that holds its models where they are (for undriven periods)."""
        a, b, _ = self.params[heating_set]
        per_patch = self.x * (1.0 - a) / b
        total = np.zeros(self.channels)
        np.add.at(total, self.channel_of, per_patch)
        return total / np.maximum(np.bincount(self.channel_of, minlength=self.channels), 1)

    def free(self, heating_set: bool, horizon: int) -> np.ndarray:
        """Predicted measurements (patches x horizon) if no new input is given, disturbance included."""
        a, b, d = self.params[heating_set]
        inputs = self.history.values[self.channel_of]
        return free_response(a, b, d, self.x, inputs, horizon, self.lags[heating_set], self.p) + self.disturbance[:, None]
