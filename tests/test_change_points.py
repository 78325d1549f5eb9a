"""aqf.experiments.change_points: the GLS steps against a filter that carries them as states."""

from __future__ import annotations

import numpy as np
import pytest

from aqf.experiments import change_points, day_jumps
from aqf.experiments.days import DAYS, N_DAY, simulate_week
from tolerances import RTOL_FLAT_PRIOR_VS_GLS, RTOL_LOGLIK_STATSMODELS

THETA = np.array([0.0096, 0.305])
STEPS = (3, 5)
#: Prior variance of a step in the filter that carries the steps as states (C^2): against
#: the steps' GLS information (~1 / 0.08^2) it is flat to ~1e-8 relative.
STEP_PRIOR_VAR = 1e6


@pytest.fixture(scope="module")
def week():
    z, _ = simulate_week(5, "step")
    return z


def _with_step_states(z, theta, days):
    """statsmodels' smoother of the 4dDRCM plus one constant state per step, observed
    through the time-varying design [H, x_1[t], ..., x_k[t]]; the steps have the nearly
    flat prior N(0, STEP_PRIOR_VAR I) and the 4dDRCM's state at the start the prior of
    the corrected series, x0 = x0bar(z) - x0bar(X) delta + e, e ~ N(0, Pi0(z))."""
    from statsmodels.tsa.statespace.kalman_smoother import KalmanSmoother

    s = day_jumps._resolved(z).system(theta)
    n, k = z.shape[0], 4 + len(days)
    ks = KalmanSmoother(k_endog=1, k_states=k, k_posdef=1)
    ks.bind(z.reshape(-1, 1).copy())
    design = np.zeros((1, k, n))
    design[0, :4, :] = s.H.reshape(-1)[:, None]
    for i, d in enumerate(days):
        design[0, 4 + i, :] = change_points.step_regressor(d)
    transition = np.eye(k)
    transition[:4, :4] = s.Phi
    selection = np.zeros((k, 1))
    selection[:4] = s.Gamma
    ks["design"], ks["obs_cov"], ks["transition"] = design, s.R, transition
    ks["selection"], ks["state_cov"] = selection, s.Q
    shift = np.array([day_jumps._resolved(change_points.step_regressor(d)).x0bar for d in days]).T
    cov = np.zeros((k, k))
    cov[:4, :4] = s.Pi0 + STEP_PRIOR_VAR * shift @ shift.T
    cov[:4, 4:] = -STEP_PRIOR_VAR * shift
    cov[4:, :4] = cov[:4, 4:].T
    cov[4:, 4:] = STEP_PRIOR_VAR * np.eye(len(days))
    ks.initialize_known(np.r_[s.x0bar, np.zeros(len(days))], cov)
    return ks.smooth()


def test_the_steps_and_day_means_are_those_of_the_steps_as_diffuse_states(week):
    fit = change_points.step_fit(week, THETA, STEPS)
    out = _with_step_states(week, THETA, STEPS)
    idx = [3] + [4 + i for i in range(len(STEPS))]
    np.testing.assert_allclose(fit.delta, out.smoothed_state[4:, -1], rtol=RTOL_FLAT_PRIOR_VS_GLS)
    np.testing.assert_allclose(fit.delta_cov, out.smoothed_state_cov[4:, 4:, -1], rtol=RTOL_FLAT_PRIOR_VS_GLS)
    for day in range(DAYS):
        g = np.r_[1.0, [1.0 if day >= d else 0.0 for d in STEPS]]
        t = day * N_DAY + N_DAY // 2  # every state is constant: any sample of the day
        cov = out.smoothed_state_cov[np.ix_(idx, idx, [t])][:, :, 0]
        assert fit.means[day] == pytest.approx(g @ out.smoothed_state[idx, t], rel=RTOL_FLAT_PRIOR_VS_GLS)
        assert fit.stds[day] == pytest.approx(np.sqrt(g @ cov @ g), rel=RTOL_FLAT_PRIOR_VS_GLS)


def test_the_profile_likelihood_is_the_filters_at_the_estimated_steps(week):
    fit = change_points.step_fit(week, THETA, STEPS)
    X = np.array([change_points.step_regressor(d) for d in STEPS]).T
    system = day_jumps._resolved(week).system(THETA)
    prior = system.x0bar - np.array([day_jumps._resolved(x).x0bar for x in X.T]).T @ fit.delta
    direct = day_jumps._smoother(week - X @ fit.delta, system, None, x0bar=prior).loglike()
    assert fit.loglike == pytest.approx(direct, rel=RTOL_LOGLIK_STATSMODELS)


def test_a_mixture_interval_excludes_zero_only_with_the_step_model_all_but_certain(week):
    fits = [change_points.step_fit(week, THETA, ()), change_points.step_fit(week, THETA, (3,))]
    truth = np.r_[np.full(3, 36.0), np.full(4, 36.3)]
    certain = change_points.answer([0.0, 1.0], fits, truth)
    mixed = change_points.answer([0.1, 0.9], fits, truth)  # 10 % on "no change" at the midnight
    assert certain["excludes"][3] and not mixed["excludes"][3]
    assert not any(certain["excludes"][d] for d in (1, 2, 4, 5, 6))
