"""The AQF (eq. 14-21, aqf/functional.py): value and gradient from the adaptive UD filter
against the conventional KF with forward sensitivities, Richardson central differences,
and the window conventions with missing samples (a window component on a gap is dropped,
N' = components present / s)."""

from __future__ import annotations

import numpy as np
import pytest

import aqf
from reference.systems import aqf_from_kalman, obs_matrix_single_output, rel_err, richardson
from tolerances import RTOL_EXACT_ALGEBRA, RTOL_FD, RTOL_FD_THETA0, RTOL_FILTER_VS_KF
from constants import SEED_DAY, THETA0, THETA_TRUE, U_STAR



@pytest.fixture(params=["kernels", "reference"])
def path(request):
    """Run a test through the compiled kernels (the default) and through the numpy
    reference (aqf.backend.use_reference)."""
    with aqf.backend.use_backend(request.param):
        yield request.param


@pytest.fixture(scope="module")
def gappy():
    """Half a day with gaps at the start, in the middle (a 35-minute hole), scattered, at the end."""
    model = aqf.Drcm4(u_star=U_STAR)
    z = aqf.simulate(model, THETA_TRUE, 144, seed=SEED_DAY + 1)
    rng = np.random.default_rng(3)
    gaps = np.zeros(z.size, dtype=bool)
    gaps[:2] = gaps[70:77] = gaps[-1] = True
    gaps[rng.choice(np.arange(2, 140), size=12, replace=False)] = True
    z[gaps] = np.nan
    return aqf.prepare(model, z), gaps


@pytest.mark.parametrize("theta", [THETA_TRUE, THETA0], ids=["true", "theta0"])
def test_aqf_equals_kalman_aqf(day, theta, path):
    J, G = aqf.aqf_value_and_gradient(day, theta)
    Jk, Gk = aqf_from_kalman(day.model.system(theta), day.z)
    assert abs(J - Jk) / abs(Jk) < RTOL_FILTER_VS_KF
    assert rel_err(G, Gk) < RTOL_FILTER_VS_KF
    assert aqf.aqf_value(day, theta) == J  # value alone: same filter pass, no sensitivities


def test_aqf_gradient_vs_finite_differences_true_theta(day):
    _, G = aqf.aqf_value_and_gradient(day, THETA_TRUE)
    for i in range(2):
        # relative step 3e-3: Richardson truncation ~1e-10, roundoff ~eps J / h ~ 1e-11 (measured)
        fd = richardson(lambda t: aqf.aqf_value(day, t), THETA_TRUE, i, 3e-3 * THETA_TRUE[i])
        assert abs(fd - G[i]) / abs(G[i]) < RTOL_FD


def test_aqf_gradient_vs_finite_differences_theta0(day):
    _, G = aqf.aqf_value_and_gradient(day, THETA0)
    for i in range(2):
        fd = richardson(lambda t: aqf.aqf_value(day, t), THETA0, i, 3e-3 * THETA0[i])
        assert abs(fd - G[i]) / abs(G[i]) < RTOL_FD_THETA0


def test_residual_layout_and_least_squares_form(day, path):
    res = aqf.aqf_residuals(day, THETA_TRUE)
    N = day.z.shape[0]
    assert res.eps.shape == (N - 3, 4) and res.deps.shape == (2, N - 3, 4)
    assert res.n_windows == N - 3  # full data: N' = N - s + 1
    # eq. 15 written out: eps[t, k] = z[t + k] - (H Phi^k) g[t]
    S = day.model.system(THETA_TRUE)
    run = aqf.ud_filter(S, day.z)
    W, _ = obs_matrix_single_output(S, 4)
    for t in (0, 1, 100, N - 4):
        for k in range(4):
            assert res.eps[t, k] == pytest.approx(day.z[t + k, 0] - W[k] @ run.g[t], rel=1e-12, abs=1e-12)
    f, jac = res.least_squares()
    assert 0.5 * f @ f == pytest.approx(res.value(), rel=RTOL_EXACT_ALGEBRA)
    assert rel_err(jac.T @ f, res.gradient()) < RTOL_EXACT_ALGEBRA


def test_burn_in_drops_leading_windows(day, path):
    full = aqf.aqf_residuals(day, THETA_TRUE)
    cut = aqf.aqf_residuals(day, THETA_TRUE, burn_in=10)
    assert np.all(np.isnan(cut.eps[:10])) and np.array_equal(cut.eps[10:], full.eps[10:])
    assert cut.n_windows == full.n_windows - 10
    e = full.eps[10:].ravel()
    assert cut.value() == pytest.approx(e @ e / (2 * (full.n_windows - 10)), rel=RTOL_EXACT_ALGEBRA)


def test_gap_windows_drop_components(gappy, path):
    problem, gaps = gappy
    res = aqf.aqf_residuals(problem, THETA_TRUE)
    T = problem.z.shape[0] - 3
    expected_missing = np.stack([gaps[k : k + T] for k in range(4)], axis=1)
    assert np.array_equal(~np.isfinite(res.eps), expected_missing)
    assert np.array_equal(~np.isfinite(res.deps[0]), expected_missing)
    assert res.n_windows == (~expected_missing).sum() / 4
    assert np.isfinite(res.value()) and np.all(np.isfinite(res.gradient()))


@pytest.mark.parametrize("theta", [THETA_TRUE, THETA0], ids=["true", "theta0"])
def test_gap_aqf_equals_kalman_aqf(gappy, theta, path):
    problem, _ = gappy
    J, G = aqf.aqf_value_and_gradient(problem, theta)
    Jk, Gk = aqf_from_kalman(problem.model.system(theta), problem.z)
    assert abs(J - Jk) / abs(Jk) < RTOL_FILTER_VS_KF
    assert rel_err(G, Gk) < RTOL_FILTER_VS_KF


def test_gap_aqf_gradient_vs_finite_differences(gappy):
    problem, _ = gappy
    _, G = aqf.aqf_value_and_gradient(problem, THETA_TRUE)
    for i in range(2):
        fd = richardson(lambda t: aqf.aqf_value(problem, t), THETA_TRUE, i, 3e-3 * THETA_TRUE[i])
        assert abs(fd - G[i]) / abs(G[i]) < RTOL_FD


def test_model_and_problem_entry_points_agree(day):
    model = aqf.Drcm4(u_star=36.0)
    z = day.z[:, 0]
    assert aqf.aqf_value(model, THETA_TRUE, z) == aqf.aqf_value(day, THETA_TRUE)
