"""The local-day runs of a series by definition: every sample's local date read, one by one."""

from __future__ import annotations

from aqf.days import local_dates


def day_bounds_sample_by_sample(start, tau, N, zone):
    """(bounds, dates) of :func:`aqf.days.day_bounds` from the date of every sample: a new run
    wherever a sample's date differs from the one before."""
    dates = local_dates(start, tau, N, zone)
    bounds = [0] + [t for t in range(1, N) if dates[t] != dates[t - 1]] + [N]
    return bounds, [dates[lo] for lo in bounds[:-1]]
