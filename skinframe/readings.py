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
STATUS_OK = int(ChannelStatus.OK)  # plain ints: numpy probes an IntEnum's class on every use
STATUS_STALE = int(ChannelStatus.STALE)


@dataclass
class RoleReadings:
    """One role's readings for every patch of a loop (NaN/STALE where a patch has no such sensor)."""

    has: np.ndarray
    value: np.ndarray
    status: np.ndarray
    age_s: np.ndarray


@dataclass
class LoopReadings:
    """The readings of one loop at one tick: its patches' roles and its tank.

    ``flat`` holds the same readings end to end (the roles in :data:`ROLES` order, then the
    tank), for checks that look at every channel at once; the roles are views into it when
    :meth:`LoopWiring.gather` made them.
    """

    roles: dict[str, RoleReadings]
    tank: RoleReadings
    flat: RoleReadings | None = None

    def __post_init__(self) -> None:
        if self.flat is None:
            parts = [*(self.roles[r] for r in ROLES), self.tank]
            self.flat = RoleReadings(*(np.concatenate([getattr(p, f) for p in parts])
                                       for f in ("has", "value", "status", "age_s")))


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
        self._flat_index = np.concatenate([*(self.index[r] for r in ROLES), self.tank_index]).astype(int)
        self._flat_has = np.concatenate([*(self.has[r] for r in ROLES), np.ones(len(self.tank_index), dtype=bool)])
        self._missing = ~self._flat_has if not self._flat_has.all() else None

    def gather(self, values: np.ndarray, status: np.ndarray, stamp: np.ndarray, now: float,
               start: float) -> LoopReadings:
        """This loop's readings from the concatenated arrays; ages count from ``start`` at the
        latest. One fancy index for every role and the tank."""
        idx, has = self._flat_index, self._flat_has
        if not values.size:  # no channel at all: every role is missing or stale
            values, status, stamp = np.full(1, np.nan), np.full(1, STATUS_STALE, np.int8), np.full(1, -np.inf)
            idx = np.zeros(len(idx), dtype=int)
        v = values[idx]
        s = status[idx].astype(np.int8)
        age = now - np.maximum(stamp[idx], start)
        if self._missing is not None:
            v[self._missing] = np.nan
            s[self._missing] = STATUS_OK
            age[self._missing] = 0.0
        flat = RoleReadings(has, v, s, age)
        n = self._n
        roles = {role: RoleReadings(self.has[role], v[k * n:(k + 1) * n], s[k * n:(k + 1) * n],
                                    age[k * n:(k + 1) * n]) for k, role in enumerate(ROLES)}
        tank = RoleReadings(has[len(ROLES) * n:], v[len(ROLES) * n:], s[len(ROLES) * n:], age[len(ROLES) * n:])
        return LoopReadings(roles, tank, flat)
