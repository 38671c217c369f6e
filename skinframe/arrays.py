"""Small array helpers for the tick's hot path.

``ndarray.any()`` and ``.all()`` go through a Python-level wrapper of numpy's reduction:
about 1.5 to 2.5 us on the arrays of a few patches a tick is made of, where
``np.count_nonzero`` takes about 0.5 us (its C function alone, used here, 0.35 us). A tick
asks a few dozen such questions, so the difference is a few percent of it. :func:`any_set`
and :func:`all_set` mean exactly what ``.any()`` and ``.all()`` mean, for arrays of any
dtype (NaN counts as set, as it does there).

Arrays a hot path hands out again and again instead of building them each tick (limits
that do not change, "nothing happened" answers) are made :func:`readonly`, so that a caller
that would write into one fails at once rather than change what every later tick gets.
"""

from __future__ import annotations

import importlib
from typing import Any, Callable

import numpy as np


def _c_count_nonzero() -> Callable[[Any], int]:
    """``np.count_nonzero`` is a Python wrapper (array-function dispatch, the axis argument)
    around a C function, which alone takes about half the time on a tick's small arrays: that
    function, from where numpy 2.x (``_core``) or 1.26 (``core``) keeps it, else the wrapper."""
    for module in ("numpy._core.multiarray", "numpy.core.multiarray"):
        try:
            return importlib.import_module(module).count_nonzero
        except (ImportError, AttributeError):
            continue
    return np.count_nonzero


_count_nonzero = _c_count_nonzero()


def any_set(a: np.ndarray) -> bool:
    """``a.any()``: some element is nonzero."""
    return bool(_count_nonzero(a))


def all_set(a: np.ndarray) -> bool:
    """``a.all()``: every element is nonzero (True for an empty array)."""
    return bool(_count_nonzero(a) == np.size(a))


def readonly(a: np.ndarray) -> np.ndarray:
    """``a``, no longer writeable (it is returned)."""
    a.setflags(write=False)
    return a
