"""Contact observers: ``heatflow`` (the default) and ``heatflow-paper`` (the prototype's eq. 4)."""

from __future__ import annotations

from skinframe.plugin import KindRegistry, hookimpl

from .options import PAPER_SCHEMA, SCHEMA


@hookimpl
def skinframe_register_kinds(registry: KindRegistry) -> None:
    registry.add_observer("heatflow", "skinframe_plugins.heatflow.observer:HeatFlowObserver", SCHEMA,
                          "Contact heat flow and contact events for the patches of one loop (the default observer).")
    registry.add_observer("heatflow-paper", "skinframe_plugins.heatflow.paper:PaperHeatFlowObserver", PAPER_SCHEMA,
                          "The prototype's observer for the patches of one loop (arrays over patches).")
