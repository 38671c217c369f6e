"""Physical parameters of the simulated loop, and the named presets.

``default`` is a plausible water loop (300 mL/min class pump, short tubes, a gel cover
of 200 J/K, some 50 g of gel) calibrated so that a step test from Peltier setpoint to cover
temperature identifies a first-order-plus-dead-time model inside Table 1's range
(``skinframe bench sim`` prints the identification). ``paper`` uses the prototype's
Table 1 network directly: tank coupled to each pipe through R_w while the pump runs
(no tube transport), pipe losing to ambient through R_aw, heat and cool resistances.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any, Mapping


@dataclass(frozen=True)
class SimParams:
    """The lumped network of one loop (units in the names; every patch alike)."""

    ambient_c: float = 22.0
    peltier_tau_s: float = 10.0
    peltier_rate_c_s: float = 1.0
    c_tank_j_k: float = 1150.0
    r_plate_tank_k_w: float = 0.02
    r_tank_amb_k_w: float = 8.0
    tube_c_j_k: float = 40.0
    tube_segments: int = 8
    tube_r_amb_k_w: float = 6.0
    c_pipe_j_k: float = 10.0
    c_cover_j_k: float = 200.0
    r_pipe_cover_k_w: float = 2.0
    r_pipe_amb_k_w: float = 20.0
    r_cover_amb_k_w: float = 40.0
    # "advective": water carries heat along tubes and pipes (plug flow through segments).
    # "conductive": the paper's network, tank-to-pipe resistance r_w while the pump runs.
    coupling: str = "advective"
    r_w_k_w: float = 6.0
    r_w_cool_k_w: float = 6.0
    r_pipe_cover_cool_k_w: float = 2.0


PRESETS: Mapping[str, SimParams] = {
    "default": SimParams(),
    "paper": SimParams(
        c_tank_j_k=1152.57, r_plate_tank_k_w=0.09, r_tank_amb_k_w=20.0,
        tube_c_j_k=0.0, tube_segments=0,
        c_pipe_j_k=197.41, c_cover_j_k=0.40, r_pipe_cover_k_w=120.12, r_pipe_cover_cool_k_w=30.03,
        r_pipe_amb_k_w=2.1, r_cover_amb_k_w=float("inf"),
        coupling="conductive", r_w_k_w=6.00, r_w_cool_k_w=5.56,
    ),
}

OVERRIDABLE: tuple[str, ...] = tuple(f.name for f in fields(SimParams) if f.name != "coupling")


def params_for(preset: str, overrides: Mapping[str, Any]) -> SimParams:
    """The preset's parameters with every non-None override applied."""
    params = PRESETS[preset]
    given = {k: v for k, v in overrides.items() if k in OVERRIDABLE and v is not None}
    if "r_pipe_cover_k_w" in given and "r_pipe_cover_cool_k_w" not in given and params.coupling == "advective":
        given["r_pipe_cover_cool_k_w"] = given["r_pipe_cover_k_w"]
    return replace(params, **given)
