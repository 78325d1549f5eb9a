"""Two fits equal in every field, bit for bit: arrays by np.array_equal (NaN equal to NaN),
floats by == (NaN equal to NaN), everything else by ==."""

from __future__ import annotations

import dataclasses

import numpy as np


def assert_fit_equal(a, b) -> None:
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert np.array_equal(x, y, equal_nan=True), f.name
        elif isinstance(x, float):
            assert x == y or (np.isnan(x) and np.isnan(y)), f.name
        else:
            assert x == y, f.name
