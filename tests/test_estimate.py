"""aqf.estimate against statsmodels' filter (independent) and against closed forms.

statsmodels' KalmanFilter gives E[x_t | y_0..y_t] (filtered_state), its covariance and
the standardized forecast errors for the same 4-state model and initialisation; the
Ljung-Box statistic is checked against statsmodels' acorr_ljungbox; the acrophase and
amplitude against a noise-free cosine whose peak time is known in closed form.
"""

from __future__ import annotations

from datetime import datetime, timezone

import numpy as np
import pytest
from statsmodels.stats.diagnostic import acorr_ljungbox

import aqf
from aqf.estimate import ljung_box
from reference.sm_drcm4 import Drcm4StateSpace
from reference.systems import rel_err
from tolerances import RTOL_FILTER_VS_KF, RTOL_SMOOTHED_MEAN_IDENTITY
from constants import THETA_TRUE, U_STAR

SEED = 20261212


@pytest.fixture(scope="module")
def two_days():
    model = aqf.Drcm4(u_star=U_STAR)
    z, x = aqf.simulate(model, THETA_TRUE, 576, seed=SEED, return_states=True)
    z[[0, 1, 100, 101, 102, 400]] = np.nan  # gaps, including the start
    return model, z, x


@pytest.mark.parametrize("prior", ["paper", "auto", "diffuse"])
def test_filtered_state_equals_statsmodels(two_days, prior):
    model, z, _ = two_days
    model = aqf.Drcm4(u_star=U_STAR, prior=prior)
    est = aqf.estimate(model, THETA_TRUE, z)
    problem = aqf.prepare(model, z, purpose="estimate")
    res = Drcm4StateSpace(problem.z[:, 0], problem.model, THETA_TRUE).ssm.filter()
    assert rel_err(est.state, res.filtered_state.T) < RTOL_FILTER_VS_KF
    assert rel_err(est.covariance, np.moveaxis(res.filtered_state_cov, 2, 0)) < RTOL_FILTER_VS_KF
    assert rel_err(est.daily_mean_std, np.sqrt(res.filtered_state_cov[3, 3])) < RTOL_FILTER_VS_KF
    assert rel_err(est.curve, res.filtered_state.T.sum(axis=1)) < RTOL_FILTER_VS_KF
    assert rel_err(est.predicted_curve, res.predicted_state[:, :-1].T.sum(axis=1)) < RTOL_FILTER_VS_KF
    sm_std = res.standardized_forecasts_error[0]
    missing = ~np.isfinite(z)
    assert np.all(np.isnan(est.standardized_innovations[missing]))
    assert rel_err(est.standardized_innovations[~missing], sm_std[~missing]) < RTOL_FILTER_VS_KF


def test_estimate_fields_are_consistent(two_days):
    model, z, x = two_days
    est = aqf.estimate(model, THETA_TRUE, z)
    N = z.size
    for arr in (est.curve, est.predicted_curve, est.circadian, est.deviation, est.daily_mean, est.daily_mean_std):
        assert arr.shape == (N,) and np.all(np.isfinite(arr))
    np.testing.assert_allclose(est.circadian, est.state[:, 0] + est.state[:, 1])
    np.testing.assert_allclose(est.curve, est.state.sum(axis=1))
    assert est.daily_mean_final == est.daily_mean[-1]
    # the daily mean is well determined after two days: within 3 std of u* = 36
    assert abs(est.daily_mean_final - U_STAR) < 3 * est.daily_mean_final_std
    assert est.daily_mean_std[-1] < est.daily_mean_std[2]  # uncertainty shrinks with data
    # the truth of eq. 5 has amplitude sqrt(2 (0.5^2 + 0.5^2)) = 1
    assert abs(est.amplitude - 1.0) < 0.15
    assert est.acrophase_clock is None and 0 <= est.acrophase_minutes < 1440


@pytest.mark.parametrize("start_hour, start_minute", [(0, 0), (22, 30), (7, 5)])
def test_acrophase_clock_of_a_noise_free_cosine(start_hour, start_minute):
    """x1 + x2 = sin(omega t) from x0 = [1/2, -1/2] peaks 6 h after the start (docs/method.md sections 2 and 11)."""
    model = aqf.Drcm4(u_star=U_STAR, R=1e-8)
    tau, n = 5.0, 288
    t = np.arange(n) * tau
    z = U_STAR + np.sin(2 * np.pi * t / 1440.0)
    start = datetime(2026, 3, 1, start_hour, start_minute, tzinfo=timezone.utc)
    est = aqf.estimate(model, (0.01, 1e-4), z, start=start)
    expected = (start_hour * 60 + start_minute + 360) % 1440
    assert abs(est.acrophase_minutes - expected) < 0.5  # minutes
    assert est.acrophase_clock == f"{expected // 60:02d}:{expected % 60:02d}"
    assert abs(est.amplitude - 1.0) < 1e-4
    assert abs(est.daily_mean_final - U_STAR) < 1e-4


def test_acrophase_without_start_is_relative_to_the_first_sample():
    model = aqf.Drcm4(u_star=U_STAR, R=1e-8)
    t = np.arange(288) * 5.0
    phase = 2 * np.pi * 500.0 / 1440.0  # peak 500 min after the first sample
    z = 36.5 + 0.7 * np.cos(2 * np.pi * t / 1440.0 - phase)
    est = aqf.estimate(model.__class__(R=1e-8), (0.01, 1e-4), z)
    assert abs(est.acrophase_minutes - 500.0) < 0.5
    assert abs(est.amplitude - 0.7) < 1e-3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ljung_box_equals_statsmodels(seed):
    x = np.random.default_rng(seed).standard_normal(300)
    x[::37] += 0.5
    w = ljung_box(x, lags=12)
    ref = acorr_ljungbox(x, lags=[12])
    assert abs(w.statistic - float(ref["lb_stat"].iloc[0])) < 1e-10 * w.statistic
    assert abs(w.p_value - float(ref["lb_pvalue"].iloc[0])) < 1e-10
    assert w.lags == 12


def test_whiteness_of_a_correct_model_is_not_rejected(two_days):
    model, z, _ = two_days
    w = aqf.estimate(model, THETA_TRUE, z).whiteness
    assert w.p_value > 0.01
    assert abs(w.mean) < 0.2 and 0.7 < w.variance < 1.3


def test_daily_mean_std_is_calibrated_with_the_auto_prior():
    """95 % intervals of the final daily mean cover u* in about 95 % of simulated series.

    Measured on seeds 0..99 (2 days, true theta): 0.94 with the estimation prior, 0.77 if
    the filter kept the tight data-derived covariance of the AQF prior. 60 seeds here:
    the binomial SD of the coverage is 0.03, so 0.85 fails only a real regression.
    """
    truth = aqf.Drcm4(u_star=U_STAR)
    hits = []
    for seed in range(60):
        z = aqf.simulate(truth, THETA_TRUE, 576, seed=seed)
        est = aqf.estimate(aqf.Drcm4(), THETA_TRUE, z)
        hits.append(abs(est.daily_mean_final - U_STAR) < 1.96 * est.daily_mean_final_std)
    assert np.mean(hits) >= 0.85


def test_ljung_box_mean_and_variances_are_numpys():
    """ljung_box takes the mean and the variance as the sums numpy takes: the same bits as
    np.mean and np.var (ddof 1; ddof 0 for fewer than 3 values), with gaps and without."""
    rng = np.random.default_rng(23)
    for i in range(500):
        x = rng.standard_normal(int(rng.integers(3, 300))) * 10 ** rng.uniform(-3, 3) + rng.uniform(-40, 40)
        if i % 2:
            x[rng.random(x.size) < 0.2] = np.nan
        w, finite = ljung_box(x), x[np.isfinite(x)]
        ddof = 1 if finite.size >= 3 else 0
        assert (w.mean, w.variance) == (float(np.mean(finite)), float(np.var(finite, ddof=ddof)))


_SUMMARY_EXACT = ("daily_mean_final", "daily_mean_final_std", "amplitude", "acrophase_minutes", "acrophase_clock",
                  "whiteness")


def _summary_cases():
    start = datetime(2026, 1, 1, 21, 40, tzinfo=timezone.utc)
    gaps = [0, 1, 100, 101, 102, 287]  # the start and the last sample missing
    return [  # (id, model, samples, gaps, start, tz)
        ("drcm4 one day", aqf.Drcm4(u_star=U_STAR), 288, gaps, start.replace(hour=0, minute=0), None),
        ("drcm4 R estimated, paper prior", aqf.Drcm4(u_star=U_STAR, R="estimate", prior="paper"), 288, (), None, None),
        ("harmonics 2, diffuse prior", aqf.Drcm(harmonics=2, prior="diffuse"), 288, gaps, start, None),
        ("drifting mean, one day", aqf.Drcm(drift=True), 288, gaps, start.replace(hour=0, minute=0), None),
        ("drcm4 three days in Berlin", aqf.Drcm4(u_star=U_STAR), 864, gaps,
         datetime(2026, 3, 28, tzinfo=timezone.utc), "Europe/Berlin"),
        ("drifting mean, two days", aqf.Drcm(drift=True), 576, (), start, None),
    ]


@pytest.mark.parametrize("name,model,n,gaps,start,tz", _summary_cases(), ids=[c[0] for c in _summary_cases()])
def test_the_estimates_summary_is_the_smoothed_estimates(name, model, n, gaps, start, tz):
    """aqf.estimate_summary gives the fields of aqf.estimate(smooth=True) that are not per
    sample: bit for bit, and the smoothed daily mean and its std also bit for bit where the
    smoother runs (a drifting mean, several local days); over one local day of a constant
    mean they are the last filtered value within RTOL_SMOOTHED_MEAN_IDENTITY."""
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, n, seed=SEED + n)
    z[[g for g in gaps if g < n]] = np.nan
    theta = np.r_[THETA_TRUE, [0.02] * (len(model.param_names) - 2)]
    full = aqf.estimate(model, theta, z, start=start, smooth=True, tau=model.tau, tz=tz)
    summary = aqf.estimate_summary(model, theta, z, start=start, tau=model.tau, tz=tz)
    for field in _SUMMARY_EXACT:
        assert getattr(summary, field) == getattr(full, field), field
    smoother_runs = not model.constant_mean or (start is not None and len(full.days) > 1)
    if smoother_runs:
        assert summary.days == full.days
        assert summary.smoothed_daily_mean_overall == full.smoothed_daily_mean_overall
        assert summary.smoothed_daily_mean_overall_std == full.smoothed_daily_mean_overall_std
    else:
        assert summary.days is None
        assert summary.smoothed_daily_mean_overall == summary.daily_mean_final
        assert summary.smoothed_daily_mean_overall_std == summary.daily_mean_final_std
        assert rel_err(summary.smoothed_daily_mean_overall, full.smoothed_daily_mean_overall) \
            <= RTOL_SMOOTHED_MEAN_IDENTITY
        assert abs(summary.smoothed_daily_mean_overall_std - full.smoothed_daily_mean_overall_std) \
            <= RTOL_SMOOTHED_MEAN_IDENTITY * full.smoothed_daily_mean_overall_std


@pytest.mark.parametrize("model", [aqf.Drcm4(u_star=U_STAR), aqf.Drcm(harmonics=3, prior="diffuse")],
                         ids=["drcm4", "harmonics 3"])
def test_a_constant_mean_is_smoothed_to_its_last_filtered_value(model):
    """The identity estimate_summary relies on, on the smoother itself: for a state without
    process noise and an identity row of Phi, x_m[t|N] = x_m[N-1|N-1] and P[t|N]_mm =
    P[N-1|N-1]_mm for every t (within RTOL_SMOOTHED_MEAN_IDENTITY), and the daily mean's
    row of Phi is e_m and its process noise is zero."""
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, 288, seed=SEED + 7)
    z[[0, 50, 51, 287]] = np.nan
    full = aqf.estimate(model, THETA_TRUE, z, smooth=True)
    m = int(np.flatnonzero(model.readout.daily_mean)[0])
    system = aqf.prepare(model, z, purpose="estimate").model.system(np.asarray(THETA_TRUE))
    np.testing.assert_array_equal(system.Phi[m], np.eye(system.n)[m])
    assert np.all(system.Gamma[m] == 0.0)
    assert np.max(np.abs(full.smoothed_daily_mean / full.daily_mean_final - 1.0)) <= RTOL_SMOOTHED_MEAN_IDENTITY
    assert np.max(np.abs(full.smoothed_daily_mean_std / full.daily_mean_final_std - 1.0)) \
        <= RTOL_SMOOTHED_MEAN_IDENTITY
