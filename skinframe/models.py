"""Patch model parameter sets: what controllers and observers believe about a patch.

A patch's ``model`` in the layout is either the name of a set below or a mapping with
an optional ``base`` set and ``heat``/``cool`` overrides. Heating and cooling have
separate parameters, as identified on the prototype (DESIGN.md, Table 1).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from types import MappingProxyType
from typing import Mapping


@dataclass(frozen=True)
class ModeParams:
    """Parameters of one direction (heating or cooling).

    Control model (FOPDT, eq. 5-7): ``tau_s`` = R_com C_com, ``dead_time_s`` = L_d,
    ``r_a_k_w`` = R_a. Observer network (eq. 1-4): capacities in J/K, resistances in K/W.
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


@dataclass(frozen=True)
class ThermalModel:
    """A patch's heat and cool parameter sets, and the name of the set it came from."""

    name: str
    heat: ModeParams
    cool: ModeParams


PARAM_NAMES: tuple[str, ...] = tuple(f.name for f in fields(ModeParams))

# Table 1 of the prototype, experiment 1 (cover temperature controlled).
_PAPER_HEAT = ModeParams(tau_s=500.0, dead_time_s=45.0, r_a_k_w=0.2, c_co_j_k=1152.57, c_w_j_k=197.41,
                         c_c_j_k=0.40, r_co_k_w=0.09, r_w_k_w=6.00, r_c_k_w=120.12, r_aw_k_w=2.1)
_PAPER_COOL = ModeParams(tau_s=450.0, dead_time_s=30.0, r_a_k_w=0.3, c_co_j_k=1152.57, c_w_j_k=182.79,
                         c_c_j_k=0.10, r_co_k_w=0.09, r_w_k_w=5.56, r_c_k_w=30.03, r_aw_k_w=2.1)

# The default set describes the built-in simulator's default preset, as identified by a
# step test on it (`skinframe bench sim` prints the identification). The network values
# are the simulator's own defaults.
_DEFAULT_HEAT = ModeParams(tau_s=405.0, dead_time_s=38.0, r_a_k_w=0.2, c_co_j_k=1150.0, c_w_j_k=60.0,
                           c_c_j_k=50.0, r_co_k_w=0.02, r_w_k_w=0.048, r_c_k_w=10.0, r_aw_k_w=20.0)
_DEFAULT_COOL = _DEFAULT_HEAT

MODEL_SETS: Mapping[str, ThermalModel] = MappingProxyType({
    "paper": ThermalModel("paper", _PAPER_HEAT, _PAPER_COOL),
    # Table 1, experiment 2 (pipe temperature controlled): only the FOPDT and R_a differ.
    "paper-pipe": ThermalModel(
        "paper-pipe",
        replace(_PAPER_HEAT, tau_s=500.0, r_a_k_w=0.3),
        replace(_PAPER_COOL, tau_s=410.0, r_a_k_w=0.7),
    ),
    "default": ThermalModel("default", _DEFAULT_HEAT, _DEFAULT_COOL),
})


def build_model(base: str, heat: Mapping[str, float], cool: Mapping[str, float]) -> ThermalModel:
    """The named set ``base`` with ``heat`` and ``cool`` overrides applied."""
    model = MODEL_SETS[base]
    if not heat and not cool:
        return model
    return ThermalModel(f"{base}+overrides", replace(model.heat, **heat), replace(model.cool, **cool))
