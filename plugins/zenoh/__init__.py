"""The built-in ``zenoh`` transport kind: a served skin's events, telemetry, history and
control on a Zenoh network (needs the ``zenoh`` extra)."""

from __future__ import annotations

from skinframe.plugin import KindRegistry, hookimpl

from .options import SCHEMA

__all__ = ["SCHEMA"]


@hookimpl
def skinframe_register_kinds(registry: KindRegistry) -> None:
    registry.add_transport("zenoh", "skinframe_plugins.zenoh.transport:ZenohTransport", SCHEMA,
                           "Events, telemetry, history and control of the served skin on a Zenoh network.")
