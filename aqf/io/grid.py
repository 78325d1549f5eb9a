"""Timestamped samples onto the model's regular grid.

A series of the model is a regular grid t_k = start + k tau (k = 0..n-1) with missing slots
(the filter skips the update there). Samples that come with timestamps are placed on it:

* the interval tau is given, or inferred from the timestamps (:func:`infer_grid`);
* a sample within ``tolerance * tau`` of a grid time takes that slot, gaps of whole
  intervals become missing slots;
* anything else (off-grid samples, two samples in one slot, duplicated or decreasing
  timestamps) is irregular sampling and refused, unless the caller asks for
  :func:`resample_mean`, the documented rule for irregular devices;
* the grid may not grow without bound: at most ``max_slots`` slots, and at most
  ``max_slot_ratio`` slots per observed sample (10 samples months apart on a 1-minute grid
  would otherwise expand to millions of slots).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import InputError, InputErrors

__all__ = [
    "DEFAULT_TOLERANCE",
    "MAX_SLOTS",
    "MAX_SLOT_RATIO",
    "GridPlacement",
    "IrregularSamplingError",
    "place_on_grid",
    "infer_grid",
    "check_grid_size",
    "grid_values",
    "resample_mean",
    "count_gaps",
]

#: Allowed distance of a timestamp from its grid time, as a fraction of the interval.
DEFAULT_TOLERANCE = 0.1
#: Most slots one series may have (a million 5-minute slots are 9.5 years; 8 MB of floats).
MAX_SLOTS = 1_000_000
#: Most slots per observed sample: a grid at least 1 % observed.
MAX_SLOT_RATIO = 100.0
#: Bad rows kept in one error (the message counts them all).
MAX_ITEMS = 100


class IrregularSamplingError(InputErrors):
    """The timestamps do not lie on one regular grid (off-grid, two in a slot, unsorted)."""


@dataclass(frozen=True, eq=False)
class GridPlacement:
    """Where samples sit on the grid.

    Attributes
    ----------
    interval_minutes : float
        tau.
    origin_minutes : float
        Time of slot 0 minus the time of the first sample (0 when tau was given).
    slots : (n,) int
        The slot of every sample, increasing, ``slots[0] == 0``.
    """

    interval_minutes: float
    origin_minutes: float
    slots: np.ndarray

    @property
    def size(self) -> int:
        return int(self.slots[-1]) + 1


def _default_names(where: str) -> Callable[[int], str]:
    return lambda i: f"{where}[{i}]"


def _raise_items(cls, items, summary):
    items = list(items)
    head = items[:MAX_ITEMS]
    raise cls(head, f"{summary} ({len(items)} in all); first: {head[0][0]}: {head[0][1]}")


def check_order(offsets: np.ndarray, names: Callable[[int], str]) -> None:
    """IrregularSamplingError listing every duplicated or decreasing timestamp."""
    steps = offsets[1:] - offsets[:-1]
    if (steps > 0).all():
        return
    bad = (steps <= 0).nonzero()[0] + 1
    if len(bad):
        items = [(names(i), f"duplicate timestamp (same as {names(i - 1)})" if steps[i - 1] == 0
                  else f"timestamps not increasing: earlier than {names(i - 1)}") for i in bad]
        _raise_items(IrregularSamplingError, items, "non-monotonic or duplicate timestamps")


def place_on_grid(offsets_minutes, *, interval_minutes: float | None = None,
                  tolerance: float = DEFAULT_TOLERANCE, names: Callable[[int], str] | None = None,
                  where: str = "samples") -> GridPlacement:
    """Place samples at ``offsets_minutes`` (from the first sample) on a regular grid.

    Parameters
    ----------
    offsets_minutes : (n,) float
        Time of each sample minus the time of the first, in minutes, in input order.
    interval_minutes : float, optional
        tau; inferred by :func:`infer_grid` when not given (needs two samples).
    tolerance : float
        A sample may be ``tolerance * tau`` from its grid time.
    names : callable, optional
        ``names(i)`` is the field of sample i in errors (e.g. ``"line 7.time"``).
    where : str
        The field of the whole series in errors.

    Raises
    ------
    IrregularSamplingError
        Duplicated or decreasing timestamps, samples off the grid, two samples in one slot;
        every offending sample is listed.
    InputError
        No sample, or one sample and no interval.
    """
    names = names or _default_names(where)
    offsets = np.asarray(offsets_minutes, dtype=float)
    n = len(offsets)
    if n == 0:
        raise InputError("empty series: no sample", field=where)
    check_order(offsets, names)
    if interval_minutes is None:
        if n < 2:
            raise InputError("cannot infer the interval from one sample; give interval_minutes",
                             field="interval_minutes")
        interval, origin, slots = infer_grid(offsets, tolerance)
    else:
        interval, origin = float(interval_minutes), 0.0
        slots = np.rint(offsets / interval).astype(np.int64)
    tol = tolerance * interval
    off_grid = (np.abs(offsets - origin - slots * interval) > tol).nonzero()[0]
    if len(off_grid):
        prev = np.r_[0.0, offsets[:-1]]
        items = [(names(i), f"{offsets[i] - prev[i]:.3g} min after the previous sample: not a whole multiple "
                  f"of the {interval:g} min interval (tolerance {tol:.3g} min)") for i in off_grid]
        _raise_items(IrregularSamplingError, items,
                     f"irregular sampling: {len(off_grid)} of {n} timestamps are off the regular {interval:g} min "
                     f"grid by more than {tol:.3g} min")
    same = ((slots[1:] - slots[:-1]) == 0).nonzero()[0] + 1
    if len(same):
        items = [(names(i), f"falls on the same {interval:g} min slot as {names(i - 1)}") for i in same]
        _raise_items(IrregularSamplingError, items, "irregular sampling: two samples in one slot")
    return GridPlacement(interval, origin, slots - slots[0])


def infer_grid(offsets, tolerance: float = DEFAULT_TOLERANCE) -> tuple[float, float, np.ndarray]:
    """The interval, the grid origin and the slot of every sample, from the timestamps alone.

    A first interval from the differences that are 1-3 times their median; devices sample at
    round intervals, so the roundest value (whole minutes, 10 s, seconds) that this estimate
    cannot tell apart (3 standard errors) is taken, so long gaps still land on the right
    slot despite jitter. Slots are counted from the last on-grid sample (jitter does not
    accumulate, an off-grid sample does not shift the ones after it). The interval and origin
    are then the least-squares line through (slot, time) of the on-grid samples, reported as
    a round value when that moves no sample by more than a quarter of the tolerance.
    Off-grid samples are left for the caller to report.
    """
    offsets = np.asarray(offsets, dtype=float)
    steps = offsets[1:] - offsets[:-1]
    low, high = steps.min(), steps.max()
    if high - low <= 1e-9 * high:
        # equal steps (a device clock without jitter): every rule below gives the step itself,
        # the slots 0..n-1 and origin 0, so skip to the rounding
        interval, origin, slots = 0.5 * float(low + high), 0.0, np.arange(len(offsets))
    else:
        interval, origin, slots = _fit_grid(offsets, steps, tolerance)
    for unit in (1.0, 1.0 / 6.0, 1.0 / 60.0, 1.0 / 60000.0):  # minutes, 10 s, seconds, milliseconds
        nice = round(interval / unit) * unit
        if nice > 0 and abs(nice - interval) * max(int(slots[-1]), 1) <= 0.25 * tolerance * interval:
            return nice, origin, slots
    return round(interval * 60000.0) / 60000.0, origin, slots


def _fit_grid(offsets, steps, tolerance):
    """Interval, origin and slots of jittered samples (the first stages of :func:`infer_grid`)."""
    median = np.partition(steps, len(steps) // 2)[len(steps) // 2]
    multiple = np.rint(steps / median)
    used = (multiple >= 1) & (multiple <= 3) & (np.abs(steps - multiple * median) <= tolerance * median)
    d_used, m_used = steps[used], multiple[used]
    count = float(m_used.sum())
    interval = float(d_used.sum()) / count if count else float(median)
    if len(d_used) >= 3:
        res = d_used - m_used * interval
        sd = math.sqrt(float(res @ res) / (len(res) - 1))
        uncertainty = 3.0 * sd * math.sqrt(len(res)) / count
    else:
        uncertainty = tolerance * interval
    for unit in (1.0, 1.0 / 6.0, 1.0 / 60.0):  # whole minutes, 10 s, whole seconds
        nice = round(interval / unit) * unit
        if nice > 0 and abs(nice - interval) <= uncertainty:
            interval = nice
            break
    slots, regular = _slots_from_anchor(offsets, steps, interval, tolerance)
    origin = 0.0
    if len(regular) >= 2 and slots[regular[-1]] > 0:
        ks = slots[regular].astype(float)
        ts = offsets[regular]
        km, tm = ks.mean(), ts.mean()
        var = float(((ks - km) ** 2).sum())
        if var > 0:
            interval = float(((ks - km) * (ts - tm)).sum()) / var
            origin = tm - interval * km
    return interval, origin, slots


def _slots_from_anchor(offsets, steps, interval, tolerance):
    """Slot of each sample counted from the last on-grid sample; the on-grid indices."""
    multiple = np.maximum(1, np.rint(steps / interval)).astype(np.int64)
    if (np.abs(steps - multiple * interval) <= tolerance * interval).all():  # the usual case, at numpy speed
        slots = np.zeros(len(offsets), dtype=np.int64)
        np.cumsum(multiple, out=slots[1:])
        return slots, np.arange(len(offsets))
    slots, regular = [0], [0]
    anchor = 0
    for i in range(1, len(offsets)):
        d = offsets[i] - offsets[anchor]
        m = max(1, round(d / interval))
        slots.append(slots[anchor] + m)
        if abs(d - m * interval) <= tolerance * interval:
            regular.append(i)
            anchor = i
    return np.array(slots, dtype=np.int64), np.array(regular, dtype=np.int64)


def check_grid_size(size: int, n_observed: int, interval_minutes: float, *, max_slots: int = MAX_SLOTS,
                    max_slot_ratio: float = MAX_SLOT_RATIO, field: str = "samples") -> None:
    """InputError naming ``field`` when a grid of ``size`` slots is too large for its data.

    Limits: ``size <= max_slots`` and ``size <= max_slot_ratio * n_observed``.
    """
    if size > max_slots:
        raise InputError(f"the samples span {size} intervals of {interval_minutes:g} min "
                         f"(at most {max_slots} slots per series)", field=field)
    if size > max_slot_ratio * max(n_observed, 1):
        raise InputError(f"the samples span {size} intervals of {interval_minutes:g} min but only {n_observed} "
                         f"are observed: more than {max_slot_ratio:g} slots per observed sample "
                         "(check the interval and the time column)", field=field)


def grid_values(slots: np.ndarray, values: np.ndarray, size: int) -> np.ndarray:
    """(size,) values with ``values[i]`` at ``slots[i]`` and NaN elsewhere."""
    if size == len(values):  # no gap: slots are 0..n-1
        return np.array(values, dtype=float)
    grid = np.full(size, np.nan)
    grid[slots] = values
    return grid


def resample_mean(seconds, values, interval_minutes: float, *, max_slots: int = MAX_SLOTS,
                  max_slot_ratio: float = MAX_SLOT_RATIO, field: str = "samples"):
    """Irregular samples onto the regular grid: the mean of the samples in each slot.

    The grid is aligned to whole multiples of tau since 1970-01-01T00:00Z, and slot k covers
    [t_k - tau/2, t_k + tau/2) around its grid time t_k = start + k tau, with t_0 the grid
    time nearest the first sample. A slot's value is the mean of its observed samples (a
    missing value is not averaged in); a slot without any is missing.

    Parameters
    ----------
    seconds : (n,) float
        Sample times, seconds since the epoch (any order).
    values : (n,) float
        Sample values, NaN missing.
    interval_minutes : float
        tau.
    max_slots, max_slot_ratio, field
        The limits of :func:`check_grid_size`, checked before the grid is allocated.

    Returns
    -------
    start_seconds : float
        t_0 in seconds since the epoch.
    grid : (size,) float
        Slot means, NaN for empty slots.
    counts : (size,) int
        Observed samples averaged into each slot.
    """
    t = np.asarray(seconds, dtype=float)
    v = np.asarray(values, dtype=float)
    step = interval_minutes * 60.0
    start = math.floor(t.min() / step + 0.5) * step
    slots = np.floor((t - start) / step + 0.5).astype(np.int64)
    size = int(slots.max()) + 1
    observed = np.isfinite(v)
    check_grid_size(size, int(observed.sum()), interval_minutes, max_slots=max_slots,
                    max_slot_ratio=max_slot_ratio, field=field)
    counts = np.bincount(slots[observed], minlength=size)
    sums = np.bincount(slots[observed], weights=v[observed], minlength=size)
    with np.errstate(invalid="ignore", divide="ignore"):
        grid = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return start, grid, counts


def count_gaps(values: np.ndarray) -> int:
    """Number of runs of consecutive missing slots."""
    missing = np.isnan(values)
    return int(missing[0]) + int(np.count_nonzero(missing[1:] & ~missing[:-1])) if len(missing) else 0
