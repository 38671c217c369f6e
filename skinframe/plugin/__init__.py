"""The plugin API: everything a plugin author needs, in one place.

A plugin is a module (or object) with hook implementations (:data:`hookimpl`); most
register kinds from ``skinframe_register_kinds(registry)``: devices (:class:`Device` with
:class:`SensorSource`, :class:`LoopActuator` or both), :class:`Controller`,
:class:`Observer` and :class:`Sink` subclasses, each with a schema of :class:`Field`.
See ``docs/guide/writing-a-plugin.md``.

Names are imported on first use, so that registering kinds stays cheap.
"""

from typing import TYPE_CHECKING

from skinframe._lazy import lazy_exports

if TYPE_CHECKING:
    from skinframe.errors import BoardError, BoardTimeout, PluginError
    from skinframe.records import (
                                   ActuatorStatus,
                                   BoardCommand,
                                   ChannelFrame,
                                   ChannelStatus,
                                   ContactEvent,
                                   ControlEvent,
                                   EventsLost,
                                   FaultEvent,
                                   LoopCommand,
                                   LoopState,
                                   ObserverOutput,
                                   TickInfo,
    )

    from .durable import DurableSink
    from .hookspecs import hookimpl
    from .interfaces import (
                                   Controller,
                                   ControllerContext,
                                   Device,
                                   DeviceContext,
                                   LoopActuator,
                                   LoopView,
                                   Observer,
                                   ObserverContext,
                                   ScenarioTarget,
                                   SensorSource,
                                   Sink,
                                   SinkContext,
                                   SkinView,
                                   Transport,
                                   TransportContext,
                                   TransportHost,
    )
    from .registry import KindRegistry
    from .schema import REQUIRED, Field, Schema, defaults

_HOME = {
    **dict.fromkeys(("BoardError", "BoardTimeout", "PluginError"), "skinframe.errors"),
    **dict.fromkeys(("ActuatorStatus", "BoardCommand", "ChannelFrame", "ChannelStatus", "ContactEvent", "ControlEvent",
                     "EventsLost", "FaultEvent", "LoopCommand", "LoopState", "ObserverOutput", "TickInfo"), "skinframe.records"),
    "DurableSink": "skinframe.plugin.durable",
    "hookimpl": "skinframe.plugin.hookspecs",
    **dict.fromkeys(("Controller", "ControllerContext", "Device", "DeviceContext", "LoopActuator", "LoopView",
                     "Observer", "ObserverContext", "ScenarioTarget", "SensorSource", "Sink", "SinkContext",
                     "SkinView", "Transport", "TransportContext", "TransportHost"), "skinframe.plugin.interfaces"),
    "KindRegistry": "skinframe.plugin.registry",
    **dict.fromkeys(("REQUIRED", "Field", "Schema", "defaults"), "skinframe.plugin.schema"),
}

__all__ = [
    "hookimpl", "KindRegistry", "Field", "REQUIRED", "Schema", "defaults",
    "Device", "DeviceContext", "SensorSource", "LoopActuator", "ScenarioTarget",
    "Controller", "ControllerContext", "Observer", "ObserverContext", "Sink", "SinkContext", "DurableSink",
    "SkinView", "LoopView", "Transport", "TransportContext", "TransportHost",
    "ActuatorStatus", "BoardCommand", "ChannelFrame", "ChannelStatus", "LoopCommand", "LoopState", "ObserverOutput",
    "ContactEvent", "FaultEvent", "ControlEvent", "EventsLost", "TickInfo",
    "PluginError", "BoardError", "BoardTimeout",
]


__getattr__, __dir__ = lazy_exports("skinframe.plugin", globals(), _HOME, __all__)
