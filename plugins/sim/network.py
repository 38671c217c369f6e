"""The lumped thermal network of one simulated loop, stepped exactly between switches.

Nodes: the well-mixed tank, the supply tube (a chain of segments: plug flow, which gives
transport dead time), per patch a pipe node coupled to its cover node, the return tube.
The Peltier plate is an ideal temperature source with a first-order lag to its setpoint,
a slew limit and a range. Every node loses heat to ambient. The pump's duty scales the
flow; open branches share it; a closed valve takes its branch out of the flow.

Each step is the exact solution of the linear network with its inputs held
(:mod:`.exact`), and the energies that cross its boundary are integrated by the same
matrix exponential, so that ``stored(t) - stored(0) == heat in (Peltier + contact) - heat
lost`` holds to rounding; :meth:`LoopNetwork.energy_balance` reports it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from skinframe.arrays import readonly
from skinframe.thermal import flow_capacity_w_k

from . import exact
from .presets import SimParams

PLATE_MIN_C = -10.0
PLATE_MAX_C = 60.0
STEP_QUANTUM_S = 1e-3
"""Steps are whole multiples of this: a real-time run's uneven intervals then reuse a few
cached step matrices instead of building one per read. What is left of an interval (under
a quantum) is simulated with the next one."""

# The augmented state past the nodes (exact.py): plate, its target, the step's Peltier heat
# and ambient loss (J), then the contact heat of each touched patch (J), then a constant 1.
PLATE, TARGET, PELTIER_J, LOST_J = range(4)
AUX = 4
NO_PATCHES = readonly(np.zeros(0, dtype=int))  # no patch touched (shared)
NO_VALUES = readonly(np.zeros(0))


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
        self.branch_of = np.zeros(n, dtype=int)
        for b, branch in enumerate(branches):
            self.branch_of[branch] = b
        self._steps = exact.Steps(STEP_QUANTUM_S)
        self._layouts: dict[tuple, tuple[exact.Layout, tuple]] = {}

        t0 = params.ambient_c if initial_c is None else initial_c
        self.T = np.full(size, t0)
        self.plate_c = t0
        self._quanta = 0  # the network's time in STEP_QUANTUM_S
        self.t = 0.0
        self._stored0 = self.stored_j()
        self.peltier_in_j = 0.0
        self.contact_in_j = 0.0
        self.lost_j = 0.0
        self.contact_q_w = np.zeros(n)  # heat flowing from skin into each cover now (W)
        self._contact_flowing = False  # any of contact_q_w nonzero (the last step had a touch)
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

    # --- state -------------------------------------------------------------------

    def stored_j(self) -> float:
        """Heat stored in the nodes relative to ambient (J)."""
        return float(self.C @ (self.T - self.p.ambient_c))

    @property
    def exponentials_taken(self) -> int:
        """How many matrix exponentials the steps so far took (one per new switch state)."""
        return self._steps.builds

    def energy_balance(self) -> EnergyBalance:
        return EnergyBalance(self.peltier_in_j, self.contact_in_j, self.lost_j, self.stored_j() - self._stored0)

    # --- integration -------------------------------------------------------------

    def step(self, dt: float, setpoint_c: float, enabled: bool, duty_pct: float,
             open_branches: tuple[int, ...], touch_g: np.ndarray | None, touch_gt: np.ndarray | None) -> None:
        """Advance by ``dt`` seconds with the inputs held, exactly (:mod:`.exact`).

        The plate follows its setpoint with a first-order lag, at most at its slew rate: a
        step in which it stops slewing is split where it does. Held over the step: the
        heating/cooling choice of resistances (taken at its start) and each contact's
        conductance ``touch_g`` (W/K per patch; ``touch_gt`` is ``touch_g`` times the skin's
        temperature). Time moves in whole quanta (:data:`STEP_QUANTUM_S`): the step ends
        at the last quantum at or before ``t + dt``."""
        p = self.p
        count = math.floor((self.t + dt) / STEP_QUANTUM_S + 1e-6) - self._quanta
        if count <= 0:
            return
        if not enabled:
            self._exact(count, "idle", 0.0, duty_pct, open_branches, touch_g, touch_gt)
            return
        target = min(max(setpoint_c, PLATE_MIN_C), PLATE_MAX_C)
        gap = target - self.plate_c
        band = p.peltier_rate_c_s * p.peltier_tau_s  # beyond it the lag would ask more than the slew rate
        if abs(gap) > band:
            slewing = round((abs(gap) - band) / p.peltier_rate_c_s / STEP_QUANTUM_S)
            mode = "rise" if gap > 0 else "fall"
            if slewing >= count:
                self._exact(count, mode, target, duty_pct, open_branches, touch_g, touch_gt)
                return
            if slewing > 0:
                self._exact(slewing, mode, target, duty_pct, open_branches, touch_g, touch_gt)
                count -= slewing
        self._exact(count, "lag", target, duty_pct, open_branches, touch_g, touch_gt)

    def _exact(self, count: int, plate_mode: str, target_c: float, duty_pct: float, open_branches: tuple[int, ...],
               touch_g: np.ndarray | None, touch_gt: np.ndarray | None) -> None:
        """One exact step of ``count`` quanta in one plate mode."""
        h = count * STEP_QUANTUM_S
        heating = self.plate_c >= self.T[self.tank]
        scale = self.flow_scale(duty_pct) if open_branches else 0.0
        flowing = open_branches if scale else ()
        if touch_g is None or touch_gt is None:
            touched, g, gt = NO_PATCHES, NO_VALUES, NO_VALUES
        else:
            touched = np.flatnonzero(touch_g)
            g, gt = touch_g[touched], touch_gt[touched]
        layout, signature = self._layout(flowing, touched)
        state = (plate_mode, heating, scale, signature, g.tobytes(), gt.tobytes())
        matrices = self._steps.get(state, count, lambda length: exact.step_matrices(
            self._augmented(plate_mode, heating, scale, flowing, touched, g, gt), layout, length))
        n, nt = self.size, len(touched)
        z = np.empty(n + AUX + nt + 1)
        z[:n] = self.T
        z[n:n + AUX] = (self.plate_c, target_c, 0.0, 0.0)
        z[n + AUX:] = 0.0
        z[-1] = 1.0
        z = exact.advance(z, layout, matrices)
        self.T[:] = z[:n]
        self.plate_c = float(z[n + PLATE])
        self.peltier_in_j += float(z[n + PELTIER_J])
        self.lost_j += float(z[n + LOST_J])
        if nt or self._contact_flowing:
            contact = z[n + AUX:n + AUX + nt]
            self.contact_in_j += float(contact.sum())
            self.contact_q_w = np.zeros(self.n_patches)
            self.contact_q_w[touched] = contact / h  # the step's mean
            self.contact_energy_j[touched] += contact
            self._contact_flowing = nt > 0
        self._quanta += count
        self.t = self._quanta * STEP_QUANTUM_S

    def _layout(self, flowing: tuple[int, ...], touched: np.ndarray) -> tuple[exact.Layout, tuple]:
        """The reduced layout for these open branches and touched patches, and the signature
        that decides its matrices: how many untouched branches of each length are open or
        closed, and each touched branch's length, state and which of its patches are touched
        (their conductances are in the step's key beside it)."""
        key = (flowing, tuple(int(j) for j in touched))
        found = self._layouts.get(key)
        if found is not None:
            return found
        touched_branches = tuple(sorted({int(self.branch_of[j]) for j in touched}))
        is_open = set(flowing)
        alike: dict[tuple[bool, int], list[int]] = {}
        for b, patches in enumerate(self.branches):
            if b not in touched_branches:
                alike.setdefault((b in is_open, len(patches)), []).append(b)
        kinds = sorted(alike)
        groups = [self._units(alike[k]) for k in kinds] + [self._units([b]) for b in touched_branches]
        signature = (tuple((*k, len(alike[k])) for k in kinds),
                     tuple((b in is_open, len(self.branches[b]), tuple(k for k, j in enumerate(self.branches[b])
                                                                       if j in touched)) for b in touched_branches))
        n, nt = self.size, len(touched)
        hub = np.concatenate([[self.tank], self.supply, self.ret, n + np.arange(AUX + nt + 1)]).astype(int)
        found = (exact.reduced_layout(hub, groups), signature)
        if len(self._layouts) > 256:
            self._layouts.clear()
        self._layouts[key] = found
        return found

    def _units(self, branches: list[int]) -> np.ndarray:
        return np.array([[*self.pipe[self.branches[b]], *self.cover[self.branches[b]]] for b in branches], dtype=int)

    def _augmented(self, plate_mode: str, heating: bool, scale: float, flowing: tuple[int, ...],
                   touched: np.ndarray, g: np.ndarray, gt: np.ndarray) -> sp.csr_matrix:
        """The rate matrix of the augmented state ``[T, plate, target, peltier J, lost J,
        contact J per touched patch, 1]`` (per second)."""
        p, n, nt = self.p, self.size, len(touched)
        size = n + AUX + nt + 1
        plate, target, pelt, lost, one = n + PLATE, n + TARGET, n + PELTIER_J, n + LOST_J, size - 1
        covers = self.cover[touched]
        contacts = n + AUX + np.arange(nt)
        heat = self._system(flowing, heating, scale).tocoo()
        g_pt, tau = 1.0 / p.r_plate_tank_k_w, p.peltier_tau_s
        nodes = np.arange(n)
        source = self.g_amb * p.ambient_c  # heat in from ambient and skin, per node (W)
        source[covers] += gt
        # the nodes' rows in W, divided by their capacities below
        rows = [heat.row, nodes, covers, [self.tank, self.tank], nodes]
        cols = [heat.col, nodes, covers, [self.tank, plate], np.full(n, one)]
        vals = [heat.data, -self.g_amb, -g, [-g_pt, g_pt], source]
        node_entries = sum(len(v) for v in vals)
        if plate_mode in ("lag", "idle"):  # the lag to the target; an idle plate drifts to the tank
            rows.append([plate, plate])
            cols.append([plate, target if plate_mode == "lag" else self.tank])
            vals.append([-1.0 / tau, 1.0 / tau])
        else:  # slewing
            rows.append([plate])
            cols.append([one])
            vals.append([p.peltier_rate_c_s if plate_mode == "rise" else -p.peltier_rate_c_s])
        rows += [[pelt, pelt], np.full(n + 1, lost), contacts, contacts]
        cols += [[plate, self.tank], [*nodes, one], covers, np.full(nt, one)]
        vals += [[g_pt, -g_pt], [*self.g_amb, -float(self.g_amb.sum()) * p.ambient_c], -g, gt]
        r, c, v = (np.concatenate([np.asarray(x, dtype=float if k == 2 else int) for x in part])
                   for k, part in enumerate((rows, cols, vals)))
        v[:node_entries] /= self.C[r[:node_entries]]
        return sp.csr_matrix((v, (r, c)), shape=(size, size))
