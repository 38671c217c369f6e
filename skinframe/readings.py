"""From device frames to per-loop arrays: which channel feeds which role of which patch.

Built once per layout; each tick, the frames of every sensor device are concatenated
and each loop gathers its roles with one fancy-indexing operation per role.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .records import ChannelFrame, ChannelStatus
from .spec import ChannelRef, LoopSpec

ROLES = ("pipe", "surface", "inlet")
STATUS_OK = int(ChannelStatus.OK)  # a plain int: numpy probes an IntEnum's class on every use


@dataclass
class RoleReadings:
    """One role's readings for every patch of a loop (NaN/STALE where a patch has no such sensor)."""

    has: np.ndarray
    value: np.ndarray
    status: np.ndarray
    age_s: np.ndarray


@dataclass
class LoopReadings:
    """The readings of one loop at one tick: its patches' roles and its tank."""

    roles: dict[str, RoleReadings]
    tank: RoleReadings


class SensorLayout:
    """Where each sensor device's channels sit in the concatenated per-tick arrays."""

    def __init__(self, channels: dict[str, int]) -> None:
        self.devices = list(channels)
        self.offset: dict[str, int] = {}
        total = 0
        for name, n in channels.items():
            self.offset[name] = total
            total += n
        self.size = total

    def flat(self, ref: ChannelRef) -> int:
        return self.offset[ref.device] + ref.channel

    def concat(self, frames: dict[str, ChannelFrame]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Values, statuses and stamps of every device, in device order."""
        parts = [frames[d] for d in self.devices]
        if not parts:
            return np.zeros(0), np.zeros(0, dtype=np.int8), np.zeros(0)
        return (np.concatenate([f.values for f in parts]), np.concatenate([f.status for f in parts]),
                np.concatenate([f.stamp for f in parts]))


class LoopWiring:
    """The flat channel index of every role of every patch of one loop, and of its tank."""

    def __init__(self, loop: LoopSpec, sensors: SensorLayout) -> None:
        self.loop = loop
        n = len(loop.patches)
        self.index: dict[str, np.ndarray] = {}
        self.has: dict[str, np.ndarray] = {}
        self.refs: dict[str, list[ChannelRef | None]] = {}
        for role in ROLES:
            refs = [getattr(p, role) for p in loop.patches]
            self.refs[role] = refs
            self.has[role] = np.array([r is not None for r in refs], dtype=bool)
            self.index[role] = np.array([sensors.flat(r) if r is not None else 0 for r in refs], dtype=int)
        self.tank_index = np.array([sensors.flat(loop.tank)] if loop.tank else [], dtype=int)
        self._n = n

    def gather(self, values: np.ndarray, status: np.ndarray, stamp: np.ndarray, now: float,
               start: float) -> LoopReadings:
        """This loop's readings from the concatenated arrays; ages count from ``start`` at the latest."""
        roles = {role: self._role(self.index[role], self.has[role], values, status, stamp, now, start)
                 for role in ROLES}
        tank_has = np.ones(len(self.tank_index), dtype=bool)
        return LoopReadings(roles, self._role(self.tank_index, tank_has, values, status, stamp, now, start))

    @staticmethod
    def _role(index: np.ndarray, has: np.ndarray, values: np.ndarray, status: np.ndarray, stamp: np.ndarray,
              now: float, start: float) -> RoleReadings:
        n = len(has)
        if n == 0 or not has[0] and not has.any():
            return RoleReadings(has, np.full(n, np.nan), np.zeros(n, dtype=np.int8), np.zeros(n))
        v = values[index]
        s = status[index].astype(np.int8)
        age = now - np.maximum(stamp[index], start)
        if not has.all():
            missing = ~has
            v[missing] = np.nan
            s[missing] = STATUS_OK
            age[missing] = 0.0
        return RoleReadings(has, v, s, age)
