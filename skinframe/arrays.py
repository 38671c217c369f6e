"""Small array helpers for the tick's hot path.

``ndarray.any()`` and ``.all()`` go through a Python-level wrapper of numpy's reduction:
about 1.5 to 2.5 us on the arrays of a few patches a tick is made of, where
``np.count_nonzero`` takes about 0.5 us. A tick asks a few dozen such questions, so the
difference is a few percent of it. :func:`any_set` and :func:`all_set` mean exactly what
``.any()`` and ``.all()`` mean, for arrays of any dtype (NaN counts as set, as it does there).

Arrays a hot path hands out again and again instead of building them each tick (limits
that do not change, "nothing happened" answers) are made :func:`readonly`, so that a caller
that would write into one fails at once rather than change what every later tick gets.
"""

from __future__ import annotations

import numpy as np


def any_set(a: np.ndarray) -> bool:
    """``a.any()``: some element is nonzero."""
    return bool(np.count_nonzero(a))


def all_set(a: np.ndarray) -> bool:
    """``a.all()``: every element is nonzero (True for an empty array)."""
    return bool(np.count_nonzero(a) == np.size(a))


def readonly(a: np.ndarray) -> np.ndarray:
    """``a``, no longer writeable (it is returned)."""
    a.setflags(write=False)
    return a
