"""Model predictive control: ``paper-mpc`` (the prototype's) and ``mpc`` (a shared loop)."""

from __future__ import annotations

from skinframe.plugin import KindRegistry, hookimpl

from .options import MULTI_SCHEMA, PAPER_SCHEMA


@hookimpl
def skinframe_register_kinds(registry: KindRegistry) -> None:
    registry.add_controller("mpc", "skinframe_plugins.mpc.multi:MultiPatchMPC", MULTI_SCHEMA,
                            "Peltier trajectory and branch drives for every patch of a shared loop (see module doc).")
    registry.add_controller("paper-mpc", "skinframe_plugins.mpc.paper:PaperMPC", PAPER_SCHEMA,
                            "The prototype's MPC (see module doc).")
