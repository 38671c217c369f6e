"""Deprecated: import from ``skinframe.records`` (or the facades ``skinframe`` and ``skinframe.plugin``).

This module re-exports the old names for one release and warns when imported.
"""

import warnings

from skinframe.records import *  # noqa: F401,F403
from skinframe.records import __all__  # noqa: F401

warnings.warn("skinframe.types is deprecated; import from skinframe.records (or the skinframe and skinframe.plugin "
              "facades)", DeprecationWarning, stacklevel=2)
