"""A pandas Series with a DatetimeIndex in identify / estimate / identify_many (aqf.timestamps)."""

from __future__ import annotations

import numpy as np
import pytest

import aqf

pd = pytest.importorskip("pandas")
pytest.importorskip("aqf.io")

START = "2024-03-01 00:00"


def _day(seed=0):
    return aqf.simulate(aqf.Drcm4(u_star=36.0), (0.01, 0.3), 288, seed=seed)


def _with_gaps(seed=0):
    """The day with a 20-minute gap (3 slots) and single missing samples, as explicit NaN
    and as a Series whose index skips those slots."""
    z = _day(seed)
    z[[50, 51, 52, 140, 200]] = np.nan
    index = pd.date_range(START, periods=z.size, freq="5min", tz="Europe/Berlin")
    keep = np.isfinite(z)
    return z, pd.Series(z[keep], index=index[keep])


@pytest.mark.parametrize("R", [0.125**2, "estimate"])
@pytest.mark.parametrize("method", ["aqf", "mle"])
def test_datetime_index_and_explicit_nan_give_identical_fits(method, R):
    z, series = _with_gaps()
    model = aqf.Drcm4(R=R)
    a, b = aqf.identify(model, z, method=method), aqf.identify(model, series, method=method)
    assert np.array_equal(a.theta, b.theta) and np.array_equal(a.std_errors, b.std_errors)
    assert a.n_evaluations == b.n_evaluations and a.warnings == b.warnings


def test_estimate_takes_the_start_from_the_index():
    z, series = _with_gaps()
    model = aqf.Drcm4()
    start = series.index[0].to_pydatetime()
    a = aqf.estimate(model, (0.01, 0.3), z, start=start)
    b = aqf.estimate(model, (0.01, 0.3), series)
    assert np.array_equal(a.curve, b.curve, equal_nan=True) and a.acrophase_clock == b.acrophase_clock
    assert b.acrophase_clock is not None


def test_identify_many_takes_timestamped_series():
    pairs = [_with_gaps(s) for s in (1, 2)]
    model = aqf.Drcm4()
    fits = aqf.identify_many(model, [p[1] for p in pairs], n_jobs=1)
    for (z, _), fit in zip(pairs, fits):
        assert np.array_equal(fit.theta, aqf.identify(model, z).theta)


def test_naive_timestamps_need_tz():
    z, series = _with_gaps()
    naive = series.tz_localize(None)
    with pytest.raises(aqf.InputError) as e:
        aqf.identify(aqf.Drcm4(), naive)
    assert e.value.field == "z" and "tz" in str(e.value)
    fit = aqf.identify(aqf.Drcm4(), naive, tz="Europe/Berlin")
    assert np.array_equal(fit.theta, aqf.identify(aqf.Drcm4(), z).theta)


def test_an_interval_that_disagrees_with_tau_names_tau():
    """10-minute stamps with the model's tau = 5 min: refused, not closed up."""
    z = _day()[:144]
    series = pd.Series(z, index=pd.date_range(START, periods=z.size, freq="10min", tz="UTC"))
    with pytest.raises(aqf.InputError) as e:
        aqf.identify(aqf.Drcm4(tau=5.0), series)
    assert e.value.field == "tau"


@pytest.mark.parametrize("bad", ["duplicated", "unsorted"])
def test_duplicated_or_unsorted_stamps_name_the_field(bad):
    _, series = _with_gaps()
    if bad == "duplicated":
        series = pd.concat([series.iloc[:10], series.iloc[9:]])
    else:
        series = series.iloc[np.r_[1, 0, 2 : series.size]]
    with pytest.raises(aqf.InputError) as e:
        aqf.identify(aqf.Drcm4(), series)
    assert e.value.field == "z"
    with pytest.raises(aqf.InputError) as e:
        aqf.estimate(aqf.Drcm4(), (0.01, 0.3), series)
    assert e.value.field == "z"


def test_a_series_without_a_datetime_index_is_taken_as_values():
    z = _day()
    assert np.array_equal(aqf.identify(aqf.Drcm4(), pd.Series(z)).theta, aqf.identify(aqf.Drcm4(), z).theta)
