"""Observability indices, W* and the standard observable form (aqf/observability.py; docs/method.md section 3).

Closed forms for the 4dDRCM (docs/method.md sections 3.2-3.3, re-derived there):
    det W = -4 s (1 - c)(1 - d)(1 - 2 d c + d^2)
    Phi* = companion, last row [-a4, -a3, -a2, -a1] = [-d, 1 + d(2c+1), -(d+1)(2c+1), d+1+2c]
    Gamma* = sigma sqrt(1 - d^2) [1, d, d^2, d^3]^T,  H* = [1, 0, 0, 0]
with c = cos(omega tau), s = sin(omega tau), d = exp(-lambda tau).

Accuracy expectations: W is badly conditioned (cond(W) ~ 1e6 at the true theta, ~1e8 at
theta0 = (1e-4, 1e-4)), so anything computed from the float64 W (its determinant, the
solves in W Phi W^-1) carries relative errors up to ~cond(W) * eps. Tests that go through
the float W scale their tolerance by cond(W) * eps; the closed forms themselves are
verified against a 50-digit mpmath W where no such loss exists.
"""

from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mpmath import mp, mpf

import aqf
from aqf.lqg import LqgSystem
from aqf.observability import (
    check_observable,
    observability_indices,
    observability_matrix,
    observability_matrix_derivative,
    observability_structure,
    standard_observable_form,
)
from reference.systems import random_family, rel_err, richardson
from tolerances import MP_DPS, RTOL_EXACT_ALGEBRA, RTOL_FD, RTOL_MP_SELF

EPS = np.finfo(float).eps
THETAS = [(1e-4, 1e-4), (1e-3, 0.1), (0.01, 0.3), (0.1, 1.0), (1.0, 2.0)]
MODEL = aqf.Drcm4(u_star=36.0).prior_for("aqf", np.zeros(8))


def _csd(model, lam):
    w = 2 * math.pi / model.period
    return math.cos(w * model.tau), math.sin(w * model.tau), math.exp(-lam * model.tau)


def _det_closed(c, s, d):
    return -4 * s * (1 - c) * (1 - d) * (1 - 2 * d * c + d * d)


def _companion_row(c, d):
    return np.array([-d, 1 + d * (2 * c + 1), -(d + 1) * (2 * c + 1), d + 1 + 2 * c])


@pytest.mark.parametrize("theta", THETAS)
def test_drcm4_indices_are_4(theta):
    S = MODEL.system(np.array(theta))
    assert observability_indices(S.Phi, S.H) == (4,)
    assert MODEL.observability_indices == (4,)


@pytest.mark.parametrize("theta", THETAS)
def test_det_w_closed_form_in_extended_precision(theta):
    """The closed form itself, against the determinant of the exact W in 50 digits."""
    mp.dps = MP_DPS
    lam = mpf(theta[0])
    w = 2 * mp.pi / mpf(MODEL.period)
    c, s, d = mp.cos(w * MODEL.tau), mp.sin(w * MODEL.tau), mp.exp(-lam * MODEL.tau)
    Phi = mpmath.matrix([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, d, 0], [0, 0, 0, 1]])
    rows = [mpmath.matrix([[1, 1, 1, 1]])]
    for _ in range(3):
        rows.append(rows[-1] * Phi)
    W = mpmath.matrix([[rows[i][0, j] for j in range(4)] for i in range(4)])
    closed = -4 * s * (1 - c) * (1 - d) * (1 - 2 * d * c + d * d)
    assert abs(mp.det(W) - closed) / abs(closed) < RTOL_MP_SELF


@pytest.mark.parametrize("theta", THETAS)
def test_det_w_float_vs_closed_form(theta):
    S = MODEL.system(np.array(theta))
    W = observability_matrix(S.Phi, S.H, observability_structure((4,)))
    det = np.linalg.det(W)
    closed = _det_closed(*_csd(MODEL, theta[0]))
    err = abs(det - closed) / abs(closed)
    cond = np.linalg.cond(W)
    # The float64 W already differs from the exact W by rounding; its exact determinant
    # (computed in mpmath) differs from the closed form by 8e-11 at theta0, and LU adds
    # ~cond(W) eps. 1e-10 is reached where cond(W) < 1e6 (theta >= the true theta).
    if cond < 1e6:
        assert err < 1e-10
    assert err < 10 * cond * EPS
    assert closed < 0 and det < 0
    # aqf's W itself is accurate to 1e-10 in this sense at every theta tested (cond up to
    # 1e8): the exact determinant of the float64 W, in 50 digits, vs the 50-digit closed
    # form (measured 8.1e-11 at theta0, 1.3e-12 at the true theta)
    mp.dps = MP_DPS
    lam = mpf(theta[0])
    w = 2 * mp.pi / mpf(MODEL.period)
    c, s, d = mp.cos(w * MODEL.tau), mp.sin(w * MODEL.tau), mp.exp(-lam * MODEL.tau)
    closed_mp = -4 * s * (1 - c) * (1 - d) * (1 - 2 * d * c + d * d)
    assert abs(mp.det(mpmath.matrix(W.tolist())) - closed_mp) / abs(closed_mp) < 1e-10


@pytest.mark.parametrize("theta", THETAS)
def test_dsom_closed_forms(theta):
    S = MODEL.system(np.array(theta))
    f = standard_observable_form(S)
    c, s, d = _csd(MODEL, theta[0])
    cond = np.linalg.cond(f.W)
    tol = 10 * cond * EPS  # Phi* = W Phi W^-1 is a solve with W
    assert f.structure.indices == (4,) and f.structure.s == 4
    assert rel_err(f.Phi[3], _companion_row(c, d)) < tol
    assert rel_err(f.Phi[:3], np.eye(4)[1:]) < tol  # shift rows of the companion matrix
    root = math.sqrt(-math.expm1(-2 * theta[0] * MODEL.tau))
    gamma = theta[1] * root * np.array([1.0, d, d * d, d**3])
    assert rel_err(f.Gamma[:, 0], gamma) < RTOL_EXACT_ALGEBRA  # W Gamma: no solve
    assert rel_err(f.H, np.array([[1.0, 0, 0, 0]])) < tol
    assert f.H[0, 0] == pytest.approx(1.0, abs=tol)


@pytest.mark.parametrize("theta", THETAS)
def test_dsom_derivative_closed_forms(theta):
    """dd/dlambda = -tau d, then the chain rule on the closed forms (docs/method.md section 3.5)."""
    S = MODEL.system(np.array(theta))
    f = standard_observable_form(S)
    c, s, d = _csd(MODEL, theta[0])
    tau, sig = MODEL.tau, theta[1]
    dd = -tau * d
    root = math.sqrt(-math.expm1(-2 * theta[0] * tau))
    droot = tau * d * d / root
    cond = np.linalg.cond(f.W)
    tol = 10 * cond * EPS
    # dPhi* = (dW Phi + W dPhi - Phi* dW) W^-1 multiplies the ~cond eps error of Phi* by
    # |dW| |W^-1| once more: measured relative error 4e-10 at the true theta (cond 9e5),
    # 2e-6 at theta0 (cond 1e8), 3e-2 at lambda = 1e-6 (cond 1e10), i.e. ~cond^2 eps / 1e6.
    # The AQF never uses dPhi* (it maps g with W and dW), which is why this does not matter.
    tol_dphi = tol * max(1.0, cond * 1e-6)
    row_l = dd * np.array([-1.0, 2 * c + 1, -(2 * c + 1), 1.0])
    assert rel_err(f.dPhi[0, 3], row_l) < tol_dphi
    assert np.max(np.abs(f.dPhi[1])) < tol  # Phi* does not depend on sigma
    assert np.max(np.abs(f.dPhi[0, :3])) < tol_dphi * np.max(np.abs(row_l))
    powers = np.array([1.0, d, d * d, d**3])
    dpowers = dd * np.array([0.0, 1.0, 2 * d, 3 * d * d])
    assert rel_err(f.dGamma[0, :, 0], sig * (droot * powers + root * dpowers)) < 1e2 * RTOL_EXACT_ALGEBRA
    assert rel_err(f.dGamma[1, :, 0], root * powers) < RTOL_EXACT_ALGEBRA
    assert np.max(np.abs(f.dH)) < tol


@pytest.mark.parametrize("theta", THETAS)
def test_dw_and_dsom_derivatives_vs_finite_differences(theta):
    theta = np.array(theta)
    S = MODEL.system(theta)
    f = standard_observable_form(S)
    structure = observability_structure((4,))
    dW = observability_matrix_derivative(S.Phi, S.H, S.dPhi, S.dH, structure)
    assert rel_err(dW, f.dW) == 0.0
    for i in range(2):
        h = 1e-3 * theta[i]
        fd = richardson(lambda th: observability_matrix(MODEL.system(th).Phi, S.H, structure), theta, i, h)
        assert rel_err(dW[i], fd, floor=1e-300) < RTOL_FD or np.max(np.abs(dW[i] - fd)) < 1e-12
        fd_g = richardson(lambda th: standard_observable_form(MODEL.system(th)).Gamma, theta, i, h)
        assert rel_err(f.dGamma[i], fd_g) < RTOL_FD
    # Phi*: the float Phi* carries ~cond(W) eps absolute noise; the difference quotient
    # divides it by h, so use it only where that is below 1e-6 of the derivative
    cond = np.linalg.cond(f.W)
    h = 1e-2 * theta[0]
    if cond * EPS / h < 1e-7:
        fd_p = richardson(lambda th: standard_observable_form(MODEL.system(th)).Phi, theta, 0, h)
        assert rel_err(f.dPhi[0], fd_p) < RTOL_FD


def _drcm4_like(d, *, tau=5.0, period=1440.0):
    """4dDRCM matrices with an arbitrary decay d (d = 1 is lambda = 0)."""
    w = 2 * math.pi / period
    c, s = math.cos(w * tau), math.sin(w * tau)
    Phi = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, d, 0], [0, 0, 0, 1.0]])
    z2, z3 = np.zeros((1, 4, 4)), np.zeros((1, 4, 1))
    return LqgSystem(
        Phi, np.array([[0.0], [0.0], [0.1], [0.0]]), np.ones((1, 4)), np.eye(1), np.eye(1) * 0.01,
        np.zeros(4), np.eye(4), z2, z3, np.zeros((1, 1, 4)), np.zeros((1, 1, 1)), np.zeros((1, 1, 1)),
        np.zeros((1, 4)), z2,
    )  # fmt: skip


def test_lambda_zero_is_unobservable():
    S = _drcm4_like(1.0)  # d = exp(-0 * tau) = 1: x3 and x4 are both constants
    with pytest.raises(aqf.UnobservableError, match=r"not completely observable.*rank W = 3") as exc:
        standard_observable_form(S)
    assert isinstance(exc.value, ValueError)
    # with the known indices the singular W is detected by its condition number
    with pytest.raises(aqf.UnobservableError, match=r"singular.*lambda = 0"):
        standard_observable_form(S, indices=(4,))


def test_half_period_sampling_is_unobservable():
    # tau = period / 2: the rotation is -I, x1 and x2 are indistinguishable
    S = _drcm4_like(0.9, tau=720.0)
    with pytest.raises(aqf.UnobservableError, match="rank W"):
        standard_observable_form(S)
    with pytest.raises(aqf.UnobservableError, match=r"period") as exc:
        aqf.Drcm4(tau=720.0, period=1440.0)
    assert exc.value.field == "period"
    with pytest.raises(aqf.UnobservableError, match=r"period"):
        aqf.Drcm4(tau=1440.0, period=1440.0)


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_general_multi_output_system(seed):
    """m >= 2, random observable system: sum p_j = n, W* nonsingular, block companion form."""
    rng = np.random.default_rng(seed)
    n, m = 5, 2
    S = random_family(rng, n, m, 2, 1).system(np.zeros(1))
    idx = observability_indices(S.Phi, S.H)
    assert len(idx) == m and sum(idx) == n
    f = standard_observable_form(S)
    assert np.linalg.matrix_rank(f.W) == n
    _check_block_companion(f)


def test_multi_output_unequal_chains():
    """Block-diagonal Phi with each output seeing one block: indices (2, 3)."""
    rng = np.random.default_rng(5)
    A1, A2 = rng.standard_normal((2, 2)), rng.standard_normal((3, 3))
    Phi = np.zeros((5, 5))
    Phi[:2, :2], Phi[2:, 2:] = A1, A2
    H = np.zeros((2, 5))
    H[0, :2], H[1, 2:] = rng.standard_normal(2), rng.standard_normal(3)
    assert observability_indices(Phi, H) == (2, 3)
    p = 1
    S = LqgSystem(
        Phi, np.ones((5, 1)), H, np.eye(1), np.eye(2), np.zeros(5), np.eye(5),
        np.zeros((p, 5, 5)), np.zeros((p, 5, 1)), np.zeros((p, 2, 5)), np.zeros((p, 1, 1)),
        np.zeros((p, 2, 2)), np.zeros((p, 5)), np.zeros((p, 5, 5)),
    )  # fmt: skip
    f = standard_observable_form(S)
    assert f.structure.rows == ((0, 0), (0, 1), (1, 0), (1, 1), (1, 2)) and f.structure.s == 3
    _check_block_companion(f)


def _check_block_companion(f):
    """Row (j, k) with k < p_j - 1 of Phi* is e_(r+1); H* row j is e_(start of chain j)."""
    n = f.W.shape[0]
    tol = 10 * np.linalg.cond(f.W) * EPS
    I = np.eye(n)
    starts = {}
    for r, (j, k) in enumerate(f.structure.rows):
        starts.setdefault(j, r)
        if k < f.structure.indices[j] - 1:
            assert rel_err(f.Phi[r], I[r + 1], floor=1.0) < tol
    for j, r in starts.items():
        assert rel_err(f.H[j], I[r], floor=1.0) < tol


def test_clustered_eigenvalues_are_observable_without_forming_w():
    """K = 3 harmonics at tau = 5 min, lambda = 1e-4: cond(W*) = 3.4e14, beyond what the
    singular values of W* resolve, yet every staircase step keeps a part of ~lambda tau;
    at lambda = 0 (x3 and x4 both constant) the step is at rounding level and refused."""
    model = aqf.Drcm(harmonics=3, prior="diffuse").prior_for("aqf", np.zeros((300, 1)))
    S = model.system(np.array([1e-4, 1e-4]))
    structure = observability_structure((S.n,))
    assert np.linalg.cond(observability_matrix(S.Phi, S.H, structure)) > 1e14
    check_observable(S.Phi, S.H, structure)
    Phi = S.Phi.copy()
    Phi[2, 2] = 1.0
    with pytest.raises(aqf.UnobservableError, match="not observable") as exc:
        check_observable(Phi, S.H, structure)
    assert exc.value.field == "theta"
    S4 = _drcm4_like(1.0)
    with pytest.raises(aqf.UnobservableError):
        check_observable(S4.Phi, S4.H, observability_structure((4,)))


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    indices=st.lists(st.integers(1, 3), min_size=1, max_size=3),
    dependent=st.booleans(),
)
def test_compiled_staircase_equals_the_numpy_reference(seed, indices, dependent):
    """aqf._kernels.staircase finds the same first dependent row as staircase_reference (or
    none), with the same relative part to rounding; a dependent row is made by putting an
    output's chain into an invariant subspace of Phi smaller than its index."""
    from aqf import _kernels
    from aqf.observability import _RANK_RTOL, staircase_reference

    rng = np.random.default_rng(seed)
    structure = observability_structure(tuple(indices))
    n, m = sum(indices), len(indices)
    Phi = rng.normal(size=(n, n))
    H = rng.normal(size=(m, n))
    if dependent:
        j = int(rng.integers(m))
        e = np.zeros(n)
        e[int(rng.integers(n))] = 1.0
        Phi[e.astype(bool), :] = 0.0  # h_j = e^T picks a zero row of Phi: h_j Phi = 0
        H[j] = e
    ref = staircase_reference(Phi, H, structure)
    fast = _kernels.staircase(Phi, H, structure.rows, _RANK_RTOL)
    assert fast[0] == ref[0]
    assert fast[1] == pytest.approx(ref[1], abs=_RANK_RTOL)  # a dependent row's part is at rounding level
