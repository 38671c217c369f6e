"""Model predictive control: ``paper-mpc`` (the prototype's) and ``mpc`` (a shared loop)."""

from __future__ import annotations

from skinframe import hookimpl
from skinframe.registry import KindRegistry

from . import multi, paper


@hookimpl
def skinframe_register_kinds(registry: KindRegistry) -> None:
    registry.add_controller("mpc", multi.MultiPatchMPC, multi.SCHEMA)
    registry.add_controller("paper-mpc", paper.PaperMPC, paper.SCHEMA)
