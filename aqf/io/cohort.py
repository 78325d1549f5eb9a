"""Many subjects of one file onto the model grid at once.

:func:`build_recordings` is :func:`aqf.io.recording.build_recording` for every subject of a
file in one pass over its concatenated columns: units, range, order, grid placement, size
limits, calendar, artefacts, gaps and UTC offset notes as array operations over all rows
(a 10 000-subject upload has millions of rows; 10 000 calls of the per-subject path cost
seconds). It takes the subjects whose samples read cleanly: equally spaced timestamps (or
timestamps on the grid of a given interval, gaps allowed), values in range. Every other
subject - one that the per-subject path refuses, resamples, or infers a jittered grid for -
is left to :func:`~aqf.io.recording.build_recording`, so each error, its field and its row
stay those of the one path. The recordings built here equal that path's exactly (the same
floating-point operations, tests/test_io_cohort.py).
"""

from __future__ import annotations

from datetime import timedelta, timezone, tzinfo

import numpy as np

from .artefacts import find_artefacts
from .recording import (_FIRST_SECOND, _LAST_SECOND, ReadOptions, Recording, _format_offset, _offset_notes)
from .timeparse import utc_datetime
from .units import PHYSIOLOGICAL_RANGE_CEL

__all__ = ["build_recordings"]

#: The units :func:`aqf.io.grid.infer_grid` rounds an interval to, in minutes (the same order).
_ROUND_UNITS = (1.0, 1.0 / 6.0, 1.0 / 60.0, 1.0 / 60000.0)


class _Segments:
    """Per-subject reductions over rows grouped by subject (rows ``first[s]:first[s + 1]``)."""

    def __init__(self, bounds: np.ndarray):
        self.first = bounds[:-1]
        self.lengths = np.diff(bounds)
        self.of_row = np.repeat(np.arange(len(self.first)), self.lengths)
        self.later = np.ones(int(bounds[-1]), dtype=bool)  # rows after the first of their subject
        self.later[self.first[self.lengths > 0]] = False

    def any(self, mask: np.ndarray) -> np.ndarray:
        return np.bincount(self.of_row[mask], minlength=len(self.first)) > 0

    def count(self, mask: np.ndarray) -> np.ndarray:
        return np.bincount(self.of_row[mask], minlength=len(self.first))

    def at_first(self, per_row: np.ndarray) -> np.ndarray:
        """The value of each subject's first row, repeated over its rows."""
        return per_row[self.first][self.of_row]


def build_recordings(subject_ids: list, bounds, seconds, offsets_minutes, raw_values, units: list,
                     options: ReadOptions, *, zone: tzinfo | None, notes: list, eligible) -> list:
    """The recordings of the subjects that read cleanly; None for each other subject.

    Parameters
    ----------
    subject_ids : list
        One per subject.
    bounds : (m + 1,) int
        Subject s has the rows ``bounds[s]:bounds[s + 1]`` of the arrays below (in its input order).
    seconds, offsets_minutes, raw_values : (N,) float
        As :func:`~aqf.io.recording.build_recording` takes them, concatenated by subject.
    units : list of str or None
        UCUM unit of each subject's values (None: the subject is left to the per-subject path).
    notes : list of tuple
        Daylight-saving notes of each subject.
    eligible : (m,) bool
        Subjects the caller lets this function build (False: a bad row, a unit problem, ...).

    Returns
    -------
    list
        A :class:`~aqf.io.Recording` or None (build it with ``build_recording``) per subject.
    """
    bounds = np.asarray(bounds, dtype=np.int64)
    seg = _Segments(bounds)
    seconds = np.asarray(seconds, dtype=float)
    offsets = np.asarray(offsets_minutes, dtype=float)
    ok = np.asarray(eligible, dtype=bool) & (seg.lengths >= 2) & np.array([u is not None for u in units])
    with np.errstate(invalid="ignore"):
        ok &= ~seg.any(~((_FIRST_SECOND <= seconds) & (seconds <= _LAST_SECOND)))
        cel = _celsius(np.asarray(raw_values, dtype=float), units, seg)
        lo, hi = PHYSIOLOGICAL_RANGE_CEL
        ok &= ~seg.any((cel > hi) | ((cel < lo) if options.artefacts == "keep" else False))
        minutes = (seconds - seg.at_first(seconds)) / 60.0
        interval, slots, placed = _place(minutes, seg, options)
    ok &= placed
    size = np.where(ok, slots[np.maximum(bounds[1:] - 1, 0)] + 1, 0)
    observed = seg.count(np.isfinite(cel))
    ok &= (size <= options.max_slots) & (size <= options.max_slot_ratio * np.maximum(observed, 1))
    start_s = seconds[seg.first]  # the grids placed here start at the first sample
    ok &= (_FIRST_SECOND <= start_s) & (start_s + interval * 60.0 * (size - 1) <= _LAST_SECOND)
    size = np.where(ok, size, 0)
    grid, grid_bounds = _grid(cel, slots, size, seg, ok)
    found = _mark_artefacts(grid, grid_bounds, interval, ok, options)
    cells = _Segments(grid_bounds)
    missing = np.isnan(grid)
    n_observed = size - cells.count(missing)
    gaps = cells.count(missing & ~(cells.later & np.r_[False, missing[:-1]]))
    out: list = [None] * len(subject_ids)
    zones: dict[float, tuple[str, tzinfo]] = {}
    offset_changed = seg.any(seg.later & (offsets != np.r_[np.nan, offsets[:-1]]) & np.isfinite(offsets))
    for s in np.flatnonzero(ok & (n_observed > 0)).tolist():  # no observed value: the per-subject path's error
        a, b = int(bounds[s]), int(bounds[s + 1])
        values = grid[grid_bounds[s]:grid_bounds[s + 1]]
        values.setflags(write=False)
        label, subject_zone = _zone(zone, float(offsets[a]), zones)
        out[s] = Recording(
            subject_id=subject_ids[s],
            start=utc_datetime(float(start_s[s])).astimezone(subject_zone),
            interval_minutes=float(interval[s]),
            values=values,
            unit=units[s],
            zone=label,
            n_observed=int(n_observed[s]),
            missing=int(size[s] - n_observed[s]),
            gaps=int(gaps[s]),
            dst_notes=tuple(notes[s]) + (tuple(_offset_notes(seconds[a:b], offsets[a:b])) if offset_changed[s]
                                         else ()),
            artefacts=tuple(found.get(s, ())),
        )
    return out


def _celsius(raw: np.ndarray, units: list, seg: _Segments) -> np.ndarray:
    """Cel of every row, as :func:`aqf.io.units.to_celsius` converts each subject's values."""
    fahrenheit = np.array([u == "[degF]" for u in units], dtype=bool)[seg.of_row]
    cel = raw.copy()
    cel[fahrenheit] = (raw[fahrenheit] - 32.0) * (5.0 / 9.0)
    return cel


def _place(minutes: np.ndarray, seg: _Segments, options: ReadOptions):
    """(interval per subject, slot per row, whether the subject's samples sit on the grid):
    :func:`aqf.io.grid.place_on_grid` for the subjects whose interval is given or whose
    timestamps are equally spaced (the others are not placed here)."""
    steps = np.r_[np.inf, minutes[1:] - minutes[:-1]]
    placed = ~seg.any(seg.later & ~(steps > 0))
    tolerance = options.tolerance
    if options.interval_minutes is None:
        low = _reduce(np.minimum, steps, seg, np.inf)
        high = _reduce(np.maximum, steps, seg, -np.inf)
        placed &= high - low <= 1e-9 * high  # equal steps (infer_grid's exact case)
        interval = _round_interval(0.5 * (low + high), np.maximum(seg.lengths - 1, 1), tolerance)
        slots = np.arange(len(minutes)) - seg.first[seg.of_row]
    else:
        interval = np.full(len(seg.first), float(options.interval_minutes))
        slots = np.rint(minutes / interval[seg.of_row]).astype(np.int64)
        placed &= ~seg.any(seg.later & (np.r_[1, slots[1:] - slots[:-1]] == 0))
    row_interval = interval[seg.of_row]
    off_grid = np.abs(minutes - 0.0 - slots * row_interval) > tolerance * row_interval
    placed &= ~seg.any(off_grid)
    return interval, slots, placed


def _reduce(ufunc, per_row: np.ndarray, seg: _Segments, empty: float) -> np.ndarray:
    """``ufunc`` over each subject's later rows (``empty`` for a subject of one row)."""
    return ufunc.reduceat(np.where(seg.later, per_row, empty), seg.first)


def _round_interval(interval: np.ndarray, last_slot: np.ndarray, tolerance: float) -> np.ndarray:
    """The round value :func:`aqf.io.grid.infer_grid` reports for each subject's interval."""
    out = np.full(len(interval), np.nan)
    with np.errstate(invalid="ignore"):
        for unit in _ROUND_UNITS:
            nice = np.round(interval / unit) * unit
            take = np.isnan(out) & (nice > 0) & (np.abs(nice - interval) * last_slot <= 0.25 * tolerance * interval)
            out[take] = nice[take]
    rest = np.isnan(out)
    out[rest] = np.round(interval[rest] * 60000.0) / 60000.0
    return out


def _grid(cel: np.ndarray, slots: np.ndarray, size: np.ndarray, seg: _Segments, ok: np.ndarray):
    """The grid values of the subjects ``ok`` (NaN where no sample), concatenated, and their bounds."""
    grid_bounds = np.zeros(len(size) + 1, dtype=np.int64)
    np.cumsum(size, out=grid_bounds[1:])
    grid = np.full(int(grid_bounds[-1]), np.nan)
    rows = ok[seg.of_row]
    grid[grid_bounds[:-1][seg.of_row[rows]] + slots[rows]] = cel[rows]
    return grid, grid_bounds


def _mark_artefacts(grid: np.ndarray, grid_bounds: np.ndarray, interval: np.ndarray, ok: np.ndarray,
                    options: ReadOptions) -> dict:
    """Artefact slots set missing in place; the runs found, by subject. :func:`aqf.io.find_artefacts`
    runs on the subjects whose values come near one of its rules (a value below the floor, or
    a jump between observed values as large as the smallest drop or spike); for the others it
    would find nothing."""
    if options.artefacts != "mark":
        return {}
    rules = options.artefact_rules
    cells = _Segments(grid_bounds)
    observed = np.flatnonzero(np.isfinite(grid))
    v, of = grid[observed], cells.of_row[observed]
    near = np.zeros(len(cells.first), dtype=bool)
    near[of[v < rules.floor]] = True
    same = of[1:] == of[:-1]
    near[of[1:][same & (np.abs(v[1:] - v[:-1]) >= min(rules.min_drop, rules.spike))]] = True
    found = {}
    for s in np.flatnonzero(near & ok).tolist():
        values = grid[grid_bounds[s]:grid_bounds[s + 1]]
        mask, runs = find_artefacts(values, float(interval[s]), rules)
        values[mask] = np.nan
        found[s] = runs
    return found


def _zone(zone: tzinfo | None, first_offset: float, cache: dict) -> tuple[str, tzinfo]:
    """The zone label and zone of a series, as build_recording chooses them."""
    if zone is not None:
        return getattr(zone, "key", None) or str(zone), zone
    if first_offset not in cache:
        finite = np.isfinite(first_offset)
        cache[first_offset] = (_format_offset(first_offset) if finite else "+00:00",
                               timezone(timedelta(minutes=first_offset if finite else 0.0)))
    return cache[first_offset]
