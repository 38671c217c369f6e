"""Deprecated: import from ``skinframe.plugin.schema`` (or the facades ``skinframe`` and ``skinframe.plugin``).

This module re-exports the old names for one release and warns when imported.
"""

import warnings

from skinframe.plugin.schema import *  # noqa: F401,F403
from skinframe.plugin.schema import __all__  # noqa: F401

warnings.warn("skinframe.schema is deprecated; import from skinframe.plugin.schema (or the skinframe and skinframe.plugin "
              "facades)", DeprecationWarning, stacklevel=2)
