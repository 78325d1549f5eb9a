"""The resolution of recorded values and the floor it sets for the measurement noise R.

A thermometer that records on a grid of step q (0.01 C for a clinical probe, 0.1 C for a
household one) adds a rounding error that is uniform on [-q/2, q/2] for a signal that
moves by more than q between samples, with variance q^2 / 12. The measurement noise
variance of such data cannot be smaller than that, so an estimate of R is bounded below
by q^2 / 12; a fit that ends there has found no noise beyond the rounding (``on_bound``).

The step is read off the data: the gaps between the distinct sorted values are all
integer multiples of the smallest gap when the values lie on a grid (whatever its
offset), and are not when the values are continuous (simulated or converted data).
"""

from __future__ import annotations

import numpy as np

__all__ = ["data_resolution", "noise_floor", "R_MIN"]

#: Lower bound of R when the data show no grid (C^2): (0.1 mC)^2, far below any
#: thermometer's noise, and large enough to keep B = R + H P H^T well conditioned.
R_MIN = 1e-8

#: Values closer than this (relative to their magnitude) are the same recorded value
#: (float64 noise of a unit conversion or of a CSV round trip).
_SAME_VALUE_RTOL = 1e-9
#: A gap counts as an integer multiple of the step when gap / step is within this of an integer.
_MULTIPLE_TOL = 1e-3
#: At least this many distinct values are needed to recognise a grid at all.
_MIN_DISTINCT = 3


def data_resolution(z) -> float | None:
    """The grid step q of the measured values, or None when they lie on no grid.

    Parameters
    ----------
    z : array_like, NaN for a missing sample.

    Returns
    -------
    q : float or None
        The smallest gap between distinct values, when every gap is an integer multiple of it
        (within 1e-3) and the values are not all equal; None otherwise.
    """
    v = np.asarray(z, dtype=float).reshape(-1)
    v = np.sort(v[np.isfinite(v)])
    if v.size < _MIN_DISTINCT:
        return None
    scale = max(float(np.max(np.abs(v))), 1.0)
    gaps = np.diff(v)
    gaps = gaps[gaps > _SAME_VALUE_RTOL * scale]
    if gaps.size < _MIN_DISTINCT - 1:
        return None
    q = float(np.min(gaps))
    ratio = gaps / q
    if np.max(np.abs(ratio - np.round(ratio))) > _MULTIPLE_TOL:
        return None
    # the smallest gap carries the rounding error of two values; the whole span is
    # a larger multiple of the step and gives it more accurately
    return float((v[-1] - v[0]) / np.sum(np.round(ratio)))


def noise_floor(z) -> float:
    """The smallest admissible R for the series: q^2 / 12 on a grid of step q, else R_MIN."""
    q = data_resolution(z)
    return R_MIN if q is None else max(q * q / 12.0, R_MIN)
