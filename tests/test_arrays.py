"""The hot path's array helpers: any_set and all_set answer what .any() and .all() answer,
for every kind of array the tick has; readonly arrays refuse writes."""

from __future__ import annotations

import numpy as np
import pytest

from skinframe.arrays import all_set, any_set, readonly

ARRAYS = [np.zeros(0, bool), np.zeros(3, bool), np.ones(3, bool), np.array([False, True, False]),
          np.array([0.0, np.nan]), np.array([np.nan]), np.array([0.0, -0.0]), np.array([1.5, 2.0]), np.array([0, 3]),
          np.zeros((2, 3)), np.eye(3, dtype=bool), np.ones((2, 2), dtype=np.float32), np.array([np.inf, 1.0])]


@pytest.mark.parametrize("a", ARRAYS, ids=lambda a: f"{a.dtype}{a.shape}")
def test_any_set_and_all_set_are_any_and_all(a):
    assert any_set(a) is bool(a.any())
    assert all_set(a) is bool(a.all())


def test_a_readonly_array_refuses_a_write():
    shared = readonly(np.zeros(3))
    with pytest.raises(ValueError):
        shared[0] = 1.0
