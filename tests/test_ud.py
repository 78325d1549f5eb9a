"""UD factorisation P = U D U^T and its derivative (aqf/ud.py; docs/method.md section 4.1)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aqf.errors import InputError, NotPositiveDefiniteError
from aqf.ud import ud_factor, ud_factor_derivative, ud_rebuild
from reference.systems import random_spd, rel_err, richardson
from tolerances import RTOL_EXACT_ALGEBRA, RTOL_FD

spd_cases = st.tuples(
    st.integers(min_value=1, max_value=8),  # n
    st.integers(min_value=0, max_value=2**32 - 1),  # seed of default_rng
    st.floats(min_value=0.0, max_value=6.0),  # log10 cond(P)
)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(spd_cases)
def test_ud_rebuilds_random_spd(case):
    n, seed, log10_cond = case
    rng = np.random.default_rng(seed)
    P = random_spd(rng, n, log10_cond) * 10.0 ** rng.uniform(-4, 4)
    U, d = ud_factor(P)
    assert np.array_equal(np.diag(U), np.ones(n)), "U must have a unit diagonal"
    assert np.all(np.tril(U, -1) == 0.0), "U must be upper triangular"
    assert np.all(d > 0)
    # backward stability of the modified Cholesky: |U D U^T - P| <= c n eps |U| D |U|^T
    assert rel_err(ud_rebuild(U, d), P) < RTOL_EXACT_ALGEBRA


def test_ud_closed_form_2x2():
    # P = [[a, b], [b, c]]: d2 = c, U12 = b / c, d1 = a - b^2 / c (Bierman 1977, eq. III.4.7)
    a, b, c = 4.0, 1.5, 2.0
    U, d = ud_factor(np.array([[a, b], [b, c]]))
    assert U[0, 1] == pytest.approx(b / c, rel=RTOL_EXACT_ALGEBRA)
    assert d == pytest.approx([a - b * b / c, c], rel=RTOL_EXACT_ALGEBRA)
    # derivative in the direction dP = [[da, db], [db, dc]], by calculus on the closed form
    da, db, dc = 0.3, -0.7, 0.2
    dU, dd = ud_factor_derivative(U, d, np.array([[da, db], [db, dc]]))
    assert dd[1] == pytest.approx(dc, rel=RTOL_EXACT_ALGEBRA)
    assert dd[0] == pytest.approx(da - 2 * b * db / c + b * b * dc / c**2, rel=RTOL_EXACT_ALGEBRA)
    assert dU[0, 1] == pytest.approx(db / c - b * dc / c**2, rel=RTOL_EXACT_ALGEBRA)
    assert dU[0, 0] == dU[1, 1] == dU[1, 0] == 0.0


@settings(max_examples=30, deadline=None, derandomize=True)
@given(spd_cases)
def test_ud_derivative_identity_and_finite_differences(case):
    n, seed, log10_cond = case
    log10_cond = min(log10_cond, 3.0)  # finite differences need a tame P
    rng = np.random.default_rng(seed)
    P = random_spd(rng, n, log10_cond)
    X = rng.standard_normal((2, n, n))
    dP = X + np.swapaxes(X, 1, 2)  # two symmetric directions (leading axis = parameters)
    U, d = ud_factor(P)
    dU, dd = ud_factor_derivative(U, d, dP)
    for i in range(2):
        assert np.all(np.tril(dU[i]) == 0.0), "dU must be strictly upper triangular"
        # exact algebra: dP = dU D U^T + U dD U^T + U D dU^T
        rebuilt = (dU[i] * d) @ U.T + (U * dd[i]) @ U.T + (U * d) @ dU[i].T
        assert rel_err(rebuilt, dP[i]) < 1e3 * RTOL_EXACT_ALGEBRA * 10.0**log10_cond

        def factors(t, i=i):
            Ut, dt = ud_factor(P + t[0] * dP[i])
            return np.concatenate([Ut.ravel(), dt])

        # Richardson step: truncation ~ (h/2)^4 |f^(5)| (grows like cond^5) vs roundoff
        # cond eps / h; |dP| ~ 3, so h = 1e-3 / sqrt(cond) keeps both below 1e-7 relative
        h = 1e-3 * 10.0 ** (-log10_cond / 2)
        fd = richardson(factors, np.zeros(1), 0, h)
        an = np.concatenate([dU[i].ravel(), dd[i]])
        assert rel_err(an, fd) < RTOL_FD * 10.0**log10_cond


def test_ud_semidefinite_allowed():
    # a rank-1 process-noise covariance Q = g g^T (q = 1 driving noise in 3 states)
    g = np.array([1.0, 2.0, 0.0])
    Q = np.outer(g, g)
    U, d = ud_factor(Q, allow_singular=True)
    assert np.all(d >= 0) and np.sum(d > 0) == 1
    assert rel_err(ud_rebuild(U, d), Q) < RTOL_EXACT_ALGEBRA
    with pytest.raises(NotPositiveDefiniteError):
        ud_factor(Q)


@pytest.mark.parametrize(
    "P",
    [np.array([[1.0, 2.0], [2.0, 1.0]]), -np.eye(3), np.diag([1.0, 0.0])],
    ids=["indefinite", "negative", "singular"],
)
def test_ud_rejects_non_pd(P):
    with pytest.raises(NotPositiveDefiniteError, match="Pi0") as exc:
        ud_factor(P, name="Pi0")
    assert isinstance(exc.value, np.linalg.LinAlgError)
    assert exc.value.field == "Pi0"


@pytest.mark.parametrize("P", [np.ones((2, 3)), np.ones(3), np.array([[1.0, np.nan], [np.nan, 1.0]]), np.diag([1.0, np.inf])])
def test_ud_rejects_bad_input(P):
    with pytest.raises(InputError, match="P") as exc:
        ud_factor(P)
    assert isinstance(exc.value, ValueError)


@pytest.mark.parametrize("diagonal,allow_singular", [
    ([0.01, 1.0, 0.0625, 4.0], False),
    ([1e-300, 3.0, 2.5e7], False),
    ([2.0, 0.0, 1.0, 1e-16], True),
    ([0.0, -1e-13, 5.0], True),
    ([1.0, 0.0, 2.0], False),
    ([1.0, -2.0, 3.0], False),
    ([1.0, -1e-3, 3.0, 0.0], True),
])
def test_ud_of_a_diagonal_matrix_is_the_loops(diagonal, allow_singular):
    """A diagonal P takes the loop-free path: the recursion's d and U bit for bit and its
    refusal, word for word (and the compiled kernel's answer)."""
    from aqf._kernels import _ud_factor
    from aqf.ud import _recursion_factors

    P = np.diag(diagonal)
    scale = max(float(np.max(np.abs(diagonal))), np.finfo(float).tiny)
    U_k, d_k = np.empty_like(P), np.empty(len(diagonal))
    try:
        U_loop, d_loop = _recursion_factors(P, scale, name="P", allow_singular=allow_singular)
    except NotPositiveDefiniteError as e:
        with pytest.raises(NotPositiveDefiniteError) as fast:
            ud_factor(P, allow_singular=allow_singular)
        assert str(fast.value) == str(e)
        assert not _ud_factor(P, U_k, d_k, allow_singular)
        return
    U, d = ud_factor(P, allow_singular=allow_singular)
    assert d.tobytes() == d_loop.tobytes() and U.tobytes() == U_loop.tobytes()
    assert _ud_factor(P, U_k, d_k, allow_singular)
    assert d_k.tobytes() == d.tobytes() and U_k.tobytes() == U.tobytes()


def test_a_signed_zero_off_the_diagonal_takes_the_recursion():
    P = np.diag([2.0, 3.0])
    P[0, 1] = P[1, 0] = -0.0
    U, d = ud_factor(P)
    assert np.signbit(U[0, 1]) and d.tolist() == [2.0, 3.0]


def test_is_symmetric_is_allclose():
    from aqf.ud import is_symmetric

    rng = np.random.default_rng(3)
    A = rng.normal(size=(4, 4))
    S = A + A.T
    near = S.copy()
    near[0, 1] += 1e-12
    for M in (S, near, A, np.eye(3)):
        assert is_symmetric(M) == np.allclose(M, M.T)
