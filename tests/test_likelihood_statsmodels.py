"""Prediction-error log-likelihood (aqf.loglikelihood) against statsmodels' MLEModel.

Same 4-state model, same data, known initialisation with x0bar and Pi0 of the resolved
model. Conventions match: statsmodels' initial state a_1 ~ N(x0bar, Pi0) is the state at
the first observation, like our g[0] = x0bar, P[0] = Pi0 (docs/method.md section 0), and its
log-likelihood is sum_t -1/2 [log 2 pi + log F_t + v_t^2 / F_t] (loglikelihood_burn = 0),
with NaN observations skipped exactly as our filter skips them.
"""

from __future__ import annotations

import numpy as np
import pytest

import aqf
from aqf.kalman import kalman_predictor
from reference.sm_drcm4 import Drcm4StateSpace
from reference.systems import rel_err, richardson
from tolerances import RTOL_FD, RTOL_FILTER_VS_KF, RTOL_LOGLIK_STATSMODELS
from constants import THETA0, THETA_TRUE



def _sm_loglike(problem, theta):
    mod = Drcm4StateSpace(problem.z[:, 0], problem.model, theta)
    return float(mod.loglike(np.asarray(theta, dtype=float)))


@pytest.mark.parametrize("theta", [THETA_TRUE, THETA0, np.array([0.1, 1.0])], ids=["true", "theta0", "far"])
def test_loglikelihood_equals_statsmodels(day, theta):
    ll = aqf.loglikelihood(day, theta)
    ref = _sm_loglike(day, theta)
    assert ll.n_obs == 288
    assert abs(ll.value - ref) / abs(ref) < RTOL_LOGLIK_STATSMODELS


def test_statsmodels_filtered_quantities_match(day):
    """Predicted states and innovation variances, not only the sum."""
    S = day.model.system(THETA_TRUE)
    mod = Drcm4StateSpace(day.z[:, 0], day.model, THETA_TRUE)
    res = mod.ssm.filter()
    run = aqf.ud_filter(S, day.z)
    # statsmodels' predicted_state[:, t] is E[x_t | y_0..y_{t-1}] for t = 0..N (N+1 columns)
    assert rel_err(run.g, res.predicted_state.T) < RTOL_FILTER_VS_KF
    assert rel_err(run.d_B[:, 0], res.forecasts_error_cov[0, 0]) < RTOL_FILTER_VS_KF


def test_loglikelihood_with_gaps_equals_statsmodels(day):
    z = day.z.copy()
    z[[0, 1, 50, 51, 52, 200, 287]] = np.nan
    problem = aqf.prepare(aqf.Drcm4(u_star=36.0), z)
    for theta in (THETA_TRUE, THETA0):
        ll = aqf.loglikelihood(problem, theta)
        ref = _sm_loglike(problem, theta)
        assert ll.n_obs == 288 - 7
        assert abs(ll.value - ref) / abs(ref) < RTOL_LOGLIK_STATSMODELS


def _kf_loglik_gradient(S, z):
    """d log L from the conventional KF's forward sensitivities (dr, dB)."""
    kr = kalman_predictor(S, z)
    mask = np.isfinite(kr.r[:, 0])
    r, B = kr.r[mask, 0], kr.B[mask, 0, 0]
    return np.array(
        [-0.5 * np.sum(kr.dB[i][mask, 0, 0] / B + 2 * r * kr.dr[i][mask, 0] / B - r * r * kr.dB[i][mask, 0, 0] / B**2) for i in range(S.p)]
    )


@pytest.mark.parametrize("theta", [THETA_TRUE, THETA0], ids=["true", "theta0"])
def test_loglikelihood_gradient_vs_kalman_sensitivities(day, theta):
    ll = aqf.loglikelihood(day, theta)
    assert rel_err(ll.gradient, _kf_loglik_gradient(day.model.system(theta), day.z)) < RTOL_FILTER_VS_KF


def test_loglikelihood_gradient_vs_finite_differences(day):
    """Against Richardson differences of statsmodels' value (an independent code path)."""
    ll = aqf.loglikelihood(day, THETA_TRUE)
    for i in range(2):
        fd = richardson(lambda t: _sm_loglike(day, t), THETA_TRUE, i, 3e-3 * THETA_TRUE[i])
        assert abs(fd - ll.gradient[i]) / abs(ll.gradient[i]) < RTOL_FD
        fd_own = richardson(lambda t: aqf.loglikelihood(day, t, gradient=False).value, THETA_TRUE, i, 3e-3 * THETA_TRUE[i])
        assert abs(fd_own - ll.gradient[i]) / abs(ll.gradient[i]) < RTOL_FD


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_multivariate_partially_missing_equals_statsmodels(seed):
    """m = 2 random system with single components missing (and the whole first sample):
    the UD filter's whitened-innovation likelihood == statsmodels' (which drops missing
    components the same way), and its gradient == Richardson differences."""
    from statsmodels.tsa.statespace.kalman_filter import KalmanFilter

    from aqf.functional import loglikelihood_from_run
    from reference.systems import random_family, simulate_system

    rng = np.random.default_rng(seed)
    fam = random_family(rng, 3, 2, 2, 2)
    theta = 0.1 * rng.standard_normal(2)
    S = fam.system(theta)
    z = simulate_system(rng, S, 40)
    z[0] = np.nan
    z[rng.random(z.shape) < 0.2] = np.nan

    def ours(th, gradient=True):
        return loglikelihood_from_run(aqf.ud_filter(fam.system(th), z, sensitivities=gradient))

    def statsmodels_value(th):
        St = fam.system(th)
        kf = KalmanFilter(k_endog=2, k_states=3, k_posdef=2)
        kf.bind(z.copy())
        kf["design"], kf["obs_cov"], kf["transition"] = St.H, St.R, St.Phi
        kf["selection"], kf["state_cov"] = St.Gamma, St.Q
        kf.initialize_known(St.x0bar, St.Pi0)
        kf.loglikelihood_burn = 0
        return float(kf.loglike())

    ll = ours(theta)
    ref = statsmodels_value(theta)
    assert ll.n_obs == int(np.isfinite(z).sum())
    assert abs(ll.value - ref) / abs(ref) < RTOL_LOGLIK_STATSMODELS
    for i in range(2):
        fd = richardson(statsmodels_value, theta, i, 1e-3)
        assert abs(fd - ll.gradient[i]) / max(abs(ll.gradient[i]), 1e-3 * abs(ref)) < RTOL_FD
