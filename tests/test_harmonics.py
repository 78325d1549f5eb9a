"""aqf.Drcm (K harmonics, optional drifting mean): the 4dDRCM exactly at K = 1, the AQF,
its gradient and the likelihood against the 50-digit mpmath oracle
(tests/reference/mp_drcm.py, written from the model's definition), and the rhythm of
the whole wave against a dense-grid evaluation of a noise-free two-harmonic curve.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import aqf
from constants import N_DAY, THETA0, THETA_TRUE, U_STAR
from reference.mp_drcm import mp_drcm_system
from reference.mp_kalman import mp_aqf, mp_loglik
from tolerances import RTOL_EXTENDED

SEED = 20261214


@pytest.fixture(scope="module")
def day():
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, N_DAY, seed=SEED)
    z[[3, 4, 150]] = np.nan
    return z


def _fields(S):
    return {k: getattr(S, k) for k in ("Phi", "Gamma", "H", "Q", "R", "x0bar", "Pi0", "dPhi", "dGamma", "dH",
                                        "dQ", "dR", "dx0bar", "dPi0")}  # fmt: skip


@pytest.mark.parametrize("prior", ["auto", "paper", "diffuse"])
@pytest.mark.parametrize("purpose", aqf.lqg.PURPOSES)
def test_one_harmonic_is_the_4ddrcm_system(day, prior, purpose):
    a = aqf.Drcm(harmonics=1, u_star=U_STAR, prior=prior).prior_for(purpose, day[:, None])
    b = aqf.Drcm4(u_star=U_STAR, prior=prior).prior_for(purpose, day[:, None])
    assert a.param_names == b.param_names and a.scale_parameter == b.scale_parameter
    for theta in (THETA0, THETA_TRUE, np.array([0.2, 2.0])):
        fa, fb = _fields(a.system(theta)), _fields(b.system(theta))
        for k in fa:
            np.testing.assert_array_equal(fa[k], fb[k], err_msg=k)


@pytest.mark.parametrize("method", ["aqf", "mle"])
def test_one_harmonic_gives_the_4ddrcm_fit(day, method):
    fa = aqf.identify(aqf.Drcm(harmonics=1), day, method=method)
    fb = aqf.identify(aqf.Drcm4(), day, method=method)
    np.testing.assert_array_equal(fa.theta, fb.theta)
    np.testing.assert_array_equal(fa.std_errors, fb.std_errors)
    assert fa.n_evaluations == fb.n_evaluations
    ea, eb = aqf.estimate(aqf.Drcm(harmonics=1), fa.theta, day), aqf.estimate(aqf.Drcm4(), fb.theta, day)
    np.testing.assert_array_equal(ea.state, eb.state)
    assert (ea.amplitude, ea.acrophase_minutes) == (eb.amplitude, eb.acrophase_minutes)


def test_zero_drift_is_the_constant_mean(day):
    """drift = 0: the same filter as the 4dDRCM (an extra, zero noise column)."""
    a = aqf.prepare(aqf.Drcm(harmonics=1, drift=True), day, purpose="likelihood")
    b = aqf.prepare(aqf.Drcm4(), day, purpose="likelihood")
    la = aqf.loglikelihood(a, np.r_[THETA_TRUE, 0.0])
    lb = aqf.loglikelihood(b, THETA_TRUE)
    assert la.value == pytest.approx(lb.value, rel=1e-14)
    np.testing.assert_allclose(la.gradient[:2], lb.gradient, rtol=1e-12)
    assert aqf.aqf_value(aqf.prepare(aqf.Drcm(drift=True), day), np.r_[THETA_TRUE, 0.0]) == pytest.approx(
        aqf.aqf_value(aqf.prepare(aqf.Drcm4(), day), THETA_TRUE), rel=1e-14
    )


# (K, drift, theta): theta0 (for K = 3 there cond(W*) = 3.4e14) and typical theta
CASES = [
    (2, False, (1e-4, 1e-4)),
    (2, False, (0.01, 0.3)),
    (3, False, (1e-4, 1e-4)),
    (3, False, (0.005, 0.1)),
    (3, False, (0.01, 0.3)),
    (1, True, (1e-4, 1e-4, 0.05)),
    (1, True, (0.01, 0.3, 0.05)),
    (2, True, (1e-4, 1e-4, 0.05)),
    (2, True, (0.01, 0.3, 0.2)),
]


@pytest.mark.parametrize("K,drift,theta", CASES)
def test_aqf_gradient_and_likelihood_vs_mpmath(day, K, drift, theta):
    z = day[:60]
    model = aqf.Drcm(harmonics=K, drift=drift)
    problem = aqf.prepare(model, z)
    J_mp, dJ_mp = mp_aqf(mp_drcm_system(problem.model, theta), list(z), s=problem.structure.s)
    J, dJ = aqf.aqf_value_and_gradient(problem, theta)
    dJ_mp = np.array([float(v) for v in dJ_mp])
    assert abs(J - float(J_mp)) <= RTOL_EXTENDED * abs(float(J_mp))
    assert np.max(np.abs(dJ - dJ_mp)) <= RTOL_EXTENDED * np.max(np.abs(dJ_mp))
    lik = aqf.prepare(model, z, purpose="likelihood")
    L_mp, dL_mp = mp_loglik(mp_drcm_system(lik.model, theta), list(z))
    ll = aqf.loglikelihood(lik, theta)
    dL_mp = np.array([float(v) for v in dL_mp])
    assert abs(ll.value - float(L_mp)) <= RTOL_EXTENDED * abs(float(L_mp))
    assert np.max(np.abs(ll.gradient - dL_mp)) <= RTOL_EXTENDED * np.max(np.abs(dL_mp))


def test_three_harmonics_at_theta0(day):
    """K = 3 at tau = 5 min and lambda = 1e-4: cond(W*) = 3.4e14, yet the AQF multiplies W*
    and never inverts it (its value matches the oracle above). The search compares theta0
    with the model's candidates and fits from the best; started at theta0 without the
    search, the damped Gauss-Newton leaves the lambda bound (held by the active set while
    the step points out of the box) and reaches the same fit, to the optimizer's
    tolerance (the two paths end at different iterates of the same minimum)."""
    model = aqf.Drcm(harmonics=3)
    assert np.isfinite(aqf.aqf_value(model, THETA0, day))
    fit = aqf.identify(model, day, method="aqf", theta0=THETA0)
    assert fit.converged and not any(fit.on_bound)
    lone = aqf.identify(model, day, method="aqf", theta0=THETA0, search=None)
    assert lone.converged and not any(lone.on_bound)
    np.testing.assert_allclose(lone.theta, fit.theta, rtol=1e-5)


def _two_harmonic_curve(t, phase1, a2, phase2):
    w = 2 * math.pi / 1440.0
    return np.cos(w * t - phase1) + a2 * np.cos(2 * w * t - phase2)


@pytest.mark.parametrize("a2,phase2", [(0.3, 1.0), (0.6, -2.0), (0.0, 0.0)])
def test_rhythm_of_a_noise_free_two_harmonic_wave(a2, phase2):
    """Amplitude (peak-to-trough / 2) and the time of the maximum of the whole wave, against
    the same curve evaluated on a 0.01-minute grid over one period."""
    tau, n = 5.0, 2 * N_DAY
    t = np.arange(n) * tau
    z = U_STAR + _two_harmonic_curve(t, 0.7, a2, phase2)
    est = aqf.estimate(aqf.Drcm(harmonics=2, R=1e-8), (0.01, 1e-4), z)
    u = np.arange(0.0, 1440.0, 0.01)
    ref = _two_harmonic_curve(u, 0.7, a2, phase2)
    assert abs(est.amplitude - 0.5 * (ref.max() - ref.min())) < 1e-3
    gap = abs(est.acrophase_minutes - u[np.argmax(ref)])
    assert min(gap, 1440.0 - gap) < 0.5  # minutes


def test_a_second_harmonic_is_recovered():
    """Data with a second harmonic of amplitude 0.3 C: the K = 2 smoothed wave follows the
    true wave far better than the K = 1 one."""
    model = aqf.Drcm(harmonics=2, u_star=U_STAR)
    x0 = np.r_[model.base.true_initial_state(), 0.15, 0.15]  # pair 2: amplitude sqrt(2 (a^2 + b^2)) = 0.3
    z, x = aqf.simulate(model, THETA_TRUE, 2 * N_DAY, seed=SEED, x0=x0, return_states=True)
    truth = x @ model.readout.circadian
    rms = {}
    for K in (1, 2):
        m = aqf.Drcm(harmonics=K)
        fit = aqf.identify(m, z, method="mle")
        rms[K] = float(np.sqrt(np.mean((aqf.estimate(m, fit.theta, z, smooth=True).smoothed_circadian - truth) ** 2)))
    assert rms[2] < 0.6 * rms[1]


@pytest.mark.parametrize("bad", [0, 13, 1.5, True, "2"])
def test_harmonics_must_be_a_small_positive_integer(bad):
    with pytest.raises(aqf.InputError) as err:
        aqf.Drcm(harmonics=bad)
    assert err.value.field == "harmonics"


def test_aliased_harmonics_are_refused():
    """tau = period / 3: harmonic 2 rotates by 4 pi / 3, the same as harmonic 1 backwards."""
    with pytest.raises(aqf.UnobservableError) as err:
        aqf.Drcm(harmonics=2, tau=480.0)
    assert err.value.field == "harmonics"
