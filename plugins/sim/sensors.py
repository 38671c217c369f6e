"""Simulated temperature channels: sampling, noise, quantisation, offset, drift and faults."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from skinframe.records import ChannelFrame, ChannelStatus
from skinframe.spec import FaultInjection

_FAULT_STATUS = {"open": ChannelStatus.OPEN_CIRCUIT, "short": ChannelStatus.SHORT,
                 "out_of_range": ChannelStatus.OUT_OF_RANGE}
OPEN_CIRCUIT_READING_C = float("nan")
OUT_OF_RANGE_READING_C = 1800.0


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

    def inject(self, fault: FaultInjection) -> None:
        """Add a fault to play (times in the run's clock)."""
        self.faults.append(fault)

    def sample(self, now: float, node_temps: np.ndarray, ambient_c: float) -> ChannelFrame:
        """Update the frame with a sample taken at ``now`` if one is due; return it."""
        s = self.settings
        period = 1.0 / s.sample_hz
        slot = np.floor(now / period + 1e-9) * period
        if slot <= self._last_sample or not len(self.channels):
            return self.frame
        self._last_sample = slot
        true = node_temps[self.nodes]
        values = true + s.offset_c + s.drift_c_h * slot / 3600.0
        if s.noise_c > 0:
            values = values + self.rng.normal(0.0, s.noise_c, size=values.shape)
        if s.quantum_c > 0:
            values = np.round(values / s.quantum_c) * s.quantum_c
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
                values[k] = self.frame.values[self.channels[k]]
            elif f.kind == "dropout":
                fresh[k] = False
        idx = self.channels[fresh]
        self.frame.values[idx] = values[fresh]
        self.frame.status[idx] = status[fresh]
        self.frame.stamp[idx] = slot
        return self.frame
