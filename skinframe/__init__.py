"""skinframe: a framework for soft thermal robot skins.

Layouts declared in YAML (:func:`load_layout`), run by a :class:`Skin` under a
simulated or real-time clock, contact and fault events on its bus (``skin.subscribe``) or
from a daemon (:class:`Client`), and pluggy plugins (:data:`hookimpl`) for every device,
controller, observer and sink. Plugin authors find their API in :mod:`skinframe.plugin`.

Everything here is imported on first use, so ``import skinframe`` stays cheap.
"""

from __future__ import annotations

import time as _time
from typing import TYPE_CHECKING

from ._lazy import lazy_exports
from .errors import (
    AlreadyRunning,
    BoardError,
    BoardTimeout,
    ClientError,
    ConfigError,
    ConfigIssue,
    DaemonLost,
    DaemonUnreachable,
    FrameError,
    LineError,
    MappingError,
    PlotUnavailable,
    PluginError,
    SafetyTrip,
    SkinframeError,
)

#: When the package was first imported (``time.monotonic()``): the start of a ``skinframe``
#: command, its imports of numpy and the plugins included, the interpreter's own start before
#: it (some 20 ms) not. (The kernel's start time of the process is its fork's: a shell that
#: runs a command as the last of a chain execs it in the process it forked for the chain.)
IMPORTED_MONOTONIC_S = _time.monotonic()

__version__ = "0.1.0"

if TYPE_CHECKING:
    from .config import load_layout, parse_layout
    from .config.scenario import load_scenario
    from .engine.clocks import Clock, RealTimeClock, SimulatedClock
    from .engine.skin import Skin
    from .events.bus import EventBus, EventFilter, Subscription
    from .plugin.hookspecs import hookimpl
    from .records import ContactEvent, ControlEvent, EventsLost, FaultEvent, LoopState, RunSummary, TickInfo
    from .service.client import Client
    from .service.daemon import Daemon

_LAZY = {
    "load_layout": "skinframe.config", "parse_layout": "skinframe.config",
    "load_scenario": "skinframe.config.scenario",
    "Skin": "skinframe.engine.skin",
    "Clock": "skinframe.engine.clocks", "SimulatedClock": "skinframe.engine.clocks",
    "RealTimeClock": "skinframe.engine.clocks",
    "EventBus": "skinframe.events.bus", "EventFilter": "skinframe.events.bus", "Subscription": "skinframe.events.bus",
    "ContactEvent": "skinframe.records", "FaultEvent": "skinframe.records", "ControlEvent": "skinframe.records",
    "EventsLost": "skinframe.records",
    "LoopState": "skinframe.records", "RunSummary": "skinframe.records", "TickInfo": "skinframe.records",
    "Client": "skinframe.service.client", "Daemon": "skinframe.service.daemon",
    "hookimpl": "skinframe.plugin.hookspecs",
}

__all__ = [
    "__version__",
    # layouts and runs
    "load_layout", "parse_layout", "load_scenario", "Skin", "RunSummary", "TickInfo", "LoopState",
    "Clock", "SimulatedClock", "RealTimeClock",
    # events
    "ContactEvent", "FaultEvent", "ControlEvent", "EventsLost", "EventBus", "EventFilter", "Subscription",
    # the service
    "Daemon", "Client",
    # plugins
    "hookimpl",
    # errors
    "SkinframeError", "ConfigError", "ConfigIssue", "MappingError", "PluginError", "BoardError", "BoardTimeout",
    "FrameError", "LineError", "SafetyTrip", "AlreadyRunning", "ClientError", "DaemonUnreachable",
    "DaemonLost", "PlotUnavailable",
]


__getattr__, __dir__ = lazy_exports("skinframe", globals(), _LAZY, __all__)
