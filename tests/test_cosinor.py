"""The cosinor summary against statsmodels' OLS with HAC covariance and closed forms."""

from __future__ import annotations

import math
from datetime import datetime, timedelta, timezone

import numpy as np
import pytest

import aqf
from aqf.cosinor import Z_95, clock_text, cosinor
from aqf.errors import InputError, SeriesTooShortError

from tolerances import COSINOR_COVERAGE_BAND, RTOL_EXACT_ALGEBRA, RTOL_FD_PLAIN, RTOL_HAC_STATSMODELS

sm = pytest.importorskip("statsmodels.api")

TAU = 5.0
PERIOD = 1440.0
START = datetime(2026, 3, 2, 7, 40, tzinfo=timezone(timedelta(hours=1)))


def _design(n: int, start: datetime = START) -> np.ndarray:
    origin = start.hour * 60 + start.minute
    t = origin + TAU * np.arange(n)
    w = 2 * math.pi / PERIOD
    return np.column_stack([np.ones(n), np.cos(w * t), np.sin(w * t)])


@pytest.fixture(scope="module")
def two_days() -> np.ndarray:
    return aqf.simulate(aqf.Drcm4(u_star=36.6), (0.01, 0.3), 576, seed=3)


def test_coefficients_and_hac_covariance_match_statsmodels(two_days):
    z = two_days
    fit = cosinor(z, interval_minutes=TAU, start=START, maxlags=12)
    ref = sm.OLS(z, _design(z.size)).fit(cov_type="HAC", cov_kwds={"maxlags": 12, "use_correction": True})
    coef = np.array([fit.mesor, fit.beta, fit.gamma])
    np.testing.assert_allclose(coef, ref.params, rtol=RTOL_HAC_STATSMODELS)
    np.testing.assert_allclose(fit.covariance, ref.cov_params(), rtol=RTOL_HAC_STATSMODELS,
                               atol=RTOL_HAC_STATSMODELS * np.abs(ref.cov_params()).max())
    lo, hi = ref.conf_int(alpha=0.05)[0]
    np.testing.assert_allclose(fit.ci95["mesor"], (lo, hi), rtol=RTOL_HAC_STATSMODELS)


def test_default_lag_window_is_andrews_ar1_bandwidth(two_days):
    """Andrews (1991) eq. 6.4 with AR(1) fits of the score columns, computed here by OLS."""
    fit = cosinor(two_days, interval_minutes=TAU)
    X = _design(576, START.replace(hour=0, minute=0))
    ols = sm.OLS(two_days, X).fit()
    scores = X * ols.resid[:, None]
    num = den = 0.0
    for a in range(3):
        ar = sm.OLS(scores[1:, a], scores[:-1, a]).fit()
        rho, var = ar.params[0], np.mean(ar.resid**2)
        num += 4 * rho**2 * var**2 / ((1 - rho) ** 6 * (1 + rho) ** 2)
        den += var**2 / (1 - rho) ** 4
    expected = math.ceil(1.1447 * (num / den * 576) ** (1 / 3))
    assert fit.maxlags == expected
    assert fit.maxlags > 20  # the deviation correlates over ~1/lambda = 100 min = 20 samples
    ref = sm.OLS(two_days, X).fit(cov_type="HAC", cov_kwds={"maxlags": fit.maxlags, "use_correction": True})
    np.testing.assert_allclose(fit.covariance, ref.cov_params(), rtol=RTOL_HAC_STATSMODELS,
                               atol=RTOL_HAC_STATSMODELS * np.abs(ref.cov_params()).max())


def test_gaps_pair_samples_by_grid_lag(two_days):
    """Missing samples give zero scores on the grid: statsmodels on zero rows, uncorrected."""
    z = two_days.copy()
    z[100:160] = np.nan
    z[400:403] = np.nan
    fit = cosinor(z, interval_minutes=TAU, start=START, maxlags=8)
    obs = np.isfinite(z)
    X = _design(z.size) * obs[:, None]
    ref = sm.OLS(np.where(obs, z, 0.0), X).fit(cov_type="HAC", cov_kwds={"maxlags": 8, "use_correction": False})
    n_obs = int(obs.sum())
    np.testing.assert_allclose([fit.mesor, fit.beta, fit.gamma], ref.params, rtol=RTOL_HAC_STATSMODELS)
    V_ref = ref.cov_params() * n_obs / (n_obs - 3)
    np.testing.assert_allclose(fit.covariance, V_ref, rtol=RTOL_HAC_STATSMODELS,
                               atol=RTOL_HAC_STATSMODELS * np.abs(V_ref).max())
    assert fit.n_observed == n_obs


def test_delta_method_matches_numerical_gradient(two_days):
    fit = cosinor(two_days, interval_minutes=TAU, start=START, maxlags=10)
    V = fit.covariance[1:, 1:]
    w = 2 * math.pi / PERIOD

    def amplitude(b, g):
        return math.hypot(b, g)

    def peak(b, g):
        return math.atan2(g, b) / w

    for f, key in ((amplitude, "amplitude"), (peak, "acrophase_minutes")):
        h = 1e-6
        grad = np.array([
            (f(fit.beta + h, fit.gamma) - f(fit.beta - h, fit.gamma)) / (2 * h),
            (f(fit.beta, fit.gamma + h) - f(fit.beta, fit.gamma - h)) / (2 * h),
        ])
        assert fit.std_errors[key] == pytest.approx(math.sqrt(grad @ V @ grad), rel=RTOL_FD_PLAIN)


def test_noise_free_wave_is_recovered_exactly():
    n = 288 * 2
    start = datetime(2026, 6, 1, 0, 0, tzinfo=timezone.utc)
    t = TAU * np.arange(n)
    peak_minutes = 15 * 60 + 30
    z = 36.8 + 0.4 * np.cos(2 * math.pi * (t - peak_minutes) / PERIOD)
    z[10:40] = np.nan
    fit = cosinor(z, interval_minutes=TAU, start=start)
    assert fit.mesor == pytest.approx(36.8, rel=RTOL_EXACT_ALGEBRA)
    assert fit.amplitude == pytest.approx(0.4, rel=1e-10)
    assert fit.acrophase_minutes == pytest.approx(peak_minutes, rel=1e-10)
    assert fit.acrophase_clock == "15:30"
    assert fit.p_value < 1e-12


def test_clock_follows_the_start_offset():
    n = 288
    start = datetime(2026, 6, 1, 22, 0, tzinfo=timezone(timedelta(hours=-5)))
    minutes = 22 * 60 + TAU * np.arange(n)
    z = 37.0 + 0.5 * np.cos(2 * math.pi * (minutes - 4 * 60) / PERIOD)
    fit = cosinor(z, interval_minutes=TAU, start=start)
    assert fit.acrophase_clock == "04:00"
    assert cosinor(z, interval_minutes=TAU).acrophase_clock is None
    # without a start time the peak is counted from z[0] (22:00): 6 h later
    assert cosinor(z, interval_minutes=TAU).acrophase_minutes == pytest.approx(360.0, rel=1e-9)


def test_interval_wrapping_midnight_and_json():
    n = 288
    start = datetime(2026, 6, 1, 0, 0, tzinfo=timezone.utc)
    rng = np.random.default_rng(5)
    z = 36.5 + 0.3 * np.cos(2 * math.pi * (TAU * np.arange(n) - 5.0) / PERIOD) + 0.2 * rng.standard_normal(n)
    fit = cosinor(z, interval_minutes=TAU, start=start)
    lo, hi = fit.ci95["acrophase_minutes"]
    assert lo > hi  # 00:05 +- tens of minutes wraps past midnight
    half = Z_95 * fit.std_errors["acrophase_minutes"]
    assert (fit.acrophase_minutes - half) % PERIOD == pytest.approx(lo)
    doc = fit.to_json()
    assert set(doc) >= {"mesor", "amplitude", "acrophase_clock", "acrophase_minutes", "ci95"}
    assert doc["ci95"]["acrophase_clock"] == [clock_text(lo), clock_text(hi)]
    assert all(isinstance(v, (list, type(None))) for v in doc["ci95"].values())


def test_constant_series_has_no_rhythm():
    fit = cosinor(np.full(100, 36.6), interval_minutes=TAU)
    assert fit.mesor == pytest.approx(36.6, rel=RTOL_EXACT_ALGEBRA)
    assert fit.amplitude == pytest.approx(0.0, abs=1e-12)
    assert fit.p_value == pytest.approx(1.0) or fit.ci95["acrophase_minutes"] is None
    assert all(math.isfinite(v) for v in (fit.mesor, fit.amplitude, fit.acrophase_minutes))


def test_pure_noise_does_not_reject_no_rhythm():
    rng = np.random.default_rng(11)
    fit = cosinor(36.5 + 0.2 * rng.standard_normal(576), interval_minutes=TAU)
    assert fit.p_value > 0.05
    assert fit.ci95["amplitude"][0] == 0.0 or fit.ci95["amplitude"][0] < fit.amplitude


def test_coverage_of_the_95_percent_intervals_on_white_noise():
    """Seeded Monte Carlo: 400 series of 2 days with white noise (Andrews' L is small here)."""
    n, reps = 576, 400
    true_peak, true_amp, true_mesor = 17 * 60.0, 0.35, 36.7
    start = datetime(2026, 1, 1, 0, 0, tzinfo=timezone.utc)
    t = TAU * np.arange(n)
    wave = true_mesor + true_amp * np.cos(2 * math.pi * (t - true_peak) / PERIOD)
    rng = np.random.default_rng(2026)
    hits = {"mesor": 0, "amplitude": 0, "acrophase_minutes": 0}
    for _ in range(reps):
        fit = cosinor(wave + 0.25 * rng.standard_normal(n), interval_minutes=TAU, start=start)
        lo, hi = fit.ci95["mesor"]
        hits["mesor"] += lo <= true_mesor <= hi
        lo, hi = fit.ci95["amplitude"]
        hits["amplitude"] += lo <= true_amp <= hi
        lo, hi = fit.ci95["acrophase_minutes"]
        hits["acrophase_minutes"] += (lo <= true_peak <= hi) if lo <= hi else (true_peak >= lo or true_peak <= hi)
    lo_band, hi_band = COSINOR_COVERAGE_BAND
    for key, k in hits.items():
        assert lo_band <= k / reps <= hi_band, (key, k / reps)


@pytest.mark.slow
def test_mesor_coverage_on_the_model_simulation():
    """The numbers quoted in aqf/cosinor.py: 200 seeds of the Table-1 simulation."""
    reps, u_star = 200, 36.6
    hits = {"andrews": 0, "L=5": 0}
    for seed in range(1000, 1000 + reps):
        z = aqf.simulate(aqf.Drcm4(u_star=u_star), (0.01, 0.3), 576, seed=seed)
        for key, lags in (("andrews", None), ("L=5", 5)):
            lo, hi = cosinor(z, interval_minutes=TAU, maxlags=lags).ci95["mesor"]
            hits[key] += lo <= u_star <= hi
    assert hits == {"andrews": 150, "L=5": 105}, hits


@pytest.mark.parametrize(
    ("kwargs", "field", "error"),
    [
        ({"z": [36.0, 36.1, math.nan]}, "z", SeriesTooShortError),
        ({"z": [36.0, math.inf, 36.1, 36.2, 36.3]}, "z", InputError),
        ({"z": np.ones((3, 2))}, "z", InputError),
        ({"z": np.full(20, 36.0), "interval_minutes": 0.0}, "interval_minutes", InputError),
        ({"z": np.full(20, 36.0), "period": -1.0}, "period", InputError),
        ({"z": np.full(20, 36.0), "maxlags": 20}, "maxlags", InputError),
    ],
)
def test_bad_input_raises_with_field(kwargs, field, error):
    kwargs = {"interval_minutes": TAU, **kwargs}
    z = kwargs.pop("z")
    with pytest.raises(error) as info:
        cosinor(z, **kwargs)
    assert info.value.field == field
