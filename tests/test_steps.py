"""aqf.scan_steps: steps of the daily mean at local midnights.

Numbers: the GLS step, its standard error, the per-day means and stds and the scan's
likelihood-ratio statistic against statsmodels' Kalman filter and smoother with the step
carried as a state (nearly flat prior) at the scan's theta, and its likelihood of the
corrected series; the threshold against closed forms of the maximum of chi-square(1)
statistics. Calendar: no candidate within one local day or with one side unmeasured, the
midnights of Europe/Berlin across the spring change. Input errors name their field.
"""

from __future__ import annotations

import math
from datetime import date, datetime, timedelta, timezone
from zoneinfo import ZoneInfo

import numpy as np
import pytest
from scipy.special import chdtri

import aqf
from aqf.steps import NULL_DRAWS, step_threshold
from constants import N_DAY, THETA_TRUE, U_STAR
from tolerances import RTOL_FLAT_PRIOR_VS_GLS, RTOL_LOGLIK_STATSMODELS, RTOL_MLE_STARTS, THRESHOLD_QUANTILE_ATOL

START = datetime(2026, 3, 1, tzinfo=timezone.utc)
BERLIN = ZoneInfo("Europe/Berlin")
#: Prior variance of the step state in the statsmodels reference (C^2), as in tests/test_change_points.py.
STEP_PRIOR_VAR = 1e6


def _week(seed=5, step=0.3, first_day=3, days=7):
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, days * N_DAY, seed=seed)
    z[first_day * N_DAY :] += step
    return z


@pytest.fixture(scope="module")
def scanned():
    z = _week()
    return z, aqf.scan_steps(aqf.Drcm4(), z, start=START)


def _statsmodels(z, theta, x=None):
    """statsmodels' smoother of the 4dDRCM with the library's "estimate" prior of ``z``, plus
    the step regressor ``x`` as a constant state observed through the design [H, x[t]],
    its prior N(0, STEP_PRIOR_VAR) and the 4dDRCM's initial state that of the corrected
    series, x0 = x0bar(z) - x0bar(x) delta + e, e ~ N(0, Pi0)."""
    from statsmodels.tsa.statespace.kalman_smoother import KalmanSmoother

    s = aqf.Drcm4().prior_for("estimate", z).system(theta)
    n, k = z.shape[0], 4 if x is None else 5
    ks = KalmanSmoother(k_endog=1, k_states=k, k_posdef=1)
    ks.bind(z.reshape(-1, 1).copy())
    design = np.zeros((1, k, n))
    design[0, :4, :] = s.H.reshape(-1)[:, None]
    transition = np.eye(k)
    transition[:4, :4] = s.Phi
    selection = np.zeros((k, 1))
    selection[:4] = s.Gamma
    cov = np.zeros((k, k))
    cov[:4, :4] = s.Pi0
    if x is not None:
        design[0, 4, :] = x
        shift = s.x0bar - aqf.Drcm4().prior_for("estimate", z - x).x0bar  # x0bar(x): the cosinor is linear
        cov[:4, :4] += STEP_PRIOR_VAR * np.outer(shift, shift)
        cov[:4, 4] = cov[4, :4] = -STEP_PRIOR_VAR * shift
        cov[4, 4] = STEP_PRIOR_VAR
    ks["design"], ks["obs_cov"], ks["transition"] = design, s.R, transition
    ks["selection"], ks["state_cov"] = selection, s.Q
    ks.initialize_known(np.r_[s.x0bar, np.zeros(k - 4)], cov)
    return ks


def test_the_step_and_the_day_rows_are_those_of_the_step_as_a_flat_state(scanned):
    z, scan = scanned
    assert [s.date for s in scan.steps] == [date(2026, 3, 4)]
    x = np.zeros(z.shape[0])
    x[3 * N_DAY :] = 1.0
    out = _statsmodels(z, scan.theta, x).smooth()
    step = scan.steps[0]
    assert step.size == pytest.approx(out.smoothed_state[4, -1], rel=RTOL_FLAT_PRIOR_VS_GLS)
    assert step.std == pytest.approx(math.sqrt(out.smoothed_state_cov[4, 4, -1]), rel=RTOL_FLAT_PRIOR_VS_GLS)
    for day, row in enumerate(scan.days):
        g = np.array([1.0, 1.0 if day >= 3 else 0.0])
        t = day * N_DAY + N_DAY // 2  # the daily mean and the step are constant: any sample of the day
        cov = out.smoothed_state_cov[np.ix_([3, 4], [3, 4], [t])][:, :, 0]
        assert row.daily_mean == pytest.approx(g @ out.smoothed_state[[3, 4], t], rel=RTOL_FLAT_PRIOR_VS_GLS)
        assert row.daily_mean_std == pytest.approx(math.sqrt(g @ cov @ g), rel=RTOL_FLAT_PRIOR_VS_GLS)
    assert scan.days[3].change == step.size and scan.days[3].change_std == step.std
    assert all(r.change == 0.0 and r.change_std == 0.0 for i, r in enumerate(scan.days[1:], 1) if i != 3)


def test_the_statistic_is_twice_the_log_likelihood_ratio_of_the_two_filters(scanned):
    """LR = 2 (log L of the corrected series at its theta - log L of z at theta_0), both by statsmodels."""
    z, scan = scanned
    step = scan.steps[0]
    x = np.zeros(z.shape[0])
    x[3 * N_DAY :] = 1.0
    corrected = _statsmodels(z - step.size * x, scan.theta).loglike()
    constant = _statsmodels(z, scan.theta_constant).loglike()
    k = scan.candidates.index(step.date)
    tol = 2.0 * RTOL_LOGLIK_STATSMODELS * (abs(corrected) + abs(constant))
    assert scan.statistics[k] == pytest.approx(2.0 * (corrected - constant), abs=tol)
    assert step.statistic == scan.statistics[k] > scan.threshold


@pytest.mark.parametrize("M", [1, 6])
def test_threshold_of_independent_statistics_is_the_chi_square_quantile_of_their_maximum(M):
    """max of M independent chi-square(1) <= c with probability (1 - a): c = chi2_1^-1((1 - a)^(1/M))."""
    exact = float(chdtri(1, 1.0 - 0.95 ** (1.0 / M)))
    assert step_threshold(np.eye(M), 0.05) == pytest.approx(exact, abs=THRESHOLD_QUANTILE_ATOL)


def test_threshold_of_identical_statistics_is_that_of_one():
    assert step_threshold(np.ones((4, 4)), 0.05) == pytest.approx(chdtri(1, 0.05), abs=THRESHOLD_QUANTILE_ATOL)
    assert NULL_DRAWS >= 100_000


def test_no_candidate_within_one_local_day():
    z = _week(days=1, first_day=0, step=0.0)
    scan = aqf.scan_steps(aqf.Drcm4(), z, start=START)
    assert scan.steps == () and scan.candidates == () and scan.threshold == math.inf
    assert len(scan.days) == 1 and scan.days[0].n_samples == N_DAY


def test_no_candidate_where_one_side_of_every_midnight_is_unmeasured():
    z = _week(days=2, first_day=1)
    z[N_DAY:] = np.nan
    scan = aqf.scan_steps(aqf.Drcm4(), z, start=START)
    assert scan.candidates == () and scan.steps == ()
    assert [r.n_observed for r in scan.days] == [N_DAY, 0]


def test_midnights_of_a_missing_day_are_one_candidate():
    z = _week(days=4, first_day=2, step=0.5)
    z[N_DAY : 2 * N_DAY] = np.nan  # day 2 unmeasured: its two midnights split the data alike
    scan = aqf.scan_steps(aqf.Drcm4(), z, start=START)
    assert scan.candidates == (date(2026, 3, 2), date(2026, 3, 4))


def test_days_and_midnights_across_the_spring_change_in_berlin():
    """28 March (24 h), 29 March (23 h), 30 March (24 h); +0.6 C from local midnight of 30 March."""
    n = [N_DAY, N_DAY - 12, N_DAY]
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, sum(n), seed=11)
    z[n[0] + n[1] :] += 0.6
    start = datetime(2026, 3, 27, 23, 0, tzinfo=timezone.utc)  # 00:00 CET
    scan = aqf.scan_steps(aqf.Drcm4(), z, start=start, tz="Europe/Berlin")
    assert scan.candidates == (date(2026, 3, 29), date(2026, 3, 30))
    assert [s.date for s in scan.steps] == [date(2026, 3, 30)]
    assert [r.n_samples for r in scan.days] == n
    lo, hi = scan.steps[0].interval
    assert lo < 0.6 < hi and lo > 0


def test_forward_selection_admits_a_second_step_only_when_asked():
    z = _week(seed=3, days=7, first_day=2, step=0.6)
    z[5 * N_DAY :] -= 0.6
    fits = aqf.steps.scan_fits(aqf.Drcm4(), z, start=START)
    one, two = aqf.steps.decide(fits), aqf.steps.decide(fits, max_steps=2)
    assert len(one.steps) == 1
    assert [s.date for s in two.steps] == [date(2026, 3, 3), date(2026, 3, 6)]
    assert two.steps[0].size > 0 > two.steps[1].size
    assert all(s.statistic > two.threshold for s in two.steps)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"false_step_rate": 0.0}, "false_step_rate"),
        ({"false_step_rate": 1.5}, "false_step_rate"),
        ({"false_step_rate": True}, "false_step_rate"),
        ({"max_steps": 0}, "max_steps"),
        ({"max_steps": 1.5}, "max_steps"),
        ({"start": "2026-03-01"}, "start"),
        ({"start": datetime(2026, 3, 1), "tz": "Europe/Berlin"}, "start"),
        ({"tau": -5.0}, "tau"),
        ({"tz": "Mars/Olympus"}, "tz"),
    ],
)
def test_bad_input_names_its_field(kwargs, field):
    z = _week(days=2, first_day=1)
    args = {"start": START} | kwargs
    with pytest.raises(aqf.InputError) as err:
        aqf.scan_steps(aqf.Drcm4(), z, **args)
    assert err.value.field == field


def test_a_drifting_mean_is_refused():
    with pytest.raises(aqf.InputError) as err:
        aqf.scan_steps(aqf.Drcm(drift=True), _week(days=2, first_day=1), start=START)
    assert err.value.field == "model"


def test_a_naive_start_counts_wall_clock_days():
    z = _week(days=2, first_day=1, step=1.0)
    scan = aqf.scan_steps(aqf.Drcm4(), z, start=datetime(2026, 3, 1, 12, 0) - timedelta(hours=12))
    assert scan.candidates == (date(2026, 3, 2),) and [s.date for s in scan.steps] == [date(2026, 3, 2)]


def test_the_score_statistics_are_the_likelihood_ratios_at_theta_0(scanned):
    """t_d^2 = 2 (log L of z - delta_hat_d x_d - log L of z), both by statsmodels at theta_0
    with the step as a flat state (its estimate and the corrected series' likelihood)."""
    z, scan = scanned
    constant = _statsmodels(z, scan.theta_constant).loglike()
    for k, first in enumerate(scan.candidates):
        x = np.zeros(z.shape[0])
        x[(first - START.date()).days * N_DAY :] = 1.0
        size = _statsmodels(z, scan.theta_constant, x).smooth().smoothed_state[4, -1]
        corrected = _statsmodels(z - size * x, scan.theta_constant).loglike()
        tol = 2.0 * RTOL_LOGLIK_STATSMODELS * (abs(corrected) + abs(constant)) + RTOL_FLAT_PRIOR_VS_GLS * scan.scores[k]
        assert scan.scores[k] == pytest.approx(2.0 * (corrected - constant), abs=tol)


def test_refits_at_the_two_best_scores_decide_as_refits_at_every_midnight(scanned):
    z, scan = scanned
    every = aqf.steps.scan_fits(aqf.Drcm4(), z, start=START, refit="all")
    one = aqf.steps.scan_fits(aqf.Drcm4(), z, start=START, refit="best")
    two = list(np.argsort(-scan.scores)[:2])
    assert np.isnan(np.delete(scan.statistics, two)).all() and int(np.nanargmax(every.statistics)) in two
    np.testing.assert_array_equal(scan.statistics[two], every.statistics[two])
    assert np.flatnonzero(np.isfinite(one.statistics)).tolist() == [two[0]]
    assert aqf.steps.decide(every).steps == scan.steps == aqf.steps.decide(one).steps


def test_a_start_at_the_callers_fit_reaches_the_same_mle(scanned):
    z, scan = scanned
    aqf_fit = aqf.identify(aqf.Drcm4(), z)
    started = aqf.scan_steps(aqf.Drcm4(), z, start=START, theta_start=aqf_fit.theta)
    np.testing.assert_allclose(started.theta_constant, scan.theta_constant, rtol=RTOL_MLE_STARTS)
    assert [s.date for s in started.steps] == [s.date for s in scan.steps]
    np.testing.assert_allclose(started.steps[0].size, scan.steps[0].size, rtol=RTOL_MLE_STARTS)


def test_a_start_outside_the_bounds_is_ignored(scanned):
    z, scan = scanned
    outside = aqf.scan_steps(aqf.Drcm4(), z, start=START, theta_start=(5.0, 0.3))
    np.testing.assert_array_equal(outside.theta_constant, scan.theta_constant)


def test_an_unknown_refit_route_names_its_field():
    with pytest.raises(aqf.InputError) as err:
        aqf.steps.scan_fits(aqf.Drcm4(), _week(days=2, first_day=1), start=START, refit="some")
    assert err.value.field == "refit"
