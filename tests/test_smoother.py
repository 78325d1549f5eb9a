"""The RTS smoother in UD factors (aqf.smoother) against independent smoothers.

* statsmodels' Kalman smoother on the 4dDRCM (states and covariances, gaps included);
* the conventional Rauch-Tung-Striebel smoother (tests/reference/rts.py) on random
  multi-output systems with partially missing samples, and in 50-digit mpmath on the
  ill-conditioned measurement of Grewal and Andrews (tests/test_illconditioned.py),
  where the float64 RTS smoother (which inverts P[t+1|t]) breaks down;
* the lag covariances behind the variance of an average against the full joint
  covariance of the states (the RTS cross-covariance J[t] P[t+1|N], chained).
"""

from __future__ import annotations

import numpy as np
import pytest

import aqf
from aqf.smoother import linear_functional_variance, ud_rts_smoother
from constants import THETA_TRUE, U_STAR
from reference.rts import joint_covariance, rts_smoother
from reference.sm_drcm4 import Drcm4StateSpace
from reference.systems import random_family, rel_err, simulate_system
from test_illconditioned import _system as illconditioned_system
from tolerances import (
    ATOL_SMOOTHER_ILLCONDITIONED,
    MP_DPS,
    RTOL_FILTER_VS_KF,
    RTOL_SMOOTHER,
)

SEED = 20261213


@pytest.fixture(scope="module")
def two_days():
    model = aqf.Drcm4(u_star=U_STAR)
    z = aqf.simulate(model, THETA_TRUE, 576, seed=SEED)
    z[[0, 1, 100, 101, 102, 400, 575]] = np.nan  # gaps at both ends and inside
    return z


@pytest.mark.parametrize("prior", ["paper", "auto", "diffuse"])
@pytest.mark.parametrize("theta", [THETA_TRUE, (1e-3, 0.05), (0.1, 1.0)])
def test_smoothed_state_equals_statsmodels(two_days, prior, theta):
    z = two_days
    model = aqf.Drcm4(u_star=U_STAR, prior=prior)
    est = aqf.estimate(model, theta, z, smooth=True)
    problem = aqf.prepare(model, z, purpose="estimate")
    res = Drcm4StateSpace(problem.z[:, 0], problem.model, theta).ssm.smooth()
    assert rel_err(est.smoothed_state, res.smoothed_state.T) < RTOL_SMOOTHER
    assert rel_err(est.smoothed_covariance, np.moveaxis(res.smoothed_state_cov, 2, 0)) < RTOL_SMOOTHER
    assert rel_err(est.smoothed_daily_mean_std, np.sqrt(res.smoothed_state_cov[3, 3])) < RTOL_SMOOTHER
    assert rel_err(est.smoothed_curve, res.smoothed_state.T.sum(axis=1)) < RTOL_SMOOTHER
    # the filtered fields are still there and unchanged by smoothing
    plain = aqf.estimate(model, theta, z)
    np.testing.assert_array_equal(plain.state, est.state)
    assert plain.smoothed_state is None


def test_smoother_ends_where_the_filter_ends(two_days):
    """At the last sample the smoothed and the filtered estimate coincide (same data seen)."""
    z = two_days.copy()
    z[-1] = 36.0
    est = aqf.estimate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, z, smooth=True)
    assert rel_err(est.smoothed_state[-1], est.state[-1]) < RTOL_FILTER_VS_KF
    assert rel_err(est.smoothed_covariance[-1], est.covariance[-1]) < RTOL_FILTER_VS_KF
    # and everywhere the smoothed variance is at most the filtered one
    assert np.all(est.smoothed_daily_mean_std <= est.daily_mean_std * (1 + 1e-9))


@pytest.mark.parametrize("n,m,q", [(3, 1, 1), (4, 2, 2), (5, 3, 2)])
def test_mbf_equals_rts_on_random_systems(n, m, q):
    rng = np.random.default_rng(100 * n + m)
    family = random_family(rng, n, m, q, 1)
    S = family.system(np.array([0.3]))
    z = simulate_system(rng, S, 60)
    z[[5, 6, 30]] = np.nan  # whole samples missing
    z[10, 0] = np.nan  # a partially missing sample
    z[40, -1] = np.nan
    run = aqf.ud_filter(S, z, sensitivities=False)
    sm = ud_rts_smoother(S, run, z)
    ref_x, ref_P = rts_smoother(S, z)
    assert rel_err(sm.state, ref_x) < RTOL_SMOOTHER
    assert rel_err(sm.covariance, ref_P) < RTOL_SMOOTHER


@pytest.mark.parametrize("n,delta", [(3, 1e-8), (3, 1e-9), (2, 1e-7), (2, 1e-8), (2, 1e-9)])
def test_mbf_on_the_illconditioned_case_matches_extended_precision_rts(n, delta):
    """Phi = I, no process noise, three ill-conditioned updates: every smoothed covariance
    equals the final posterior. The 50-digit RTS is the truth; the UD smoother stays
    close and positive semidefinite where the float64 RTS (which inverts the nearly
    singular P[t+1|t]) is far off or fails. Measured: UD smoother <= 8.6e-10 from the
    50-digit RTS for delta = 1e-8, the float64 RTS 1e-3 at delta = 1e-7 and singular below."""
    S = illconditioned_system(n, delta)
    z = np.zeros((3, 2))
    ref_x, ref_P = rts_smoother(S, z, dps=MP_DPS)
    run = aqf.ud_filter(S, z, sensitivities=False)
    sm = ud_rts_smoother(S, run, z)
    assert np.max(np.abs(sm.covariance - ref_P)) < ATOL_SMOOTHER_ILLCONDITIONED
    assert np.max(np.abs(sm.state - ref_x)) < ATOL_SMOOTHER_ILLCONDITIONED
    assert np.all(np.linalg.eigvalsh(sm.covariance)[:, 0] > -ATOL_SMOOTHER_ILLCONDITIONED)
    try:
        _, P64 = rts_smoother(S, z)
        rts_error = np.max(np.abs(P64 - ref_P)) if np.all(np.isfinite(P64)) else np.inf
    except np.linalg.LinAlgError:
        rts_error = np.inf
    assert rts_error > 100 * ATOL_SMOOTHER_ILLCONDITIONED


def test_variance_of_an_average_equals_the_joint_covariance(two_days):
    """Var(sum_t a_t x4[t] | z) by the backward pass vs a^T C a with C the joint smoothed
    covariance of x4 built from the RTS cross-covariances P[t, s|N] = J_t ... J_{s-1} P[s|N]."""
    z = two_days[:120]
    model = aqf.Drcm4(u_star=U_STAR, prior="paper")
    problem = aqf.prepare(model, z, purpose="estimate")
    S = problem.model.system(THETA_TRUE)
    run = aqf.ud_filter(S, problem.z, sensitivities=False)
    sm = ud_rts_smoother(S, run, problem.z)
    c = np.array([0.0, 0.0, 0.0, 1.0])
    a = np.zeros(120)
    a[20:90] = 1.0 / 70
    a[95:110] = -0.5 / 15
    C = joint_covariance(S, problem.z[:, 0], c)
    assert rel_err(linear_functional_variance(sm, a, c), a @ C @ a) < RTOL_FILTER_VS_KF


def test_compiled_functional_variance_equals_the_numpy_pass(two_days):
    """The numba pass of linear_functional_variance does the numpy loop's arithmetic (sums in
    another order): a day's average, a difference of two spans with zero weights between them,
    one sample; of the mean plus the first rotation state (the mean alone is constant here, so
    a difference of its averages has variance zero up to rounding). The difference cancels
    terms a thousand times its variance (measured 5.7e-13 apart): the filter-vs-filter
    tolerance, as for the compiled smoother."""
    z = two_days[:400]
    model = aqf.Drcm4(u_star=U_STAR, prior="paper")
    problem = aqf.prepare(model, z, purpose="estimate")
    S = problem.model.system(THETA_TRUE)
    sm = ud_rts_smoother(S, aqf.ud_filter(S, problem.z, sensitivities=False), problem.z)
    c = np.array([1.0, 0.0, 0.0, 1.0])
    day = np.zeros(400)
    day[:288] = 1.0 / 288
    change = np.zeros(400)
    change[10:100], change[300:390] = -1.0 / 90, 1.0 / 90
    single = np.zeros(400)
    single[123] = 1.0
    for a in (day, change, single):
        fast = linear_functional_variance(sm, a, c, compiled=True)
        ref = linear_functional_variance(sm, a, c, compiled=False)
        assert fast > 0 and rel_err(fast, ref) < RTOL_FILTER_VS_KF


@pytest.mark.parametrize("theta", [THETA_TRUE, (1e-4, 1e-4)])
def test_compiled_smoother_equals_the_numpy_reference(two_days, theta):
    """The numba kernel performs the same arithmetic as the numpy loop (sums in another
    order), gaps included. At the true theta they agree to ~1e-14; at theta0, where the
    gain J divides by D_P of cond ~1e8, measured 3.3e-12 on the covariances, so the
    filter-vs-filter tolerance applies."""
    model = aqf.Drcm4(u_star=U_STAR, prior="auto")
    problem = aqf.prepare(model, two_days, purpose="estimate")
    S = problem.model.system(np.asarray(theta))
    run = aqf.ud_filter(S, problem.z, sensitivities=False)
    fast = ud_rts_smoother(S, run, problem.z)
    ref = ud_rts_smoother(S, run, problem.z, compiled=False)
    for a, b in ((fast.state, ref.state), (fast.covariance, ref.covariance), (fast.J, ref.J)):
        assert rel_err(a, b) < RTOL_FILTER_VS_KF
