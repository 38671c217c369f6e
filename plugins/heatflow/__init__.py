"""Contact observers: ``heatflow`` (the default) and ``heatflow-paper`` (the prototype's eq. 4)."""

from __future__ import annotations

from skinframe import hookimpl
from skinframe.registry import KindRegistry

from . import observer, paper


@hookimpl
def skinframe_register_kinds(registry: KindRegistry) -> None:
    registry.add_observer("heatflow", observer.HeatFlowObserver, observer.SCHEMA)
    registry.add_observer("heatflow-paper", paper.PaperHeatFlowObserver, paper.SCHEMA)
