"""The thermal network an observer assumes for each patch, and the water flow it sees.

The parameters are those of the simulator's presets (``default``, ``paper``): the same
lumped network, per patch a water pipe node and a cover node, the human contact heat
q_i entering the cover. A layout for real boards names a preset and overrides what it
identified (``c_cover_j_k``, ``r_pipe_cover_k_w``, ...).

Water reaching a patch: ``advective`` networks carry the inlet water along the branch
(the first patch of a branch gets the tank's water after the supply tube's transport
delay, a later one the water of the patch before it); ``conductive`` networks (the
prototype's) couple the tank to each pipe through R_w while the pump runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from skinframe.records import LoopState
from skinframe.spec import LoopSpec, PatchSpec
from skinframe.thermal import conductance_w_k, flow_capacity_w_k
from skinframe_plugins.sim.presets import OVERRIDABLE, PRESETS, SimParams, params_for

__all__ = ["PRESETS", "OVERRIDABLE", "PatchNetwork", "WaterFeed", "heating", "network_params"]


def heating(state: LoopState, previous: bool) -> bool:
    """Whether the network is in its heating set, as the simulator decides it: the Peltier
    plate at least as warm as the tank (``previous`` while either is unknown)."""
    if math.isfinite(state.peltier_c) and math.isfinite(state.tank_c):
        return bool(state.peltier_c >= state.tank_c)
    return previous


def network_params(options: Mapping[str, Any]) -> SimParams:
    """The observer's network: the named preset with the layout's overrides."""
    return params_for(options["params"], options)


@dataclass(frozen=True)
class PatchNetwork:
    """Conductances (W/K) and capacities (J/K) of one patch, for heating and cooling."""

    c_pipe: float
    c_cover: float
    g_cover: tuple[float, float]  # pipe-cover, (heating, cooling)
    g_pipe_amb: float
    g_cover_amb: float
    g_water: tuple[float, float]  # conductive networks: tank-pipe at full duty, (heating, cooling)
    advective: bool
    ambient_c: float

    @classmethod
    def from_params(cls, p: SimParams) -> "PatchNetwork":
        inv = conductance_w_k
        return cls(p.c_pipe_j_k, p.c_cover_j_k, (inv(p.r_pipe_cover_k_w), inv(p.r_pipe_cover_cool_k_w)),
                   inv(p.r_pipe_amb_k_w), inv(p.r_cover_amb_k_w), (inv(p.r_w_k_w), inv(p.r_w_cool_k_w)),
                   p.coupling == "advective", p.ambient_c)


class WaterFeed:
    """Per patch, the water coupling (W/K) and the temperature of the water feeding it.

    Works on the loop's arrays: ``patches`` are the loop patches an observer watches.
    """

    HISTORY_S = 30.0

    def __init__(self, loop: LoopSpec, patches: tuple[PatchSpec, ...], params: SimParams, tick_s: float) -> None:
        self.params = params
        self.net = PatchNetwork.from_params(params)
        self.branch = np.array([p.branch for p in patches], dtype=int)
        by_branch_pos = {(p.branch, p.position): p.index for p in loop.patches}
        # the loop index of the patch upstream of each watched patch (-1: first on its branch)
        self.upstream = np.array([by_branch_pos.get((p.branch, p.position - 1), -1) for p in patches], dtype=int)
        self.first = self.upstream < 0
        self.has_inlet = np.array([p.inlet is not None for p in patches], dtype=bool)
        self.loop_index = np.array([p.index for p in patches], dtype=int)
        self.m_nominal = flow_capacity_w_k(loop.pump.flow_ml_min)
        self.tick_s = tick_s
        n_hist = max(2, int(round(self.HISTORY_S / tick_s)) + 1)
        self._tank_hist = np.full(n_hist, np.nan)
        self._hist_pos = 0

    def coupling(self, state: LoopState, heating: bool) -> np.ndarray:
        """Water coupling per patch: flow capacity rate (advective) or tank-pipe conductance."""
        duty = state.pump_duty_pct
        if not np.isfinite(duty):
            duty = state.last_command.pump_duty_pct
        duty = min(max(duty, 0.0), 100.0) / 100.0
        open_b = state.valve_open if len(state.valve_open) else np.ones(int(self.branch.max()) + 1, dtype=bool)
        is_open = open_b[self.branch]
        if self.net.advective:
            n_open = max(int(open_b.sum()), 1)
            return np.where(is_open, duty * self.m_nominal / n_open, 0.0)
        return np.where(is_open, duty * self.net.g_water[0 if heating else 1], 0.0)

    def inlet(self, state: LoopState) -> np.ndarray:
        """The temperature of the water entering each patch (degC)."""
        tank = state.tank_c
        self._tank_hist[self._hist_pos % len(self._tank_hist)] = tank
        self._hist_pos += 1
        if not self.net.advective:
            return np.full(len(self.branch), tank)
        p = self.params
        duty = state.pump_duty_pct if np.isfinite(state.pump_duty_pct) else 0.0
        m_total = duty / 100.0 * self.m_nominal
        supplied = tank
        if m_total > 0 and p.tube_segments > 0:
            delay_ticks = min(int(round(p.tube_c_j_k / m_total / self.tick_s)), len(self._tank_hist) - 1,
                              self._hist_pos - 1)
            supplied = self._tank_hist[(self._hist_pos - 1 - delay_ticks) % len(self._tank_hist)]
            supplied = p.ambient_c + (supplied - p.ambient_c) * np.exp(-1.0 / (p.tube_r_amb_k_w * m_total))
        upstream_pipe = state.pipe_c[np.maximum(self.upstream, 0)]
        water = np.where(self.first, supplied, upstream_pipe)
        if not self.has_inlet.any():
            return water
        measured = state.inlet_c[self.loop_index]
        return np.where(self.has_inlet & np.isfinite(measured), measured, water)
