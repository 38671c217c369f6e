"""skinframe: a framework for soft thermal robot skins.

Layouts declared in YAML (:func:`load_layout`), run by a :class:`Skin` under a
simulated or real-time clock, contact and fault events on an :class:`EventBus`, and
pluggy plugins (:data:`hookimpl`) for every device, controller, observer and sink.
"""

__version__ = "0.1.0"

from .errors import (BoardError, BoardTimeout, ConfigError, ConfigIssue, PluginError,  # noqa: E402
                     SafetyTrip, SkinframeError)
from .hookspecs import hookimpl  # noqa: E402

__all__ = [
    "__version__", "hookimpl", "SkinframeError", "ConfigError", "ConfigIssue", "PluginError",
    "BoardError", "BoardTimeout", "SafetyTrip",
]
