"""Patch model parameter sets: what controllers and observers believe about a patch.

A patch's ``model`` in the layout is either the name of a set below or a mapping with
an optional ``base`` set and ``heat``/``cool`` overrides. Heating and cooling have
separate parameters, as identified on the prototype (docs/explanation/control.md, the prototype's table).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from types import MappingProxyType
from typing import Mapping


@dataclass(frozen=True)
class ModeParams:
    """Parameters of one direction (heating or cooling).

    Control model (FOPDT, eq. 5-7): ``tau_s`` = R_com C_com, ``dead_time_s`` = L_d,
    ``r_a_k_w`` = R_a, ``gain`` the steady-state rise of the controlled temperature per
    degC of Peltier rise above ambient (eq. 5 folds it into q_a; 1 there). Observer
    network (eq. 1-4): capacities in J/K, resistances in K/W.
    """

    tau_s: float
    dead_time_s: float
    r_a_k_w: float
    c_co_j_k: float
    c_w_j_k: float
    c_c_j_k: float
    r_co_k_w: float
    r_w_k_w: float
    r_c_k_w: float
    r_aw_k_w: float
    gain: float = 1.0


@dataclass(frozen=True)
class ThermalModel:
    """A patch's heat and cool parameter sets, and the name of the set it came from."""

    name: str
    heat: ModeParams
    cool: ModeParams


WATER_J_PER_ML_K = 4.186


def conductance_w_k(r_k_w: float) -> float:
    """1 / ``r_k_w``, and 0 for an infinite resistance (no path)."""
    return 0.0 if math.isinf(r_k_w) else 1.0 / r_k_w


def flow_capacity_w_k(flow_ml_min: float) -> float:
    """Heat capacity rate (W/K) of a water flow given in mL/min: what it carries per degC."""
    return flow_ml_min / 60.0 * WATER_J_PER_ML_K


PARAM_NAMES: tuple[str, ...] = tuple(f.name for f in fields(ModeParams))


@dataclass(frozen=True)
class LumpedNetwork:
    """The lumped network of one patch that an observer assumes (docs/explanation/contact-detection.md):
    a pipe node, which the water feeds, and a cover node, which the contact heat enters,
    each losing heat to ambient. ``coupling`` is ``advective`` (the water carries heat:
    the pipe gets ``flow x c_p x (T_feed - T_pipe)``, the first patch of a branch being fed
    the tank's water through a supply tube) or ``conductive`` (the prototype's: the tank
    couples to each pipe through ``r_w`` while the pump runs). ``*_cool_*`` values hold
    while the Peltier cools. An observer that assumes such a network takes its values as
    options of these names, which is what ``skinframe tune`` writes.
    """

    coupling: str
    ambient_c: float
    c_pipe_j_k: float
    c_cover_j_k: float
    r_pipe_cover_k_w: float
    r_pipe_cover_cool_k_w: float
    r_pipe_amb_k_w: float
    r_cover_amb_k_w: float
    r_w_k_w: float
    r_w_cool_k_w: float
    tube_c_j_k: float
    tube_r_amb_k_w: float

# Table 1 of the prototype, experiment 1 (cover temperature controlled).
_PAPER_HEAT = ModeParams(tau_s=500.0, dead_time_s=45.0, r_a_k_w=0.2, c_co_j_k=1152.57, c_w_j_k=197.41,
                         c_c_j_k=0.40, r_co_k_w=0.09, r_w_k_w=6.00, r_c_k_w=120.12, r_aw_k_w=2.1)
_PAPER_COOL = ModeParams(tau_s=450.0, dead_time_s=30.0, r_a_k_w=0.3, c_co_j_k=1152.57, c_w_j_k=182.79,
                         c_c_j_k=0.10, r_co_k_w=0.09, r_w_k_w=5.56, r_c_k_w=30.03, r_aw_k_w=2.1)

# The default sets describe the built-in simulator's default preset as identified by a
# step test on it (`skinframe bench sim` prints the identification): the cover, and the
# pipe for patches controlled on their pipe temperature. Network values are the
# simulator's own.
_DEFAULT_HEAT = ModeParams(tau_s=396.0, dead_time_s=35.0, r_a_k_w=0.2, c_co_j_k=1150.0, c_w_j_k=10.0,
                           c_c_j_k=200.0, r_co_k_w=0.02, r_w_k_w=0.048, r_c_k_w=2.0, r_aw_k_w=20.0, gain=0.932)
_DEFAULT_PIPE = replace(_DEFAULT_HEAT, tau_s=31.0, dead_time_s=8.0, gain=0.975)

MODEL_SETS: Mapping[str, ThermalModel] = MappingProxyType({
    "paper": ThermalModel("paper", _PAPER_HEAT, _PAPER_COOL),
    # Table 1, experiment 2 (pipe temperature controlled): only the FOPDT and R_a differ.
    "paper-pipe": ThermalModel(
        "paper-pipe",
        replace(_PAPER_HEAT, tau_s=500.0, r_a_k_w=0.3),
        replace(_PAPER_COOL, tau_s=410.0, r_a_k_w=0.7),
    ),
    "default": ThermalModel("default", _DEFAULT_HEAT, _DEFAULT_HEAT),
    "default-pipe": ThermalModel("default-pipe", _DEFAULT_PIPE, _DEFAULT_PIPE),
    # The simulator's `paper` preset (Table 1's network) as a step test identifies it:
    # its FOPDT differs from Table 1's (longer dead time, gain about 0.26 above ambient).
    "sim-paper": ThermalModel(
        "sim-paper",
        replace(_PAPER_HEAT, tau_s=357.0, dead_time_s=127.0, gain=0.256),
        replace(_PAPER_COOL, tau_s=344.0, dead_time_s=95.0, gain=0.271),
    ),
    "sim-paper-pipe": ThermalModel(
        "sim-paper-pipe",
        replace(_PAPER_HEAT, tau_s=349.0, dead_time_s=83.0, gain=0.256),
        replace(_PAPER_COOL, tau_s=343.0, dead_time_s=83.0, gain=0.271),
    ),
})


def for_role(model: ThermalModel, controlled_on_pipe: bool) -> ThermalModel:
    """The ``-pipe`` variant of a named set for a patch controlled on its pipe, where one exists."""
    if controlled_on_pipe and f"{model.name}-pipe" in MODEL_SETS:
        return MODEL_SETS[f"{model.name}-pipe"]
    return model


def build_model(base: str, heat: Mapping[str, float], cool: Mapping[str, float]) -> ThermalModel:
    """The named set ``base`` with ``heat`` and ``cool`` overrides applied."""
    model = MODEL_SETS[base]
    if not heat and not cool:
        return model
    return ThermalModel(f"{base}+overrides", replace(model.heat, **heat), replace(model.cool, **cool))


@dataclass(frozen=True)
class ModelSet:
    """A layout's own named model set (its ``models:`` section, what ``skinframe tune
    --write`` writes): a named base set, overrides for every patch, and each patch's own.

    A patch the set does not list gets the base with the set-wide overrides.
    """

    name: str
    base: str
    heat: Mapping[str, float]
    cool: Mapping[str, float]
    patches: Mapping[str, tuple[Mapping[str, float], Mapping[str, float]]]

    def for_patch(self, patch: str) -> ThermalModel:
        """The model of ``patch`` under this set."""
        own_heat, own_cool = self.patches.get(patch, ({}, {}))
        base = MODEL_SETS[self.base]
        name = f"{self.name}:{patch}" if patch in self.patches else self.name
        return ThermalModel(name, replace(base.heat, **{**self.heat, **own_heat}),
                            replace(base.cool, **{**self.cool, **own_cool}))
