"""Time in the library: a series with timestamps -> the model grid (z with NaN, tau, start)."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone, tzinfo

import numpy as np

from ..errors import InputError, InputErrors
from .grid import DEFAULT_TOLERANCE, MAX_SLOT_RATIO, MAX_SLOTS, check_grid_size, grid_values, place_on_grid
from .timeparse import zone_info

__all__ = ["as_regular"]


def _zone(tz, field):
    if tz is None or isinstance(tz, tzinfo):
        return tz
    return zone_info(tz, field="tz")


def _from_pandas(series, zone, field):
    import pandas as pd  # optional: only for pandas input

    index = series.index
    if not isinstance(index, pd.DatetimeIndex):
        raise InputError(f"{field} has a {type(index).__name__}, not a DatetimeIndex", field=field)
    if index.tz is None:
        if zone is None:
            raise InputError(f"{field} has naive timestamps: give tz= (an IANA zone such as 'Europe/Berlin')",
                             field=field)
        index = index.tz_localize(zone, ambiguous="infer", nonexistent="raise")
    seconds = index.as_unit("ns").asi8.astype(float) / 1e9
    tz_out = index.tz
    values = np.asarray(series.to_numpy(dtype=float, na_value=np.nan), dtype=float)
    return seconds, values, tz_out


def _from_arrays(times, values, zone, field):
    values = np.asarray(values, dtype=float)
    times = list(times) if not isinstance(times, np.ndarray) else times
    if isinstance(times, np.ndarray) and np.issubdtype(times.dtype, np.datetime64):
        if zone is None:
            raise InputError(f"{field}: numpy datetime64 times are naive: give tz=", field=field)
        times = [datetime.fromisoformat(str(t.astype("datetime64[us]"))) for t in times]
    seconds = np.empty(len(times))
    tz_out = None
    for i, t in enumerate(times):
        if not isinstance(t, datetime):
            raise InputError(f"{field}: time {i} is a {type(t).__name__}, not a datetime", field=field)
        if t.tzinfo is None or t.utcoffset() is None:
            if zone is None:
                raise InputError(f"{field} has naive timestamps: give tz= (an IANA zone such as 'Europe/Berlin')",
                                 field=field)
            t = t.replace(tzinfo=zone)
        tz_out = tz_out or t.tzinfo
        seconds[i] = t.timestamp()
    return seconds, values, tz_out


def as_regular(series, *, tau: float | None = None, tz=None, field: str = "z",
               tolerance: float = DEFAULT_TOLERANCE, max_slots: int = MAX_SLOTS,
               max_slot_ratio: float = MAX_SLOT_RATIO):
    """A timestamped series on the model's regular grid.

    Parameters
    ----------
    series : pandas.Series with a DatetimeIndex, or a (times, values) pair
        ``times`` aware datetimes (or naive ones / ``datetime64`` with ``tz``), values in
        any unit (NaN missing). The timestamps must increase strictly.
    tau : float, optional
        Sampling interval in minutes; inferred from the timestamps when not given, and when
        given it must agree with them (within ``tolerance * tau``).
    tz : str or tzinfo, optional
        Zone of naive timestamps (required for them); ignored for aware ones.
    field : str
        The name of the series in errors.

    Returns
    -------
    z : (n,) float
        Values on the grid t_k = start + k tau, NaN in the missing slots.
    tau : float
        Minutes.
    start : datetime
        Aware time of slot 0, in the series' zone.

    Raises
    ------
    InputError
        With ``field``: not a DatetimeIndex, naive stamps without ``tz``, duplicated or
        unsorted stamps, stamps off any regular grid, a grid too large; with ``"tau"``:
        a ``tau`` that disagrees with the stamps.
    """
    zone = _zone(tz, field)
    if hasattr(series, "index") and hasattr(series, "to_numpy"):
        seconds, values, tz_out = _from_pandas(series, zone, field)
    elif isinstance(series, tuple) and len(series) == 2:
        seconds, values, tz_out = _from_arrays(series[0], series[1], zone, field)
    else:
        raise InputError(f"{field} must be a pandas Series with a DatetimeIndex or a (times, values) pair",
                         field=field)
    if len(seconds) != len(values):
        raise InputError(f"{field}: {len(seconds)} times but {len(values)} values", field=field)
    if len(seconds) == 0:
        raise InputError(f"{field} is empty", field=field)
    if np.isinf(values).any():
        raise InputError(f"{field} has infinite values", field=field)
    offsets = (seconds - seconds[0]) / 60.0
    steps = np.diff(offsets)
    bad = np.flatnonzero(steps <= 0)
    if len(bad):
        i = int(bad[0]) + 1
        what = "duplicated" if steps[bad[0]] == 0 else "unsorted"
        raise InputError(f"{field} has {len(bad)} duplicated or unsorted timestamp(s); first: position {i} is "
                         f"{what} (sort the index and drop duplicates)", field=field)
    if tau is not None and not (isinstance(tau, (int, float)) and np.isfinite(tau) and tau > 0):
        raise InputError(f"tau must be a positive number of minutes, got {tau!r}", field="tau")
    try:
        placement = place_on_grid(offsets, interval_minutes=tau, tolerance=tolerance,
                                  names=lambda i: f"{field}[{i}]", where=field)
    except InputErrors as e:
        if tau is None:
            raise InputError(f"{field} is not on a regular grid: {e.items[0][0]}: {e.items[0][1]}",
                             field=field) from None
        inferred = _inferred_interval(offsets, tolerance)
        hint = f" (the timestamps say {inferred:g} min)" if inferred is not None else ""
        raise InputError(f"tau = {tau:g} min disagrees with the timestamps of {field}{hint}: {e.items[0][0]}: "
                         f"{e.items[0][1]}", field="tau") from None
    if tau is not None and len(offsets) >= 2:
        inferred = _inferred_interval(offsets, tolerance)
        if inferred is not None and abs(inferred - tau) > tolerance * tau:
            raise InputError(f"tau = {tau:g} min disagrees with the timestamps of {field}: they are {inferred:g} min "
                             "apart", field="tau")
    n_observed = int(np.isfinite(values).sum())
    check_grid_size(placement.size, n_observed, placement.interval_minutes, max_slots=max_slots,
                    max_slot_ratio=max_slot_ratio, field=field)
    z = grid_values(placement.slots, values, placement.size)
    start_s = seconds[0] + placement.origin_minutes * 60.0
    start = datetime(1970, 1, 1, tzinfo=timezone.utc) + timedelta(microseconds=round(start_s * 1e6))
    return z, float(placement.interval_minutes), start.astimezone(tz_out or timezone.utc)


def _inferred_interval(offsets, tolerance):
    try:
        return place_on_grid(offsets, tolerance=tolerance).interval_minutes
    except (InputError, InputErrors):
        return None
