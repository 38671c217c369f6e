"""Deprecated: import from ``skinframe.engine.skin`` (or the facades ``skinframe`` and ``skinframe.plugin``).

This module re-exports the old names for one release and warns when imported.
"""

import warnings

from skinframe.engine.skin import *  # noqa: F401,F403
from skinframe.engine.skin import __all__  # noqa: F401

warnings.warn("skinframe.session is deprecated; import from skinframe.engine.skin (or the skinframe and skinframe.plugin "
              "facades)", DeprecationWarning, stacklevel=2)
