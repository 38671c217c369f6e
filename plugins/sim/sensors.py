"""Simulated temperature channels: sampling, noise, quantisation, offset, drift and faults."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from skinframe.records import ChannelFrame, ChannelStatus
from skinframe.spec import FaultInjection

_FAULT_STATUS = {"open": ChannelStatus.OPEN_CIRCUIT, "short": ChannelStatus.SHORT,
                 "out_of_range": ChannelStatus.OUT_OF_RANGE}
OPEN_CIRCUIT_READING_C = float("nan")
OUT_OF_RANGE_READING_C = 1800.0
NOISE_BLOCK_VALUES = 16384  # unit noise drawn at once, over the samples of every channel (128 KiB)


@dataclass(frozen=True)
class SensorSettings:
    """How every channel of a simulated device measures."""

    sample_hz: float
    noise_c: float
    quantum_c: float
    offset_c: float
    drift_c_h: float


class SimulatedChannels:
    """The channels of one simulated device; ``nodes[k]`` is the network node channel k reads.

    Channels the layout does not reference report ``STALE`` with no sample.
    """

    def __init__(self, channels: int, wired: dict[int, int], settings: SensorSettings, seed: int) -> None:
        self.settings = settings
        self.frame = ChannelFrame.empty(channels)
        self.channels = np.array(sorted(wired), dtype=int)
        self.nodes = np.array([wired[c] for c in self.channels], dtype=int)
        self.rng = np.random.default_rng(seed)
        self.faults: list[FaultInjection] = []
        self._last_sample = -np.inf
        self._noise = np.zeros((0, len(self.channels)))
        self._noise_row = 0

    def inject(self, fault: FaultInjection) -> None:
        """Add a fault to play (times in the run's clock)."""
        self.faults.append(fault)

    def sample(self, now: float, node_temps: np.ndarray, ambient_c: float) -> ChannelFrame:
        """Update the frame with a sample taken at ``now`` if one is due; return it."""
        s = self.settings
        period = 1.0 / s.sample_hz
        slot = math.floor(now / period + 1e-9) * period
        if slot <= self._last_sample or not len(self.channels):
            return self.frame
        self._last_sample = slot
        true = node_temps[self.nodes]
        values = true + s.offset_c + s.drift_c_h * slot / 3600.0
        if s.noise_c > 0:
            values += s.noise_c * self._standard_normal()
        if s.quantum_c > 0:
            values = np.rint(values / s.quantum_c) * s.quantum_c
        frame = self.frame
        if not self.faults:
            frame.values[self.channels] = values
            frame.status[self.channels] = 0
            frame.stamp[self.channels] = slot
            return frame
        status = np.zeros(len(values), dtype=np.int8)
        fresh = np.ones(len(values), dtype=bool)
        for f in self.faults:
            if not (f.at_s <= slot and (f.duration_s is None or slot < f.at_s + f.duration_s)):
                continue
            k = np.searchsorted(self.channels, f.channel)
            if k >= len(self.channels) or self.channels[k] != f.channel:
                continue
            if f.kind in _FAULT_STATUS:
                status[k] = _FAULT_STATUS[f.kind]
                values[k] = {"open": OPEN_CIRCUIT_READING_C, "short": ambient_c,
                             "out_of_range": OUT_OF_RANGE_READING_C}[f.kind]
            elif f.kind == "stuck":
                values[k] = frame.values[self.channels[k]]
            elif f.kind == "dropout":
                fresh[k] = False
        idx = self.channels[fresh]
        frame.values[idx] = values[fresh]
        frame.status[idx] = status[fresh]
        frame.stamp[idx] = slot
        return frame

    def _standard_normal(self) -> np.ndarray:
        """The next sample's unit noise, one per channel. Drawn many samples at a time: the
        generator gives the same stream as one draw per sample, for a fraction of the calls."""
        if self._noise_row >= len(self._noise):
            rows = max(1, NOISE_BLOCK_VALUES // len(self.channels))
            self._noise = self.rng.standard_normal((rows, len(self.channels)))
            self._noise_row = 0
        row = self._noise[self._noise_row]
        self._noise_row += 1
        return row
