"""Per-day answers of a long recording: one row per local calendar day from the smoothed state.

The samples are placed on the calendar by ``start`` (the time of z[0]) and tau: sample t
is at start + t tau. The local day of a sample is its date in the IANA zone ``tz`` when
one is given (so that a day across a daylight-saving change has 23 or 25 hours), else in
the series' own UTC offset (the tzinfo of ``start``; a naive ``start`` is read as wall
clock time without changes).

For each day D with samples S_D (measured or not):

* daily mean: the average of the smoothed daily mean over the day,
  m_D = (1/|S_D|) sum_{t in S_D} c^T x[t|N] (c the model's daily-mean readout), and its
  standard deviation from the smoother's lag covariances (the average of a correlated
  sequence, :func:`aqf.smoother.linear_functional_variance`);
* the change from the previous day m_D - m_{D-1} with its standard deviation, by the same
  sum over both days (the two averages are correlated, so their variances do not add);
* amplitude and acrophase from the model's ``rhythm`` at the day's middle sample of the
  smoothed state; the acrophase is the local clock time of the peak nearest that sample.
  In the 4dDRCM and :class:`aqf.Drcm` the wave has no process noise, so these are the
  same for every day (a property of the model, not of the days);
* n_observed: the measured samples of the day.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import date, datetime, timedelta, timezone, tzinfo

import numpy as np

from .errors import InputError
from .lqg import ParametrisedModel
from .smoother import SmootherRun, linear_functional_variance

__all__ = ["DayRow", "day_bounds", "day_rows", "local_dates", "resolve_zone"]


@dataclass(frozen=True)
class DayRow:
    """The answers for one local calendar day."""

    date: date
    daily_mean: float
    """Average of the smoothed daily mean over the day's samples (C)."""
    daily_mean_std: float
    change: float | None
    """daily_mean minus the previous row's (None for the first row)."""
    change_std: float | None
    amplitude: float | None
    acrophase_clock: str | None
    """Local "HH:MM" of the wave's peak nearest the middle of the day."""
    n_observed: int
    n_samples: int


def resolve_zone(start: datetime, tz: str | tzinfo | None) -> tzinfo | None:
    """The zone in which local days are counted: ``tz`` (an IANA name or a tzinfo), else
    the tzinfo of ``start`` (None for a naive start: wall-clock arithmetic)."""
    if tz is None:
        return start.tzinfo
    if isinstance(tz, tzinfo):
        return tz
    from .io.timeparse import zone_info

    return zone_info(tz, field="tz")


def _local(start: datetime, zone: tzinfo | None, minutes: float) -> datetime:
    """Local time ``minutes`` after ``start``: elapsed time in UTC (aware datetime arithmetic
    with one tzinfo is wall-clock arithmetic, which would ignore a DST change)."""
    if start.tzinfo is None:
        if zone is not None:
            raise InputError("a time zone needs an aware start (with a UTC offset)", field="start")
        return start + timedelta(minutes=float(minutes))
    t = start.astimezone(timezone.utc) + timedelta(minutes=float(minutes))
    return t.astimezone(zone)


def local_dates(start: datetime, tau: float, N: int, zone: tzinfo | None) -> list[date]:
    """The local date of each of the N samples."""
    return [_local(start, zone, t * tau).date() for t in range(N)]


def day_bounds(start: datetime, tau: float, N: int, zone: tzinfo | None) -> tuple[list[int], list[date]]:
    """The runs of samples with one local date: their bounds [0, ..., N] and their dates.

    Sample t is in the run that starts at the last bound <= t (a date that comes back
    after a daylight-saving change begins a run of its own). In a fixed offset (a naive
    ``start`` or a :class:`datetime.timezone`) the local date never goes back, so each
    run's end is found by bisection on the date of the same :func:`_local` times, a few
    dozen dates per day instead of one per sample; in an IANA zone every sample's date is
    read.
    """
    if zone is not None and not isinstance(zone, timezone):
        dates = local_dates(start, tau, N, zone)
        bounds = [0] + [t for t in range(1, N) if dates[t] != dates[t - 1]] + [N]
        return bounds, [dates[lo] for lo in bounds[:-1]]
    bounds, run_dates = [0], []
    while bounds[-1] < N:
        lo = bounds[-1]
        day = _local(start, zone, lo * tau).date()
        run_dates.append(day)
        first, last = lo + 1, N  # the run ends in (lo, N]: the first later sample of another date, else N
        while first < last:
            mid = (first + last) // 2
            if _local(start, zone, mid * tau).date() == day:
                first = mid + 1
            else:
                last = mid
        bounds.append(first)
    return bounds, run_dates


def day_rows(
    model: ParametrisedModel, smoothed: SmootherRun, z: np.ndarray, *, tau: float, start: datetime,
    tz: str | tzinfo | None = None,
) -> tuple[DayRow, ...]:  # fmt: skip
    """One :class:`DayRow` per local calendar day of the series (module docstring).

    Parameters
    ----------
    model : the resolved model (its readout and rhythm).
    smoothed : the smoother's pass over ``z``.
    z : (N,) or (N, m) measurements, NaN where missing.
    tau : sampling interval in minutes.
    start : time of z[0].
    tz : IANA zone name (or tzinfo) of the local days; default the offset of ``start``.
    """
    zone = resolve_zone(start, tz)
    z = np.asarray(z, dtype=float).reshape(smoothed.state.shape[0], -1)
    N = z.shape[0]
    bounds, dates = day_bounds(start, tau, N, zone)
    c = np.asarray(model.readout.daily_mean, dtype=float)
    mean_t = smoothed.state @ c
    observed = np.all(np.isfinite(z), axis=1)
    rows: list[DayRow] = []
    prev: tuple[int, int] | None = None
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        a = np.zeros(N)
        a[lo:hi] = 1.0 / (hi - lo)
        m = float(a @ mean_t)
        std = float(np.sqrt(linear_functional_variance(smoothed, a, c)))
        change = change_std = None
        if prev is not None:
            b = a.copy()
            b[prev[0] : prev[1]] = -1.0 / (prev[1] - prev[0])
            change = m - rows[-1].daily_mean
            change_std = float(np.sqrt(linear_functional_variance(smoothed, b, c)))
        mid = (lo + hi - 1) // 2
        rhythm = model.rhythm(smoothed.state[mid], mid)
        amplitude = clock = None
        if rhythm is not None:
            amplitude = float(rhythm.amplitude)
            k = round((mid * tau - rhythm.peak_minutes) / rhythm.period)
            peak = _local(start, zone, rhythm.peak_minutes + k * rhythm.period)
            clock = f"{peak.hour:02d}:{peak.minute:02d}"
        rows.append(
            DayRow(dates[len(rows)], m, std, change, change_std, amplitude, clock, int(observed[lo:hi].sum()), hi - lo)
        )
        prev = (lo, hi)
    return tuple(rows)
