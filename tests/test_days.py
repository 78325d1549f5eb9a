"""Per-day rows of aqf.estimate(..., smooth=True, start=..., tau=...) (aqf.days).

Calendar: local days in an IANA zone across the spring daylight-saving change in
Europe/Berlin (2026-03-29 has 23 hours), in the series' own fixed offset, and the local
clock of the acrophase on either side of the change. Numbers: a day's mean is the
average of the smoothed daily mean and its std and the day-to-day change std agree with
the joint smoothed covariance of the reference RTS smoother (tests/reference/rts.py).
"""

from __future__ import annotations

import math
from datetime import date, datetime, timedelta, timezone
from zoneinfo import ZoneInfo

import numpy as np
import pytest

import aqf
from constants import THETA_TRUE, U_STAR
from reference.calendar import day_bounds_sample_by_sample
from reference.rts import joint_covariance
from reference.systems import rel_err
from tolerances import RTOL_SMOOTHER

BERLIN = ZoneInfo("Europe/Berlin")
SEED = 20261215


def _series(N, seed=SEED):
    return aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, N, seed=seed)


@pytest.mark.parametrize("how", ["zone_in_start", "zone_given", "utc_start_zone_given"])
def test_days_across_the_spring_dst_change_in_berlin(how):
    N = 288 + 276 + 288  # 28 March (24 h), 29 March (23 h), 30 March (24 h)
    z = _series(N)
    if how == "zone_in_start":
        start, tz = datetime(2026, 3, 28, tzinfo=BERLIN), None
    elif how == "zone_given":
        start, tz = datetime(2026, 3, 28, tzinfo=BERLIN), "Europe/Berlin"
    else:
        start, tz = datetime(2026, 3, 27, 23, 0, tzinfo=timezone.utc), "Europe/Berlin"
    est = aqf.estimate(aqf.Drcm4(), THETA_TRUE, z, start, smooth=True, tau=5.0, tz=tz)
    assert [r.date for r in est.days] == [date(2026, 3, 28), date(2026, 3, 29), date(2026, 3, 30)]
    assert [r.n_samples for r in est.days] == [288, 276, 288]
    assert [r.n_observed for r in est.days] == [288, 276, 288]


def test_days_in_a_fixed_offset_have_24_hours():
    z = _series(3 * 288)
    start = datetime(2026, 3, 28, tzinfo=timezone(timedelta(hours=1)))
    est = aqf.estimate(aqf.Drcm4(), THETA_TRUE, z, start, smooth=True, tau=5.0)
    assert [r.n_samples for r in est.days] == [288, 288, 288]


def test_acrophase_clock_moves_with_the_clock_change():
    """A noise-free wave peaking at 13:00 UTC every day: 14:00 CET before the change,
    15:00 CEST after it."""
    tau, N = 5.0, 288 + 276 + 288
    start = datetime(2026, 3, 27, 23, 0, tzinfo=timezone.utc)  # 00:00 CET
    t = np.arange(N) * tau
    peak = 14 * 60.0  # minutes after start = 13:00 UTC
    z = U_STAR + np.cos(2 * math.pi * (t - peak) / 1440.0)
    model = aqf.Drcm4(R=1e-8)
    est = aqf.estimate(model, (0.01, 1e-4), z, start, smooth=True, tau=tau, tz="Europe/Berlin")
    assert [r.acrophase_clock for r in est.days] == ["14:00", "15:00", "15:00"]
    assert all(abs(r.amplitude - 1.0) < 1e-3 for r in est.days)


def test_day_means_and_their_std_against_the_joint_covariance():
    N = 2 * 288 + 100
    z = _series(N)
    z[[5, 300, 301, 302]] = np.nan
    start = datetime(2026, 1, 10, 6, 0, tzinfo=timezone.utc)
    model = aqf.Drcm(drift=True, u_star=U_STAR, prior="paper")
    theta = np.r_[THETA_TRUE, 0.1]
    est = aqf.estimate(model, theta, z, start, smooth=True, tau=5.0)
    days = est.days
    assert [r.n_samples for r in days] == [216, 288, 172] and days[1].n_observed == 285
    problem = aqf.prepare(model, z, purpose="estimate")
    C = joint_covariance(problem.model.system(theta), problem.z, np.array([0.0, 0.0, 0.0, 1.0]))
    edges = np.cumsum([0] + [r.n_samples for r in days])
    for i, r in enumerate(days):
        a = np.zeros(N)
        a[edges[i] : edges[i + 1]] = 1.0 / r.n_samples
        assert r.daily_mean == pytest.approx(float(a @ est.smoothed_daily_mean), rel=1e-14)
        assert rel_err(r.daily_mean_std, math.sqrt(a @ C @ a)) < RTOL_SMOOTHER
        if i:
            b = a.copy()
            b[edges[i - 1] : edges[i]] = -1.0 / days[i - 1].n_samples
            assert r.change == pytest.approx(r.daily_mean - days[i - 1].daily_mean)
            assert rel_err(r.change_std, math.sqrt(b @ C @ b)) < RTOL_SMOOTHER
    assert days[0].change is None
    whole = np.full(N, 1.0 / N)
    assert est.smoothed_daily_mean_overall == pytest.approx(float(whole @ est.smoothed_daily_mean), rel=1e-14)
    assert rel_err(est.smoothed_daily_mean_overall_std, math.sqrt(whole @ C @ whole)) < RTOL_SMOOTHER


def test_no_days_without_a_calendar():
    z = _series(600)
    assert aqf.estimate(aqf.Drcm4(), THETA_TRUE, z, smooth=True).days is None
    assert aqf.estimate(aqf.Drcm4(), THETA_TRUE, z, datetime(2026, 1, 1, tzinfo=timezone.utc)).days is None


def test_an_unknown_zone_is_an_input_error():
    with pytest.raises(aqf.InputError) as err:
        aqf.estimate(aqf.Drcm4(), THETA_TRUE, _series(600), datetime(2026, 1, 1, tzinfo=timezone.utc),
                     smooth=True, tau=5.0, tz="Mars/Olympus")  # fmt: skip
    assert err.value.field == "tz"


@pytest.mark.parametrize("start", [
    datetime(2026, 3, 1, tzinfo=timezone.utc),
    datetime(2026, 3, 1, 23, 57, 30, 250, tzinfo=timezone(timedelta(hours=-3, minutes=-30))),
    datetime(2026, 12, 31, 12, 0, 0, 1, tzinfo=timezone(timedelta(hours=14))),
    datetime(2026, 3, 28, 22, 0),  # naive: wall-clock days
])
@pytest.mark.parametrize("tau,N", [(5.0, 288), (5.0, 1), (5.0, 2000), (1.0 / 3.0, 5000), (7.3, 900),
                                   (1440.0 - 1e-6, 40), (1e-3, 3000), (61.7, 97)])
def test_day_bounds_by_bisection_equal_the_dates_of_every_sample(start, tau, N):
    """In a fixed offset day_bounds bisects on the same local times: the runs are those of
    every sample's date, exactly."""
    from aqf.days import day_bounds, resolve_zone

    zone = resolve_zone(start, None)
    assert day_bounds(start, tau, N, zone) == day_bounds_sample_by_sample(start, tau, N, zone)


def test_day_bounds_in_an_iana_zone_read_every_sample():
    """Across Berlin's autumn change (a date never goes back there, but in an IANA zone it may)."""
    from aqf.days import day_bounds

    start = datetime(2026, 10, 24, 21, 0, tzinfo=BERLIN)
    assert day_bounds(start, 5.0, 900, BERLIN) == day_bounds_sample_by_sample(start, 5.0, 900, BERLIN)
