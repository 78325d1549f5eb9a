"""A second model family runs through the generic code unchanged.

``tests/reference/ar1_level.py`` (an AR(1) deviation around a constant level, n = 2,
no circadian wave) implements only :class:`aqf.lqg.ParametrisedModel`. Its likelihood
and filtered state are checked against statsmodels' ``UnobservedComponents`` (its own
parametrisation: ar.L1 = exp(-lambda tau), sigma2.ar = sigma^2 (1 - ar.L1^2),
sigma2.irregular = R, with the same known initial condition), and ``aqf.identify``
(both methods) and ``aqf.estimate`` recover a simulated truth.
"""

from __future__ import annotations

import numpy as np
import pytest
import statsmodels.api as sm

import aqf
from reference.ar1_level import Ar1Level
from reference.systems import rel_err
from tolerances import RTOL_FILTER_VS_KF, RTOL_LOGLIK_STATSMODELS, Z_RECOVERY

TRUTH = np.array([0.05, 0.3])
N = 1000
SEEDS = range(8)


def _series(seed: int, n: int = N) -> np.ndarray:
    return aqf.simulate(Ar1Level(u_star=36.0), TRUTH, n, seed=seed)


def _unobserved_components(z: np.ndarray, model: Ar1Level, theta) -> tuple:
    """statsmodels' AR(1) + constant level + irregular with our prior; its params at theta."""
    S = model.system(np.asarray(theta, dtype=float))
    uc = sm.tsa.UnobservedComponents(z, level="deterministic constant", autoregressive=1)
    # statsmodels orders the states [level, ar]
    uc.ssm.initialize_known(S.x0bar[::-1].copy(), np.diag(np.diag(S.Pi0)[::-1]))
    uc.ssm.loglikelihood_burn = 0
    d = np.exp(-theta[0] * model.tau)
    return uc, np.array([model.R, theta[1] ** 2 * (1.0 - d * d), d])


def test_it_satisfies_the_protocol():
    assert isinstance(Ar1Level(), aqf.ParametrisedModel)
    assert aqf.min_samples(Ar1Level()) == 4


@pytest.mark.parametrize("theta", [TRUTH, np.array([1e-3, 0.1]), np.array([0.5, 2.0])], ids=["true", "start", "far"])
def test_loglikelihood_equals_unobserved_components(theta):
    z = _series(0, 300)
    z[[5, 6, 100]] = np.nan
    problem = aqf.prepare(Ar1Level(), z, purpose="likelihood")
    uc, params = _unobserved_components(z, problem.model, theta)
    ours = aqf.loglikelihood(problem, theta).value
    assert abs(ours - uc.loglike(params)) <= RTOL_LOGLIK_STATSMODELS * abs(ours)


def test_filtered_state_equals_unobserved_components():
    z = _series(1, 300)
    z[[0, 50, 51]] = np.nan
    est = aqf.estimate(Ar1Level(), TRUTH, z)
    problem = aqf.prepare(Ar1Level(), z, purpose="estimate")
    uc, params = _unobserved_components(z, problem.model, TRUTH)
    res = uc.filter(params)
    assert rel_err(est.state, res.filtered_state[::-1].T) < RTOL_FILTER_VS_KF
    assert rel_err(est.daily_mean_std, np.sqrt(res.filtered_state_cov[0, 0])) < RTOL_FILTER_VS_KF


@pytest.mark.parametrize("method", ["aqf", "mle"])
def test_identify_recovers_the_truth(method):
    rel = []
    for seed in SEEDS:
        fit = aqf.identify(Ar1Level(), _series(seed), method=method)
        assert fit.converged, fit.message
        assert not any(fit.on_bound)
        np.testing.assert_array_equal(fit.theta0, Ar1Level().default_theta0())
        assert np.all(np.isfinite(fit.std_errors)) and np.all(fit.std_errors > 0)
        assert np.all(np.abs(fit.theta - TRUTH) <= Z_RECOVERY * fit.std_errors), (seed, fit.theta, fit.std_errors)
        rel.append(np.abs(fit.theta - TRUTH) / TRUTH)
    # measured over 60 seeds: median relative error 0.11 / 0.08 (AQF), 0.08 / 0.02 (MLE)
    assert np.all(np.median(rel, axis=0) < 0.25)


def test_estimate_without_a_circadian_wave():
    z = _series(2)
    est = aqf.estimate(Ar1Level(), TRUTH, z)
    assert est.circadian is None and est.amplitude is None
    assert est.acrophase_minutes is None and est.acrophase_clock is None
    assert est.state.shape == (N, 2) and est.covariance.shape == (N, 2, 2)
    np.testing.assert_array_equal(est.daily_mean, est.state[:, 1])
    np.testing.assert_array_equal(est.deviation, est.state[:, 0])
    assert abs(est.daily_mean_final - 36.0) < 3 * est.daily_mean_final_std
    assert est.whiteness.p_value > 0.01


def test_identify_many_runs_it_unchanged():
    series = [_series(seed, 300) for seed in range(3)]
    fits = aqf.identify_many(Ar1Level(), series, n_jobs=1)
    for z, fit in zip(series, fits):
        np.testing.assert_array_equal(fit.theta, aqf.identify(Ar1Level(), z).theta)
