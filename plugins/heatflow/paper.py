"""The ``heatflow-paper`` observer: the prototype's eq. 4, faithfully (the baseline).

    q_i = [ D(s) T_w - (R_c C_c s + 1)(q_w + q_aw) ] / [ (R_c C_w s + 1)(R_c C_c s + 1) ]
    D(s) = R_c C_w C_c s^2 + (C_w + C_c) s

with Table 1's parameters (heat / cool, both run all along and the output switched as
the network switches: heating while the Peltier plate is warmer than the tank), inputs
the pipe reading T_w and the tank reading T_co, ``q_w = (T_co - T_w) / R_w`` while the
pump runs and the patch's valve is open (0 otherwise), ``q_aw = (T_a - T_w) / R_aw`` the
ambient loss compensated with a fixed ambient temperature, as the prototype does. Discretised with the bilinear
(Tustin) transform at the tick, which maps the stable slow poles (R_c C_w, about
23 700 s, and R_c C_c, about 48 s) to stable ones and keeps the DC gain; the two
transfer functions are realised as state space.
A fixed threshold on |q_i| decides contact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal as ss

from skinframe.events.bus import ContactEvent
from skinframe.plugin.interfaces import Observer, ObserverContext
from skinframe.records import LoopState, ObserverOutput

from .events import contact_event
from .network import heating


@dataclass(frozen=True)
class Realisation:
    """One input's path of eq. 4, discrete: x+ = a x + b u, its part of q_i = c x + d u."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray


class PaperHeatFlowObserver(Observer):
    """The prototype's observer for the patches of one loop (arrays over patches)."""

    def __init__(self, context: ObserverContext) -> None:
        super().__init__(context)
        o = self.o = context.options
        dt = context.tick_s
        self.models = {
            True: self._pair(o["c_w_j_k"], o["c_c_j_k"], o["r_c_k_w"], dt),
            False: self._pair(o["c_w_cool_j_k"], o["c_c_cool_j_k"], o["r_c_cool_k_w"], dt),
        }
        n = len(context.patches)
        self.loop_index = np.array(context.patch_index, dtype=int)
        self.branch = np.array([p.branch for p in context.patches], dtype=int)
        self.x = {True: np.zeros((2, n, 2)), False: np.zeros((2, n, 2))}  # per set: per input path, patch, 2 states
        self.heating = True
        self.initialised = False
        self.names = tuple(p.name for p in context.patches)
        self.dt = dt
        self.active = np.zeros(n, dtype=bool)
        self.onset = np.zeros(n)
        self.energy = np.zeros(n)
        self.peak = np.zeros(n)

    @staticmethod
    def _pair(c_w: float, c_c: float, r_c: float, dt: float) -> tuple[Realisation, Realisation]:
        den = np.polymul([r_c * c_w, 1.0], [r_c * c_c, 1.0])
        paths = []
        for num in ([r_c * c_w * c_c, c_w + c_c, 0.0], [-r_c * c_c, -1.0]):
            a, b, c, d = ss.tf2ss(num, den)
            ad, bd, cd, dd, _ = ss.cont2discrete((a, b, c, d), dt, method="bilinear")
            paths.append(Realisation(ad, bd[:, 0], cd[0], dd[0, 0]))
        return paths[0], paths[1]

    def _inputs(self, state: LoopState, heat: bool) -> tuple[np.ndarray, np.ndarray]:
        o = self.o
        t_w = state.pipe_c[self.loop_index]
        r_w = o["r_w_k_w"] if heat else o["r_w_cool_k_w"]
        pumping = np.isfinite(state.pump_duty_pct) and state.pump_duty_pct > 0
        open_b = state.valve_open[self.branch] if len(state.valve_open) else np.ones(len(t_w), dtype=bool)
        q_w = np.where(pumping & open_b, (state.tank_c - t_w) / r_w, 0.0)
        q_aw = (o["ambient_c"] - t_w) / o["r_aw_k_w"]
        return t_w, q_w + q_aw

    def times_contacts(self) -> np.ndarray:
        """None of its patches: a threshold on the pipe's heat flow keeps no contact whole as
        the cover warms towards the skin and its heat flow falls under it."""
        return np.zeros(len(self.names), dtype=bool)

    def update(self, state: LoopState) -> ObserverOutput:
        self.heating = heating(state, self.heating)
        # both parameter sets run all along, so switching between them switches between two
        # settled estimates rather than reading one set's state through the other's matrices
        estimates = {}
        for heat, paths in self.models.items():
            t_w, q_in = self._inputs(state, heat)
            valid = state.valid[self.loop_index] & np.isfinite(t_w) & np.isfinite(q_in)
            u = (np.where(valid, t_w, 0.0), np.where(valid, q_in, 0.0))
            x = self.x[heat]
            if not self.initialised and valid.all():  # start at rest on the first readings (no start-up step)
                for k, path in enumerate(paths):
                    x[k] = np.linalg.solve(np.eye(2) - path.a, path.b)[None, :] * u[k][:, None]
            q = np.zeros(len(t_w))
            for k, path in enumerate(paths):
                q += x[k] @ path.c + path.d * u[k]
                x[k] = np.where(valid[:, None], x[k] @ path.a.T + u[k][:, None] * path.b[None, :], x[k])
            estimates[heat] = (q, valid, t_w)
        self.initialised = self.initialised or bool(estimates[True][1].all())
        q, valid, t_w = estimates[self.heating]
        q = np.where(valid, q, 0.0)
        on = valid & (np.abs(q) > self.o["threshold_w"])
        started, ended = on & ~self.active, self.active & ~on
        self.onset = np.where(started, state.t, self.onset)
        self.energy = np.where(started, 0.0, self.energy) + np.where(on, q * self.dt, 0.0)
        self.peak = np.where(started | (on & (np.abs(q) > np.abs(self.peak))), q, self.peak)
        events: list[ContactEvent] = []
        for phase, which in (("start", started), ("end", ended)):
            for i in np.flatnonzero(which):
                events.append(contact_event(self.names[i], phase, state.t, float(self.onset[i]),
                                            state.t if phase == "end" else None, float(self.peak[i]),
                                            float(self.energy[i]), float(t_w[i]), self.o["skin_c"],
                                            self.o["grasp_w_k"]))
        self.active = on
        return ObserverOutput(q, on.copy(), events)
