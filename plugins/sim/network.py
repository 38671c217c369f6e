"""The lumped thermal network of one simulated loop, integrated with a fixed internal step.

Nodes: the well-mixed tank, the supply tube (a chain of segments: plug flow, which gives
transport dead time), per patch a pipe node coupled to its cover node, the return tube.
The Peltier plate is an ideal temperature source with a first-order lag to its setpoint,
a slew limit and a range. Every node loses heat to ambient. The pump's duty scales the
flow; open branches share it; a closed valve takes its branch out of the flow.

Energy is accounted with the same discretisation as the integration, so that
``stored(t) - stored(0) == heat in (Peltier + contact) - heat lost`` holds to rounding;
:meth:`LoopNetwork.energy_balance` reports it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from skinframe.thermal import flow_capacity_w_k

from .presets import SimParams

PLATE_MIN_C = -10.0
PLATE_MAX_C = 60.0


@dataclass
class EnergyBalance:
    """Energies in J since the start: what came in, what was lost, what is stored now."""

    peltier_in_j: float
    contact_in_j: float
    lost_j: float
    stored_change_j: float

    @property
    def residual_j(self) -> float:
        return self.peltier_in_j + self.contact_in_j - self.lost_j - self.stored_change_j

    @property
    def relative_error(self) -> float:
        """Residual over the largest energy moved (0 when nothing moved)."""
        scale = max(abs(self.peltier_in_j) + abs(self.contact_in_j), abs(self.lost_j), abs(self.stored_change_j))
        return abs(self.residual_j) / scale if scale > 0 else 0.0


def _sym(rows: list[int], cols: list[int], g: list[float], n: int) -> sp.csr_matrix:
    """Conduction matrix (W/K): for each pair, g between rows[k] and cols[k]."""
    r = np.array(rows + cols + rows + cols, dtype=int)
    c = np.array(cols + rows + rows + cols, dtype=int)
    gv = np.array(g, dtype=float)
    v = np.concatenate([gv, gv, -gv, -gv])
    return sp.csr_matrix((v, (r, c)), shape=(n, n))


class LoopNetwork:
    """One loop's network; ``branches`` lists patch indices per branch in flow order."""

    def __init__(self, params: SimParams, branches: list[list[int]], flow_ml_min: float,
                 initial_c: float | None = None) -> None:
        self.p = params
        self.branches = branches
        self.n_patches = n = sum(len(b) for b in branches)
        segs = params.tube_segments if params.coupling == "advective" else 0
        self.tank = 0
        self.supply = np.arange(1, 1 + segs)
        self.pipe = np.arange(1 + segs, 1 + segs + n)
        self.cover = np.arange(1 + segs + n, 1 + segs + 2 * n)
        self.ret = np.arange(1 + segs + 2 * n, 1 + 2 * segs + 2 * n)
        self.size = size = 1 + 2 * segs + 2 * n
        self.m_nominal = flow_capacity_w_k(flow_ml_min)

        self.C = np.zeros(size)
        self.g_amb = np.zeros(size)
        self.C[self.tank] = params.c_tank_j_k
        self.g_amb[self.tank] = 1.0 / params.r_tank_amb_k_w
        if segs:
            for chain in (self.supply, self.ret):
                self.C[chain] = params.tube_c_j_k / segs
                self.g_amb[chain] = 1.0 / (params.tube_r_amb_k_w * segs)
        self.C[self.pipe] = params.c_pipe_j_k
        self.C[self.cover] = params.c_cover_j_k
        self.g_amb[self.pipe] = 1.0 / params.r_pipe_amb_k_w
        self.g_amb[self.cover] = 0.0 if math.isinf(params.r_cover_amb_k_w) else 1.0 / params.r_cover_amb_k_w

        pipes, covers = [int(i) for i in self.pipe], [int(i) for i in self.cover]
        self._K = {
            True: _sym(pipes, covers, [1.0 / params.r_pipe_cover_k_w] * n, size),
            False: _sym(pipes, covers, [1.0 / params.r_pipe_cover_cool_k_w] * n, size),
        }
        self.inlet = np.zeros(n, dtype=int)
        for branch in branches:
            upstream = int(self.supply[-1]) if segs else self.tank
            for j in branch:
                self.inlet[j] = upstream
                upstream = int(self.pipe[j]) if segs else self.tank
        self._flow_cache: dict[tuple[tuple[int, ...], bool], sp.csr_matrix] = {}
        self._system_cache: dict[tuple[tuple[int, ...], bool, float], sp.csr_matrix] = {}

        t0 = params.ambient_c if initial_c is None else initial_c
        self.T = np.full(size, t0)
        self.plate_c = t0
        self.t = 0.0
        self._stored0 = self.stored_j()
        self.peltier_in_j = 0.0
        self.contact_in_j = 0.0
        self.lost_j = 0.0
        self.contact_q_w = np.zeros(n)  # heat flowing from skin into each cover now (W)
        self.contact_energy_j = np.zeros(n)  # per patch, since the start

    # --- structure ---------------------------------------------------------------

    def _flow_matrix(self, open_branches: tuple[int, ...], heating: bool) -> sp.csr_matrix:
        """Water coupling per W/K of total flow capacity (advective) or per unit duty (conductive)."""
        key = (open_branches, heating)
        cached = self._flow_cache.get(key)
        if cached is not None:
            return cached
        size = self.size
        if self.p.coupling == "conductive":
            r_w = self.p.r_w_k_w if heating else self.p.r_w_cool_k_w
            patches = [j for b in open_branches for j in self.branches[b]]
            m = _sym([self.tank] * len(patches), [int(self.pipe[j]) for j in patches],
                     [1.0 / r_w] * len(patches), size)
        else:
            rows: list[int] = []
            cols: list[int] = []
            vals: list[float] = []

            def edge(src: int, dst: int, flow: float) -> None:
                rows.extend((dst, dst))
                cols.extend((src, dst))
                vals.extend((flow, -flow))

            if open_branches:
                share = 1.0 / len(open_branches)
                chain = [self.tank, *map(int, self.supply)]
                for a, b in zip(chain, chain[1:]):
                    edge(a, b, 1.0)
                head = int(self.ret[0]) if len(self.ret) else self.tank
                for bi in open_branches:
                    upstream = chain[-1]
                    for j in self.branches[bi]:
                        edge(upstream, int(self.pipe[j]), share)
                        upstream = int(self.pipe[j])
                    edge(upstream, head, share)
                ret_chain = list(map(int, self.ret)) + [self.tank]
                if len(self.ret):
                    for a, b in zip(ret_chain, ret_chain[1:]):
                        edge(a, b, 1.0)
            m = sp.csr_matrix((vals, (rows, cols)), shape=(size, size))
        self._flow_cache[key] = m
        return m

    def _system(self, open_branches: tuple[int, ...], heating: bool, scale: float) -> sp.csr_matrix:
        key = (open_branches, heating, scale)
        cached = self._system_cache.get(key)
        if cached is None:
            cached = (self._K[heating] + scale * self._flow_matrix(open_branches, heating)).tocsr()
            if len(self._system_cache) > 256:
                self._system_cache.clear()
            self._system_cache[key] = cached
        return cached

    def flow_scale(self, duty_pct: float) -> float:
        """The multiplier of the flow matrix at ``duty_pct``."""
        duty = min(max(duty_pct, 0.0), 100.0) / 100.0
        return duty * (self.m_nominal if self.p.coupling == "advective" else 1.0)

    def min_time_constant_s(self, max_touch_g_w_k: float) -> float:
        """Smallest node time constant at full flow and the firmest touch (for the step size)."""
        g = np.abs(self._system(tuple(range(len(self.branches))), True, self.flow_scale(100.0)).diagonal())
        g = np.maximum(g, np.abs(self._system(tuple(range(len(self.branches))), False, self.flow_scale(100.0)).diagonal()))
        g = g + self.g_amb
        g[self.cover] += max_touch_g_w_k
        g[self.tank] += 1.0 / self.p.r_plate_tank_k_w
        with np.errstate(divide="ignore"):
            tau = np.where(g > 0, self.C / g, np.inf)
        return float(min(tau.min(), self.p.peltier_tau_s))

    # --- state -------------------------------------------------------------------

    def stored_j(self) -> float:
        """Heat stored in the nodes relative to ambient (J)."""
        return float(self.C @ (self.T - self.p.ambient_c))

    def energy_balance(self) -> EnergyBalance:
        return EnergyBalance(self.peltier_in_j, self.contact_in_j, self.lost_j, self.stored_j() - self._stored0)

    # --- integration -------------------------------------------------------------

    def step(self, dt: float, setpoint_c: float, enabled: bool, duty_pct: float,
             open_branches: tuple[int, ...], touch_g: np.ndarray | None, touch_gt: np.ndarray | None) -> None:
        """Advance by ``dt`` seconds with the inputs held (one explicit Euler step)."""
        p, T = self.p, self.T
        if enabled:
            target = min(max(setpoint_c, PLATE_MIN_C), PLATE_MAX_C)
            rate = (target - self.plate_c) / p.peltier_tau_s
            rate = min(max(rate, -p.peltier_rate_c_s), p.peltier_rate_c_s)
        else:  # an idle plate drifts to the tank temperature
            rate = (T[self.tank] - self.plate_c) / p.peltier_tau_s
        self.plate_c += dt * rate
        heating = self.plate_c >= T[self.tank]
        scale = self.flow_scale(duty_pct) if open_branches else 0.0
        dT = self._system(open_branches if scale else (), heating, scale) @ T
        loss = self.g_amb * (T - p.ambient_c)
        dT -= loss
        q_pelt = (self.plate_c - T[self.tank]) / p.r_plate_tank_k_w
        dT[self.tank] += q_pelt
        if touch_g is not None and touch_gt is not None:
            q_touch = touch_gt - touch_g * T[self.cover]
            dT[self.cover] += q_touch
            self.contact_in_j += dt * float(q_touch.sum())
            self.contact_q_w = q_touch
            self.contact_energy_j += dt * q_touch
        elif self.contact_q_w.any():
            self.contact_q_w = np.zeros(self.n_patches)
        self.peltier_in_j += dt * q_pelt
        self.lost_j += dt * float(loss.sum())
        T += dt * dT / self.C
        self.t += dt
