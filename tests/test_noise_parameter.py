"""The measurement-noise variance R as a parameter: its derivative through Algorithm 2.

R enters the MWGS pre-array of eq. 12 through its UD factors (D_R in the weights, U_R in
the measurement block, zbar = (U_R D_R)^-1 z in the first row), so dR reaches the
filter's dg, db and dD_B by the same derivative pre-array as dPhi and dGamma. These tests
check the AQF gradient and the log-likelihood gradient with respect to R against the
50-digit mpmath reference (tests/reference/mp_kalman.py, whose forward sensitivity
carries dB = dR + ...), and the likelihood with R free against statsmodels.

theta = (lambda, sigma, R) comes from ``aqf.Drcm4(R="estimate")``; ``free_noise_model``
(tests/reference/systems.py) builds the same family independently, by appending R to the
fixed-R 4dDRCM's theta, and must give the same numbers.

Data: one seeded day of the paper's model (R = 0.125^2) and one day of a clinical probe
(R = 0.02^2, theta = (0.01, 0.3)) rounded to 0.01 C, whose quantisation floor is
R = 0.01^2 / 12.

Measured relative errors vs mpmath (kernels): J <= 4e-14, dJ <= 7e-11 (dJ/dR with R at
the floor), log L <= 9e-14, dlog L <= 6e-11 (dlog L/dR at the floor); RTOL_EXTENDED
(1e-6) is the tolerance of every float64-vs-mpmath comparison.
"""

from __future__ import annotations

import mpmath
import numpy as np
import pytest

import aqf
from reference.mp_kalman import mp_aqf, mp_drcm4_system, mp_fd_gradient, mp_loglik
from reference.sm_drcm4 import Drcm4StateSpace
from reference.systems import free_noise_model, rel_err, richardson
from tolerances import MP_DPS, RTOL_EXTENDED, RTOL_FD, RTOL_LOGLIK_STATSMODELS, RTOL_MP_SELF

THETA_TRUE = (0.01, 0.3)
SEED_DAY = 20260101
N_DAY = 288
R_PAPER = 0.125**2
R_PROBE = 0.02**2
R_FLOOR = 0.01**2 / 12.0

#: (data, theta) pairs: the paper's start and truth, the probe's truth, R at the
#: quantisation floor, a fast-dynamics point and R far above the truth.
CASES = [
    ("paper", (1e-4, 1e-4, R_PAPER)),
    ("paper", (0.01, 0.3, R_PAPER)),
    ("paper", (0.05, 0.5, 1e-3)),
    ("probe", (0.01, 0.3, R_PROBE)),
    ("probe", (0.01, 0.3, R_FLOOR)),
    ("probe", (0.01, 0.3, R_PAPER)),
]
IDS = ["paper-theta0", "paper-true", "paper-fast", "probe-true", "probe-floor", "probe-Rpaper"]


@pytest.fixture(params=["kernels", "reference"])
def path(request):
    """The compiled kernels (default) and the numpy reference (aqf.backend.use_backend)."""
    with aqf.backend.use_backend(request.param):
        yield request.param


def _day(kind: str) -> np.ndarray:
    if kind == "paper":
        return aqf.simulate(aqf.Drcm4(u_star=36.0), THETA_TRUE, N_DAY, seed=SEED_DAY)
    z = aqf.simulate(aqf.Drcm4(u_star=36.0, R=R_PROBE), THETA_TRUE, N_DAY, seed=SEED_DAY)
    return np.round(z, 2)


@pytest.fixture(scope="module")
def problems():
    """Both days with the "auto" prior resolved (the prior does not depend on theta)."""
    return {kind: aqf.prepare(aqf.Drcm4(R="estimate"), _day(kind)) for kind in ("paper", "probe")}


def _fixed(problem, R):
    """The same resolved model with R fixed (same x0bar and Pi0)."""
    return aqf.prepare(aqf.Drcm4(R=R, x0bar=problem.model.x0bar, Pi0=problem.model.Pi0, stationary_deviation=True), problem.z)


@pytest.fixture(scope="module")
def exact(problems):
    """{(kind, theta): (J, dJ, log L, dlog L)} in 50 digits, rounded to float at the end."""
    out = {}
    for kind, theta in CASES:
        pr = problems[kind]
        S = mp_drcm4_system(pr.model, theta, dps=MP_DPS)
        J, G = mp_aqf(S, pr.z[:, 0])
        L, GL = mp_loglik(S, pr.z[:, 0])
        out[kind, theta] = (float(J), np.array([float(g) for g in G]), float(L), np.array([float(g) for g in GL]))
    return out


@pytest.mark.parametrize("kind,theta", CASES, ids=IDS)
def test_aqf_gradient_with_R_free_vs_mpmath(problems, exact, kind, theta, path):
    J, G = aqf.aqf_value_and_gradient(problems[kind], np.array(theta))
    Je, Ge = exact[kind, theta][:2]
    assert abs(J - Je) / abs(Je) < RTOL_EXTENDED
    assert np.all(np.abs(G - Ge) / np.abs(Ge) < RTOL_EXTENDED), (G, Ge)


@pytest.mark.parametrize("kind,theta", CASES, ids=IDS)
def test_loglikelihood_gradient_with_R_free_vs_mpmath(problems, exact, kind, theta, path):
    ll = aqf.loglikelihood(problems[kind], np.array(theta))
    Le, GLe = exact[kind, theta][2:]
    assert abs(ll.value - Le) / abs(Le) < RTOL_EXTENDED
    assert np.all(np.abs(ll.gradient - GLe) / np.abs(GLe) < RTOL_EXTENDED), (ll.gradient, GLe)


@pytest.mark.parametrize("R", [R_PAPER, R_PROBE])
def test_R_as_a_parameter_leaves_the_other_components_unchanged(problems, R):
    """R in theta changes neither J, log L nor their (lambda, sigma) derivatives."""
    for kind in ("paper", "probe"):
        pr = problems[kind]
        base = _fixed(pr, R)
        J3, G3 = aqf.aqf_value_and_gradient(pr, np.array([0.01, 0.3, R]))
        J2, G2 = aqf.aqf_value_and_gradient(base, np.array([0.01, 0.3]))
        assert J3 == J2 and np.array_equal(G3[:2], G2)
        ll3, ll2 = aqf.loglikelihood(pr, np.array([0.01, 0.3, R])), aqf.loglikelihood(base, np.array([0.01, 0.3]))
        assert ll3.value == ll2.value and np.array_equal(ll3.gradient[:2], ll2.gradient)


@pytest.mark.parametrize("kind,theta", CASES, ids=IDS)
def test_library_noise_parameter_equals_the_independent_construction(problems, kind, theta):
    pr = problems[kind]
    other = aqf.prepare(free_noise_model(_fixed(pr, R_PAPER).model), pr.z)
    th = np.array(theta)
    J, G = aqf.aqf_value_and_gradient(pr, th)
    Jo, Go = aqf.aqf_value_and_gradient(other, th)
    assert J == Jo and np.array_equal(G, Go)
    assert aqf.loglikelihood(pr, th).value == aqf.loglikelihood(other, th).value


@pytest.mark.parametrize("functional", ["aqf", "loglik"])
def test_mpmath_R_sensitivity_is_self_consistent(problems, functional):
    """The mpmath forward sensitivity with dR == mpmath central differences (relative
    step 1e-15 at 50 digits) on the first 48 probe samples, R at the floor and at 0.02^2."""
    pr = problems["probe"]
    z = pr.z[:48, 0]
    for theta in ((0.01, 0.3, R_FLOOR), (0.01, 0.3, R_PROBE)):
        S = mp_drcm4_system(pr.model, theta, dps=MP_DPS)
        G = (mp_aqf if functional == "aqf" else mp_loglik)(S, z)[1]
        Gfd = mp_fd_gradient(pr.model, theta, z, functional=functional, dps=MP_DPS)
        for g, gfd in zip(G, Gfd):
            assert abs((g - gfd) / gfd) < RTOL_MP_SELF


THETA_SM = [(0.01, 0.3, R_PAPER), (1e-4, 1e-4, R_PAPER), (0.01, 0.3, R_FLOOR), (0.1, 1.0, 0.05)]


@pytest.mark.parametrize("kind", ["paper", "probe"])
@pytest.mark.parametrize("theta", THETA_SM, ids=["true", "theta0", "floor", "far"])
def test_loglikelihood_with_R_free_equals_statsmodels(problems, kind, theta):
    """statsmodels' MLEModel with obs_cov as its third parameter, at the same theta."""
    pr = problems[kind]
    mod = Drcm4StateSpace(pr.z[:, 0], _fixed(pr, R_PAPER).model, theta, free_noise=True)
    ref = float(mod.loglike(np.asarray(theta, dtype=float)))
    ll = aqf.loglikelihood(pr, np.array(theta), gradient=False)
    assert abs(ll.value - ref) / abs(ref) < RTOL_LOGLIK_STATSMODELS


def test_loglikelihood_R_gradient_vs_statsmodels_differences(problems):
    """d log L / dR against Richardson differences of statsmodels' value (probe day, R at
    the truth and at the floor)."""
    pr = problems["probe"]
    mod = Drcm4StateSpace(pr.z[:, 0], _fixed(pr, R_PAPER).model, (0.01, 0.3, R_PROBE), free_noise=True)
    for theta in ((0.01, 0.3, R_PROBE), (0.01, 0.3, R_FLOOR)):
        theta = np.array(theta)
        g = aqf.loglikelihood(pr, theta).gradient
        fd = richardson(lambda t: float(mod.loglike(t)), theta, 2, 1e-2 * theta[2])
        assert rel_err(g[2], fd) < RTOL_FD


def _mp_condition(S, z):
    """log mean(r^2 / B) and its gradient from the mpmath Kalman recursion."""
    from reference.mp_kalman import mp_kalman

    _, _, rs, Bs, drs, dBs = mp_kalman(S, z)
    terms = [(r, B, dr, dB) for r, B, dr, dB in zip(rs, Bs, drs, dBs) if r is not None]
    n = len(terms)
    m = sum(r * r / B for r, B, _, _ in terms) / n
    dm = [sum(2 * r * dr[i] / B - r * r * dB[i] / (B * B) for r, B, dr, dB in terms) / n for i in range(S.p)]
    return float(mpmath.log(m)), np.array([float(g / m) for g in dm])


@pytest.mark.parametrize("kind,theta", CASES[1:5], ids=IDS[1:5])
def test_innovation_condition_vs_mpmath(problems, kind, theta, path):
    """The innovation-variance condition that the AQF with R estimated adds to its residuals."""
    from aqf.functional import innovation_condition, run_filter

    pr = problems[kind]
    _, run = run_filter(pr, np.array(theta))
    c = innovation_condition(run)
    ce, ge = _mp_condition(mp_drcm4_system(pr.model, theta, dps=MP_DPS), pr.z[:, 0])
    assert abs(c.value - ce) <= RTOL_EXTENDED * max(abs(ce), 1.0)
    assert np.all(np.abs(c.gradient - ge) / np.abs(ge) < RTOL_EXTENDED), (c.gradient, ge)
    assert abs(np.nanmean(c.terms)) < 1e-12  # the per-sample terms have mean 0 by construction
