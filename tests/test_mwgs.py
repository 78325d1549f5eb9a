"""MWGS orthogonalisation of the pre-array rows and its derivative (aqf/mwgs.py).

Checks: the defining identities A^T = Adag B^T, B^T Dw B = Ddag, A^T Dw A = Adag Ddag
Adag^T; uniqueness (Adag, Ddag are the UD factors of A^T Dw A); closed forms for k = 2;
the derivative (Algorithm 2, docs/method.md section 5.2) against the derivative of the UD factors of
A^T Dw A and against Richardson central differences.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aqf.mwgs import mwgs, mwgs_derivative
from aqf.ud import ud_factor, ud_factor_derivative
from reference.systems import rel_err, richardson
from tolerances import RTOL_EXACT_ALGEBRA, RTOL_FD

cases = st.tuples(
    st.integers(min_value=1, max_value=7),  # k rows
    st.integers(min_value=0, max_value=4),  # extra columns r - k
    st.integers(min_value=0, max_value=2**32 - 1),  # seed
)


def _problem(k, extra, seed, p=2):
    rng = np.random.default_rng(seed)
    r = k + extra
    pre = rng.standard_normal((k, r))
    w = rng.uniform(0.2, 3.0, r)
    dpre = rng.standard_normal((p, k, r))
    dw = rng.standard_normal((p, r))
    return pre, w, dpre, dw


@settings(max_examples=60, deadline=None, derandomize=True)
@given(cases)
def test_mwgs_identities(case):
    pre, w, _, _ = _problem(*case)
    k = pre.shape[0]
    A_dag, d_dag, B = mwgs(pre, w)
    assert np.array_equal(np.diag(A_dag), np.ones(k)) and np.all(np.tril(A_dag, -1) == 0.0)
    assert np.all(d_dag > 0)
    assert rel_err(A_dag @ B.T, pre) < RTOL_EXACT_ALGEBRA  # A^T = Adag B^T
    BtDB = B.T @ (w[:, None] * B)
    assert rel_err(BtDB, np.diag(d_dag)) < RTOL_EXACT_ALGEBRA  # B^T Dw B = Ddag
    M = pre @ (w[:, None] * pre.T)  # A^T Dw A
    assert rel_err((A_dag * d_dag) @ A_dag.T, M) < RTOL_EXACT_ALGEBRA
    # uniqueness of the UD factorisation: (Adag, Ddag) are the UD factors of A^T Dw A
    U, d = ud_factor(M)
    assert rel_err(A_dag, U) < 1e2 * RTOL_EXACT_ALGEBRA * np.linalg.cond(M)
    assert rel_err(d_dag, d) < 1e2 * RTOL_EXACT_ALGEBRA * np.linalg.cond(M)


def test_mwgs_closed_form_two_rows():
    # rows a0, a1: Ddag1 = a1' W a1, Adag01 = a0' W a1 / Ddag1, Ddag0 = a0' W a0 - (a0' W a1)^2 / Ddag1
    a0, a1 = np.array([1.0, 2.0, -1.0]), np.array([0.5, -1.0, 3.0])
    w = np.array([2.0, 0.5, 1.5])
    ip = lambda x, y, ww=w: float(np.sum(x * ww * y))  # noqa: E731
    A_dag, d_dag, _ = mwgs(np.vstack([a0, a1]), w)
    assert d_dag[1] == pytest.approx(ip(a1, a1), rel=RTOL_EXACT_ALGEBRA)
    assert A_dag[0, 1] == pytest.approx(ip(a0, a1) / ip(a1, a1), rel=RTOL_EXACT_ALGEBRA)
    assert d_dag[0] == pytest.approx(ip(a0, a0) - ip(a0, a1) ** 2 / ip(a1, a1), rel=RTOL_EXACT_ALGEBRA)
    # derivative of the closed forms in the direction (da0, da1, dw)
    da0, da1, dw = np.array([0.1, 0.0, 0.3]), np.array([-0.2, 0.4, 0.0]), np.array([0.5, -0.1, 0.2])
    s11, s01, s00 = ip(a1, a1), ip(a0, a1), ip(a0, a0)
    ds11 = 2 * ip(a1, da1) + ip(a1, a1, dw)
    ds01 = ip(da0, a1) + ip(a0, da1) + ip(a0, a1, dw)
    ds00 = 2 * ip(a0, da0) + ip(a0, a0, dw)
    dres = mwgs_derivative(mwgs(np.vstack([a0, a1]), w), np.vstack([da0, da1])[None], w, dw[None])
    assert dres.dd_dag[0, 1] == pytest.approx(ds11, rel=RTOL_EXACT_ALGEBRA)
    assert dres.dA_dag[0, 0, 1] == pytest.approx(ds01 / s11 - s01 * ds11 / s11**2, rel=RTOL_EXACT_ALGEBRA)
    assert dres.dd_dag[0, 0] == pytest.approx(ds00 - 2 * s01 * ds01 / s11 + s01**2 * ds11 / s11**2, rel=RTOL_EXACT_ALGEBRA)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(cases)
def test_mwgs_derivative_vs_ud_derivative(case):
    """dAdag, dDdag == derivative of the UD factors of M = A^T Dw A (an independent route)."""
    pre, w, dpre, dw = _problem(*case)
    res = mwgs(pre, w)
    der = mwgs_derivative(res, dpre, w, dw)
    M = pre @ (w[:, None] * pre.T)
    dM = np.stack(
        [dpre[i] @ (w[:, None] * pre.T) + pre @ (w[:, None] * dpre[i].T) + pre @ (dw[i][:, None] * pre.T) for i in range(2)]
    )
    U, d = ud_factor(M)
    dU, dd = ud_factor_derivative(U, d, dM)
    tol = 1e2 * RTOL_EXACT_ALGEBRA * np.linalg.cond(M) ** 2
    for i in range(2):
        assert np.all(np.tril(der.dA_dag[i]) == 0.0)
        assert rel_err(der.dA_dag[i], dU[i]) < tol
        assert rel_err(der.dd_dag[i], dd[i]) < tol


@settings(max_examples=30, deadline=None, derandomize=True)
@given(cases)
def test_mwgs_derivative_vs_finite_differences(case):
    pre, w, dpre, dw = _problem(*case)
    der = mwgs_derivative(mwgs(pre, w), dpre, w, dw)
    cond = np.linalg.cond(pre @ (w[:, None] * pre.T))
    for i in range(2):

        def f(t, i=i):
            A_dag, d_dag, _ = mwgs(pre + t[0] * dpre[i], w + t[0] * dw[i])
            return np.concatenate([A_dag.ravel(), d_dag])

        h = 1e-3 / np.sqrt(cond)  # truncation O(h^4 cond^5) vs roundoff O(cond eps / h)
        fd = richardson(f, np.zeros(1), 0, h)
        an = np.concatenate([der.dA_dag[i].ravel(), der.dd_dag[i]])
        assert rel_err(an, fd) < RTOL_FD * cond


def test_mwgs_zero_weight_column():
    """A zero weight (a singular process-noise factor D_Q) leaves the identities intact."""
    rng = np.random.default_rng(7)
    pre = rng.standard_normal((3, 5))
    w = np.array([0.0, 1.0, 2.0, 0.5, 1.0])
    A_dag, d_dag, B = mwgs(pre, w)
    assert rel_err((A_dag * d_dag) @ A_dag.T, pre @ (w[:, None] * pre.T)) < RTOL_EXACT_ALGEBRA


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_filter_array_step_read_off(seed):
    """One array step of eq. 12 built by hand and orthogonalised by MWGS: every block that
    docs/method.md section 4.3 reads off, against the conventional Kalman formulas, including the
    corrected sign of the whitened innovation and the value of Ddag[0]."""
    from reference.systems import random_family, random_spd

    rng = np.random.default_rng(seed)
    n, m, q = 3, 2, 2
    S = random_family(rng, n, m, q, 1).system(np.zeros(1))
    P = random_spd(rng, n, 2.0)
    g = rng.standard_normal(n)
    z = rng.standard_normal(m)
    # conventional predictor step (eq. 2)
    B = S.R + S.H @ P @ S.H.T
    K = S.Phi @ P @ S.H.T @ np.linalg.inv(B)
    r = z - S.H @ g
    g1 = S.Phi @ g + K @ r
    P1 = S.Phi @ P @ S.Phi.T + S.Gamma @ S.Q @ S.Gamma.T - K @ B @ K.T
    # pre-array (eq. 12) with weights diag(D_Q, D_P, D_R)
    U_P, d_P = ud_factor(P)
    U_Q, d_Q = ud_factor(S.Q)
    U_R, d_R = ud_factor(S.R)
    zhat = np.linalg.solve(U_P * d_P, g)
    zbar = np.linalg.solve(U_R * d_R, z)
    pre = np.zeros((1 + n + m, q + n + m))
    pre[0, q : q + n], pre[0, q + n :] = zhat, -zbar
    pre[1 : 1 + n, :q], pre[1 : 1 + n, q : q + n] = S.Gamma @ U_Q, S.Phi @ U_P
    pre[1 + n :, q : q + n], pre[1 + n :, q + n :] = S.H @ U_P, U_R
    A, dd, _ = mwgs(pre, np.concatenate([d_Q, d_P, d_R]))
    U1, d1 = A[1 : 1 + n, 1 : 1 + n], dd[1 : 1 + n]
    U_B, d_B = A[1 + n :, 1 + n :], dd[1 + n :]
    tol = 1e3 * RTOL_EXACT_ALGEBRA
    assert rel_err((U1 * d1) @ U1.T, P1) < tol  # P[t+1]
    assert rel_err((U1 * d1) @ A[0, 1 : 1 + n], g1) < tol  # g[t+1] = U D zhat[t+1]
    assert rel_err((U_B * d_B) @ U_B.T, B) < tol  # B = U_B D_B U_B^T
    assert rel_err(A[1 : 1 + n, 1 + n :], K @ U_B) < tol  # K U_B
    b = np.linalg.solve(U_B * d_B, r)
    assert rel_err(A[0, 1 + n :], -b) < tol  # minus the whitened innovation
    expected_d0 = (
        g @ np.linalg.solve(P, g) + z @ np.linalg.solve(S.R, z) - g1 @ np.linalg.solve(P1, g1) - r @ np.linalg.solve(B, r)
    )
    assert dd[0] == pytest.approx(expected_d0, rel=1e-8, abs=1e-10)
