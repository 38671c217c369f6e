"""The options of the ``mpc`` and ``paper-mpc`` controllers (light: imported to validate a
layout, without the solvers)."""

from __future__ import annotations

from skinframe.plugin.schema import Field

SOLVER_SCHEMA = {
    "horizon_s": Field(float, 600.0, min=1, max=7200, doc="prediction horizon"),
    "blocks": Field(int, 10, min=1, max=500, doc="move blocks over the horizon (short ones first)"),
    "disturbance_gain": Field(float, 0.3, min=0.001, max=1, doc="filter gain of the offset estimate, per period"),
    "solver": Field(str, "clarabel", doc="clarabel (auto: the same), or any qpsolvers backend by name (piqp, ...)"),
    "in_place": Field(bool, True, doc="clarabel: one persistent solver updated in place"),
    "max_iter": Field(int, 50, min=1, max=1000, doc="solver iteration limit"),
    "iterative_refinement": Field(bool, False,
                                  doc="clarabel's iterative refinement of each linear solve (on: slower; the oracle tests pass off)"),
    "fallback_s": Field(float, 10.0, min=0, max=3600, doc="follow the last good plan this long after a failed solve"),
}

MULTI_SCHEMA = {
    **SOLVER_SCHEMA,
    "solver": Field(str, "auto", doc="auto (clarabel in place for loops of fewer than 32 branches, arrow from 32), "
                                     "arrow (skinframe's interior-point solver for the loop's structure), clarabel, "
                                     "or any qpsolvers backend by name (piqp, ...)"),
    "move_weight": Field(float, 0.1, min=0, max=1e6, doc="cost of Peltier setpoint changes, per degC^2"),
    "throttle_weight": Field(float, 1e-4, min=0, max=1e6,
                             doc="cost of water hotter (colder) than a branch needs, per degC^2 and period"),
    "ambient_c": Field(float, 22.0, min=-10, max=45, doc="ambient temperature the patches lose heat to"),
    "mode_hysteresis_c": Field(float, 0.1, min=0, max=5,
                               doc="mean error that switches heating/cooling (and the heat/cool model sets)"),
    "crossing_c": Field(float, 5.0, min=0, max=20,
                        doc="how far past a closed branch's patches the supply is pulled when the mode changes "
                            "(far enough that the valve opens on a real drive, not a trickle)"),
    "soft_weight": Field(float, 1e4, min=0, min_exclusive=True, max=1e9,
                         doc="cost, per degC, period and unit of patch weight, of a supply the plan lets fall short "
                             "of an open branch's patches (an exact penalty: the plan only does so when it must, "
                             "e.g. after a touch warmed a cover past where the supply can follow)"),
    "crossing_weight": Field(float, 1.0, min=0, max=1e6,
                             doc="cost, per degC^2 and period, of a supply short of that for a closed branch "
                                 "whose patches need the mode's direction (they gain nothing until it crosses)"),
}

PAPER_SCHEMA = {
    **{k: f for k, f in SOLVER_SCHEMA.items() if k != "in_place"},
    "blocks": Field(int, 20, min=1, max=2000, doc="move blocks over the horizon"),
    "w1": Field(float, 1.0, min=0, min_exclusive=True, max=1e6, doc="weight of the tracking error (eq. 6 W1)"),
    "w2": Field(float, 1e-4, min=0, max=1e6, doc="weight of the Peltier temperature squared (eq. 6 W2)"),
    "hysteresis_c": Field(float, 0.1, min=0, max=5, doc="the pump restarts this far from the command"),
}
