"""The small steps of the local optimizer (aqf.optimizers) in Python floats against the numpy
expressions and LAPACK calls they replace: bit for bit where they feed the iterate and numpy
computes them itself (the box, the norm), within a stated tolerance where they stand in for
a BLAS kernel whose order of operations is the library's own (the 2 x 2 solve: the same
bits as this machine's OpenBLAS, a rounding apart elsewhere) or are only compared with
tolerances (the decrement, the Cholesky test)."""

from __future__ import annotations

import numpy as np
import pytest

from aqf import optimizers
from aqf.optimizers import _Box, _norm, _solve2, newton_decrement, positive_definite, solve
from tolerances import RTOL_DECREMENT_CLOSED_FORM, ULPS_SOLVE_2X2


def _random_systems(rng, count):
    for i in range(count):
        M = rng.standard_normal((2, 2))
        A = (M @ M.T + rng.uniform(0, 1) * np.eye(2)) if i % 2 else M  # SPD and general
        yield A * 10 ** rng.uniform(-6, 6), rng.standard_normal(2) * 10 ** rng.uniform(-12, 3)


def test_the_2x2_solve_is_lapacks_to_rounding():
    """Within the forward-error bound of LU with partial pivoting, ULPS_SOLVE_2X2 eps cond(A)
    |x|, of np.linalg.solve: both are the same LU (the pivot, the multiplier by the pivot's
    reciprocal, the right-hand side's updates fused as OpenBLAS fuses them here), so on
    this machine they agree bit for bit; a BLAS that does not fuse them is a rounding apart."""
    rng = np.random.default_rng(20261214)
    emulated = 0
    for A, b in _random_systems(rng, 20000):
        x = _solve2(A.tolist(), b.tolist())
        if x is not None:
            emulated += 1
            expected = np.linalg.solve(A, b)
            bound = ULPS_SOLVE_2X2 * np.finfo(float).eps * np.linalg.cond(A) * np.max(np.abs(expected))
            assert np.max(np.abs(np.array(x) - expected)) <= bound, (A, b)
    assert emulated == 20000


def test_the_2x2_solve_refuses_what_it_cannot_emulate_and_numpy_decides():
    assert _solve2([[1.0, 2.0], [2.0, 4.0]], [1.0, 1.0]) is None  # zero pivot: numpy raises
    with pytest.raises(np.linalg.LinAlgError):
        solve(np.array([[1.0, 2.0], [2.0, 4.0]]), np.array([1.0, 1.0]))
    assert _solve2([[1.0, 0.0], [0.0, 1.0]], [0.0, 1.0]) is None  # a zero product: numpy's signed zeros
    assert solve(np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([0.0, 1.0])) == [0.0, 1.0]
    assert _solve2([[np.nan, 0.0], [0.0, 1.0]], [1.0, 1.0]) is None
    A3, b3 = np.array([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]]), np.array([1.0, -2.0, 0.5])
    assert solve(A3, b3) == np.linalg.solve(A3, b3).tolist()


def _box_numpy(lo, hi, u, g, step):
    """The numpy expressions of damped_newton before its bookkeeping moved to floats."""
    free = ~(((u <= lo + 1e-12) & (g > 0)) | ((u >= hi - 1e-12) & (g < 0)))
    blocked = ((u <= lo + 1e-12) & (step < 0)) | ((u >= hi - 1e-12) & (step > 0))
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(step > 0, (hi - u) / step, np.where(step < 0, (lo - u) / step, np.inf))
    alpha = float(min(1.0, np.min(room)))
    short = step * max(alpha, 0.0) if alpha < 1.0 else step.copy()
    new = np.clip(u + short, lo, hi)
    return free.tolist(), blocked.tolist(), short.tolist(), new.tolist(), (new - u).tolist()


def test_the_box_in_floats_is_the_numpy_expressions_bit_for_bit():
    rng = np.random.default_rng(7)
    lo, hi = np.log([1e-6, 1e-6, 1e-8]), np.log([1.0, 10.0, 1.0])
    box = _Box(lo, hi)
    for _ in range(3000):
        u = rng.uniform(lo - 0.5, hi + 0.5)
        on = rng.random(3)
        u = np.where(on < 0.2, lo, np.where(on > 0.8, hi, u))  # on the bounds, as the optimizer's iterates are
        g, step = rng.standard_normal(3), rng.standard_normal(3) * 10 ** rng.uniform(-3, 1)
        step[rng.random(3) < 0.1] = 0.0
        ul, sl = u.tolist(), step.tolist()
        short = box.shortened(ul, sl)
        new, taken = box.stepped(ul, short)
        got = (box.free(ul, g.tolist()), box.blocked(ul, sl), short, new.tolist(), taken)
        assert got == _box_numpy(lo, hi, u, g, step)


def test_the_norm_is_numpys():
    rng = np.random.default_rng(3)
    for _ in range(2000):
        x = rng.standard_normal(int(rng.integers(1, 4))) * 10 ** rng.uniform(-10, 5)
        assert _norm(x.tolist()) == np.linalg.norm(x)


def test_the_decrement_by_cofactors_is_the_svd_one():
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(2000):
        p = int(rng.integers(1, 4))
        M = rng.standard_normal((p, p)) * 10 ** rng.uniform(-3, 3, p)
        A, g = M @ M.T, rng.standard_normal(p) * 10 ** rng.uniform(-8, 0)
        ratio = np.linalg.det(A) / np.prod(np.diag(A))
        if not ratio > optimizers._CLOSED_FORM_MIN_DET_RATIO:
            continue
        svd = 0.5 * float(g @ np.linalg.lstsq(A, g, rcond=1e-13)[0])
        worst = max(worst, abs(newton_decrement(A, g, rcond=1e-13) / svd - 1.0))
    assert worst < RTOL_DECREMENT_CLOSED_FORM


def test_a_singular_matrix_takes_the_svd():
    A, g = np.array([[1.0, 1.0], [1.0, 1.0]]), np.array([1.0, 1.0])
    assert newton_decrement(A, g, rcond=1e-13) == 0.5 * float(g @ np.linalg.lstsq(A, g, rcond=1e-13)[0])
    assert newton_decrement(np.array([[0.0]]), np.array([1.0]), rcond=1e-13) == 0.0


def test_the_cholesky_test_agrees_with_lapack_away_from_singular():
    rng = np.random.default_rng(13)
    for _ in range(3000):
        p = int(rng.integers(1, 5))
        M = rng.standard_normal((p, p))
        A = M + M.T if rng.random() < 0.5 else M @ M.T
        w = np.linalg.eigvalsh(A)
        if np.min(np.abs(w)) < 1e-8 * np.max(np.abs(w)):
            continue  # singular to working precision: either answer is right
        try:
            np.linalg.cholesky(A)
            lapack = True
        except np.linalg.LinAlgError:
            lapack = False
        assert positive_definite(A) == lapack
    assert not positive_definite(np.array([[np.nan, 0.0], [0.0, 1.0]]))
