"""The adaptive UD filter (Algorithms 1-2, aqf/udfilter.py) against the conventional
Kalman predictor with forward sensitivities (aqf/kalman.py) and finite differences.

docs/method.md section 13: UD filter == conventional KF (g, P = U D U^T) to ~1e-9 relative where the
problem is well conditioned; U unit upper triangular and D > 0 throughout; dg (Algorithm
2) == differentiated KF == central differences.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import aqf
from aqf._kernels import ud_filter_fast
from aqf.kalman import kalman_predictor
from reference.systems import random_family, rel_err, richardson, simulate_system, ud_covariances
from tolerances import RTOL_FD, RTOL_FILTER_VS_KF
from constants import THETA0, THETA_TRUE


families = st.tuples(
    st.integers(min_value=1, max_value=5),  # n
    st.integers(min_value=1, max_value=3),  # m
    st.integers(min_value=1, max_value=3),  # q
    st.integers(min_value=0, max_value=2**32 - 1),  # seed
)


def _random_case(n, m, q, seed, N=20, p=2):
    rng = np.random.default_rng(seed)
    fam = random_family(rng, n, m, q, p)
    theta = 0.1 * rng.standard_normal(p)
    S = fam.system(theta)
    z = simulate_system(rng, S, N)
    return fam, theta, S, z, rng


def _assert_ud_shape(run):
    n = run.U.shape[1]
    assert np.all(run.d > 0), "D must stay positive"
    assert np.all(np.diagonal(run.U, axis1=1, axis2=2) == 1.0)
    assert np.all(np.tril(run.U, -1) == 0.0)
    assert run.g.shape[1] == n


@settings(max_examples=15, deadline=None, derandomize=True)
@given(families)
def test_ud_filter_equals_kalman_random_systems(case):
    fam, theta, S, z, _ = _random_case(*case)
    kr = kalman_predictor(S, z)
    for run in (aqf.ud_filter(S, z), ud_filter_fast(S, z)):  # reference and (compiled) kernel
        _assert_ud_shape(run)
        assert rel_err(run.g, kr.g) < RTOL_FILTER_VS_KF
        assert rel_err(ud_covariances(run), kr.P) < RTOL_FILTER_VS_KF
        for i in range(S.p):
            assert rel_err(run.dg[i], kr.dg[i]) < RTOL_FILTER_VS_KF
        # innovations: r = U_B D_B b and B = U_B D_B U_B^T
        r = np.einsum("tij,tj,tj->ti", run.U_B, run.d_B, run.b)
        assert rel_err(r, kr.r) < RTOL_FILTER_VS_KF
        assert rel_err(np.einsum("tij,tj,tkj->tik", run.U_B, run.d_B, run.U_B), kr.B) < RTOL_FILTER_VS_KF


@settings(max_examples=10, deadline=None, derandomize=True)
@given(families)
def test_ud_sensitivities_vs_finite_differences_random(case):
    fam, theta, S, z, _ = _random_case(*case, N=12)
    run = aqf.ud_filter(S, z)
    for i in range(S.p):
        fd = richardson(lambda th: aqf.ud_filter(fam.system(th), z, sensitivities=False).g, theta, i, 1e-3)
        assert rel_err(run.dg[i], fd) < RTOL_FD


def test_ud_filter_equals_kalman_drcm4(day):
    S = day.model.system(THETA_TRUE)
    run = aqf.ud_filter(S, day.z)
    kr = kalman_predictor(S, day.z)
    _assert_ud_shape(run)
    assert rel_err(run.g, kr.g) < RTOL_FILTER_VS_KF
    assert rel_err(ud_covariances(run), kr.P) < RTOL_FILTER_VS_KF
    for i in range(2):
        assert rel_err(run.dg[i], kr.dg[i]) < RTOL_FILTER_VS_KF
    assert rel_err(run.d_B[:, 0], kr.B[:, 0, 0]) < RTOL_FILTER_VS_KF


def test_fast_kernel_equals_reference(day):
    """aqf._kernels.ud_filter_fast (what the AQF calls; may be compiled) == ud_filter."""
    for theta in (THETA_TRUE, THETA0):
        S = day.model.system(theta)
        ref = aqf.ud_filter(S, day.z)
        fast = ud_filter_fast(S, day.z, sensitivities=True)
        assert rel_err(fast.g, ref.g) < RTOL_FILTER_VS_KF
        assert rel_err(fast.dg, ref.dg) < RTOL_FILTER_VS_KF
        assert rel_err(np.asarray(fast.d), ref.d) < RTOL_FILTER_VS_KF
        mask = np.isfinite(ref.b)
        assert rel_err(np.asarray(fast.b)[mask], ref.b[mask]) < RTOL_FILTER_VS_KF


def test_ud_sensitivities_vs_finite_differences_drcm4(day):
    z = day.z[:96]
    S = day.model.system(THETA_TRUE)
    run = aqf.ud_filter(S, z)
    for i in range(2):
        # relative step 1e-4 on theta_i: Richardson truncation (h/2)^4 ~ 1e-17 relative
        h = 1e-4 * THETA_TRUE[i]
        fd = richardson(lambda th: aqf.ud_filter(day.model.system(th), z, sensitivities=False).g, THETA_TRUE, i, h)
        assert rel_err(run.dg[i], fd) < RTOL_FD


def _gaps(N, rng):
    mask = np.zeros(N, dtype=bool)
    mask[:3] = True  # a gap at the very start
    mask[N - 2 :] = True  # and at the end
    mask[rng.choice(np.arange(3, N - 2), size=N // 6, replace=False)] = True  # scattered
    mask[N // 2 : N // 2 + 7] = True  # a longer hole
    return mask


def test_ud_filter_with_gaps_equals_kalman_drcm4(day):
    rng = np.random.default_rng(11)
    z = day.z[:144].copy()
    z[_gaps(z.shape[0], rng)] = np.nan
    for theta in (THETA_TRUE, THETA0):
        S = day.model.system(theta)
        run = aqf.ud_filter(S, z)
        kr = kalman_predictor(S, z)
        _assert_ud_shape(run)
        assert rel_err(run.g, kr.g) < RTOL_FILTER_VS_KF
        assert rel_err(ud_covariances(run), kr.P) < RTOL_FILTER_VS_KF
        for i in range(2):
            assert rel_err(run.dg[i], kr.dg[i]) < RTOL_FILTER_VS_KF
        assert np.all(np.isnan(run.b[np.isnan(z[:, 0])]))
        fast = ud_filter_fast(S, z)  # the (compiled) kernel over the same gaps
        assert rel_err(fast.g, run.g) < RTOL_FILTER_VS_KF and rel_err(fast.dg, run.dg) < RTOL_FILTER_VS_KF
        assert np.array_equal(np.isnan(np.asarray(fast.b)), np.isnan(run.b))
        # across a gap the prediction is the pure time update: g[t+1] = Phi g[t]
        t = 1
        assert rel_err(run.g[t + 1], S.Phi @ run.g[t]) < 1e-13


def _kalman_partial(S, z):
    """Reference predictor that updates with the observed components of z[t] only."""
    g, P = S.x0bar.copy(), S.Pi0.copy()
    gs, Ps = [g], [P]
    for zt in z:
        obs = np.isfinite(zt)
        gn, Pn = S.Phi @ g, S.Phi @ P @ S.Phi.T + S.Gamma @ S.Q @ S.Gamma.T
        if obs.any():
            H, R = S.H[obs], S.R[np.ix_(obs, obs)]
            B = R + H @ P @ H.T
            K = np.linalg.solve(B, (S.Phi @ P @ H.T).T).T
            gn = gn + K @ (zt[obs] - H @ g)
            Pn = Pn - K @ B @ K.T
        g, P = gn, 0.5 * (Pn + Pn.T)
        gs.append(g), Ps.append(P)
    return np.array(gs), np.array(Ps)


@settings(max_examples=8, deadline=None, derandomize=True)
@given(families)
def test_ud_filter_partial_missing_components(case):
    """m > 1 with single components missing, including the whole first sample."""
    fam, theta, S, z, rng = _random_case(*case, N=20)
    z = z.copy()
    z[0] = np.nan
    z[rng.random(z.shape) < 0.25] = np.nan
    run = aqf.ud_filter(S, z)
    g, P = _kalman_partial(S, z)
    _assert_ud_shape(run)
    assert rel_err(run.g, g) < RTOL_FILTER_VS_KF
    assert rel_err(ud_covariances(run), P) < RTOL_FILTER_VS_KF
    for i in range(S.p):
        fd = richardson(lambda th: aqf.ud_filter(fam.system(th), z, sensitivities=False).g, theta, i, 1e-3)
        assert rel_err(run.dg[i], fd) < RTOL_FD
