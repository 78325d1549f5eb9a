"""Value-only filter passes of many parameter points in one compiled call (lanes).

A lane is one theta on one series: the candidates of :func:`aqf.identify`'s start search
on one subject (theta0 and the model's candidates), or the candidates of many subjects
(series of the same length and missing patterns of their own, NaN). One call of
:func:`lockstep_values` runs Algorithm 1 (no sensitivities) for every lane and reduces it
to the lane's value in the same compiled loop: the AQF J (eq. 17, with the
innovation-variance condition when R is estimated) or minus the log-likelihood per
measured sample. What it saves is everything around a pass of the one-by-one path (the
kernel call and its output arrays, W* and its assembly, the numpy reductions: about two
thirds of a value-only pass at N = 288, docs/performance.md).

For the 4dDRCM (n = 4, m = q = 1) the lanes run in blocks of :data:`aqf._vector.WIDTH`
(4), advanced together: every operation of the filter step is one vector instruction over
the block's lanes (:func:`_block_pass_411`, with the vector type of :mod:`aqf._vector`), and
so are the AQF window sums. Lane by lane it is the step of
:func:`aqf._kernels._filter_core` without sensitivities, the same IEEE operations in the
same order (no FMA contraction, no reassociation; a select where the scalar code branches),
so a lane's g, b, D_B and value are those of the lanes run one after another through
``_filter_core`` bit for bit, and a lane's value never depends on the other lanes of the
call. Per lane this costs about a third of the scalar loop (``python -m benchmarks.lanes``,
docs/performance.md). Other sizes run each lane through ``_filter_core`` (:func:`_lanes`).

The reductions run in sample order where the one-by-one path lets numpy sum (pairwise,
BLAS), so a value agrees with :meth:`aqf.objective.Objective.value_only` to rounding,
within :data:`VALUE_RTOL` (``tests/test_lockstep.py``).

Why an explicit vector type: the structure-of-arrays layout (lane index innermost, every
step a loop over the lanes) was built and measured, and numba's LLVM does not vectorise
those loops (it cannot prove the work arrays do not alias; the machine code is scalar), so
it ran no faster per lane than the loop over ``_filter_core``.

What the kernel covers is what ``ud_filter_fast`` covers (every sample fully measured or
fully missing); the caller sends any other series one by one.
"""

from __future__ import annotations

import math

import numpy as np

from . import _kernels  # imported before numba: it sets up the numba cache directory
from ._kernels import _filter_core
from numba import njit

from ._vector import WIDTH, vload, vsplat, vstore, vwhere_finite, vwhere_number, vwhere_positive

__all__ = ["lockstep_values", "VALUE_RTOL", "OBJECTIVES"]

#: A lockstep value against the one-by-one value of the same lane: the filter is equal bit
#: for bit, the final sums over ~300 samples run in another order (a few ulps each).
VALUE_RTOL = 1e-12

#: What a lane's value is: 0 the AQF J, 1 the AQF J plus the innovation-variance condition
#: 0.5 (w log mean(r^2 / B))^2, 2 minus the log-likelihood per measured sample.
OBJECTIVES = {"aqf": 0, "aqf+condition": 1, "mle": 2}

_LOG_2PI = float(np.log(2.0 * np.pi))


@njit(inline="always", nogil=True, error_model="numpy")
def _window_length(rows_k):
    """The window length s = max k_r + 1 of the rows of W*."""
    s = 0
    for r in range(rows_k.shape[0]):
        if rows_k[r] + 1 > s:
            s = rows_k[r] + 1
    return s


@njit(inline="always", nogil=True, error_model="numpy")
def _window_matrix(Phi, H, rows_j, rows_k, W):
    """W* (eq. 7) into W: row r is H[j_r] Phi^k_r; returns the window length s = max k_r + 1."""
    n = Phi.shape[0]
    nr = rows_j.shape[0]
    s = _window_length(rows_k)
    for r in range(nr):
        for c in range(n):
            if rows_k[r] == 0:
                W[r, c] = H[rows_j[r], c]
            else:
                acc = 0.0
                for e in range(n):
                    acc += W[r - 1, e] * Phi[e, c]
                W[r, c] = acc
    return s


@njit(inline="always", nogil=True, error_model="numpy")
def _innovation_sums(objective, b_all, D_B_all):
    """Over the measured innovations, in sample order: their number, the sum of
    log 2 pi + log D_B + D_B b^2 (computed for the likelihood only, else 0) and of D_B b^2."""
    N, m = b_all.shape
    n_obs = 0
    ll = 0.0
    ratio = 0.0
    for t in range(N):
        for j in range(m):
            bb = b_all[t, j]
            if math.isfinite(bb):
                D = D_B_all[t, j]
                n_obs += 1
                if objective == 2:
                    ll += _LOG_2PI + math.log(D) + D * bb * bb
                ratio += D * (bb * bb)
    return n_obs, ll, ratio


@njit(inline="always", nogil=True, error_model="numpy")
def _window_sums(z, g, W, rows_j, rows_k, burn_in, s):
    """The AQF window residuals of aqf._kernels._window_residuals, in the same order,
    eps[t, r] = z[t + k_r, j_r] - sum_c g[t, c] W[r, c]: the sum of the finite eps^2 (t then
    r) and their number."""
    N = z.shape[0]
    n = g.shape[1]
    ss = 0.0
    present = 0
    for t in range(burn_in, N - s + 1):
        for r in range(rows_j.shape[0]):
            acc = 0.0
            for c in range(n):
                acc += g[t, c] * W[r, c]
            e = z[t + rows_k[r], rows_j[r]] - acc
            if math.isfinite(e):
                present += 1
                ss += e * e
    return ss, present


@njit(inline="always", nogil=True, error_model="numpy")
def _objective_value(objective, n_obs, ll, ratio, ss, present, nr, weight):
    """The value of ``objective`` (:data:`OBJECTIVES`) from the sums: minus the
    log-likelihood per measured sample, or J = ss / (2 N'), N' = present / nr (eq. 17), plus
    for objective 1 the condition 0.5 (w log(ratio / n_obs))^2. NaN with no innovation or no
    window component."""
    if n_obs == 0:
        return np.nan
    if objective == 2:
        return 0.5 * ll / n_obs
    if present == 0:
        return np.nan
    v = ss / (2.0 * (present / nr))
    if objective == 1:
        cval = weight * math.log(ratio / n_obs)
        v += 0.5 * cval * cval
    return v


@njit(inline="always", nogil=True, error_model="numpy")
def _lane_value(objective, z, g, b_all, D_B_all, Phi, H, rows_j, rows_k, burn_in, weight, W):
    """W* (eq. 7) of one lane into W, and the lane's value of ``objective`` (:data:`OBJECTIVES`)."""
    s = _window_matrix(Phi, H, rows_j, rows_k, W)
    n_obs, ll, ratio = _innovation_sums(objective, b_all, D_B_all)
    ss, present = 0.0, 0
    if objective != 2 and n_obs > 0:
        ss, present = _window_sums(z, g, W, rows_j, rows_k, burn_in, s)
    return _objective_value(objective, n_obs, ll, ratio, ss, present, rows_j.shape[0], weight)


@njit(inline="always", nogil=True, error_model="numpy")
def _lanes(n, m, q, objective, Phi, Gamma, H, Q, R, x0bar, Pi0, z, rows_j, rows_k, burn_in, weight, W, out):
    """For every lane l: one value-only pass of aqf._kernels._filter_core (the very code of
    ud_filter_fast, so g, b, D_B are the same bits) and its value, in one compiled loop.
    The sizes are arguments so that the 4dDRCM wrapper gets the constant-size copy."""
    L, N = z.shape[0], z.shape[1]
    g = np.empty((N + 1, n))
    U_P = np.empty((N + 1, n, n))
    D_P = np.empty((N + 1, n))
    b = np.empty((N, m))
    D_B = np.empty((N, m))
    U_B = np.empty((N, m, m))
    none3 = np.empty((0, n, n))
    dg = np.empty((0, N + 1, n))
    db = np.empty((0, N, m))
    for l in range(L):
        status = _filter_core(
            n, m, q, 0,
            Phi[l], Gamma[l], H[l], Q[l], R[l], x0bar[l], Pi0[l],
            none3, np.empty((0, n, q)), np.empty((0, m, n)), np.empty((0, q, q)), np.empty((0, m, m)),
            np.empty((0, n)), none3,
            z[l], g, U_P, D_P, b, D_B, U_B, dg, db, db,
        )  # fmt: skip
        if status != 0:
            out[l] = np.nan
            continue
        out[l] = _lane_value(objective, z[l], g, b, D_B, Phi[l], H[l], rows_j, rows_k, burn_in, weight, W[l])


@njit(cache=True, nogil=True, error_model="numpy")
def _lanes_any(objective, Phi, Gamma, H, Q, R, x0bar, Pi0, z, rows_j, rows_k, burn_in, weight, W, out):
    """Any sizes."""
    _lanes(Phi.shape[1], H.shape[1], Gamma.shape[2], objective, Phi, Gamma, H, Q, R, x0bar, Pi0, z,
           rows_j, rows_k, burn_in, weight, W, out)  # fmt: skip


# The 4dDRCM lanes in vectors of WIDTH lanes (aqf._vector): slots of the block's arrays, one
# slot = WIDTH doubles, one per lane. The state and the step's work arrays:
_U, _D, _ZHAT, _PRE, _WD, _A, _DK, _WBT, _WORK_SLOTS = 0, 16, 20, 24, 60, 66, 102, 108, 144
# and what no step changes: Phi, Gamma U_Q, H, D_Q, D_R, U_R D_R, U_R
_PHI, _GUQ, _H, _DQ, _DR, _URD, _UR, _CONST_SLOTS = 0, 16, 20, 24, 25, 26, 27, 28


@njit(inline="always", nogil=True, error_model="numpy")
def _setup_lane_411(Phi, Gamma, H, Q, R, x0bar, Pi0, z, consts, work, i):
    """Lane i of a block: the UD factors, constant blocks and initial estimate of
    aqf._kernels._filter_core (the same helpers) into the slots; the kernel status."""
    U = np.empty((4, 4))
    d = np.empty(4)
    U_Q = np.empty((1, 1))
    d_Q = np.empty(1)
    U_R = np.empty((1, 1))
    d_R = np.empty(1)
    status = _kernels._factor_inputs(Pi0, Q, R, z, U, d, U_Q, d_Q, U_R, d_R)
    if status != _kernels._OK:
        return status
    GUQ = np.empty((4, 1))
    URD = np.empty((1, 1))
    _kernels._constant_blocks(4, 1, 1, Gamma, U_Q, U_R, d_R, GUQ, URD)
    zhat = np.empty(4)
    _kernels._initial_estimate(4, x0bar, U, d, zhat)
    for r in range(4):
        for c in range(4):
            consts[_PHI + 4 * r + c, i] = Phi[r, c]
            work[_U + 4 * r + c, i] = U[r, c]
        consts[_GUQ + r, i] = GUQ[r, 0]
        consts[_H + r, i] = H[0, r]
        work[_D + r, i] = d[r]
        work[_ZHAT + r, i] = zhat[r]
    consts[_DQ, i] = d_Q[0]
    consts[_DR, i] = d_R[0]
    consts[_URD, i] = URD[0, 0]
    consts[_UR, i] = U_R[0, 0]
    return status


@njit(inline="always", nogil=True, error_model="numpy")
def _idle_lane_411(consts, work, i):
    """Lane i of a block with no lane of the call in it: a harmless system (its results are
    not read)."""
    for r in range(4):
        for c in range(4):
            consts[_PHI + 4 * r + c, i] = 1.0 if r == c else 0.0
            work[_U + 4 * r + c, i] = 1.0 if r == c else 0.0
        consts[_GUQ + r, i] = 0.0
        consts[_H + r, i] = 1.0 if r == 0 else 0.0
        work[_D + r, i] = 1.0
        work[_ZHAT + r, i] = 0.0
    for k in (_DQ, _DR, _URD, _UR):
        consts[k, i] = 1.0


@njit(inline="always", nogil=True, error_model="numpy")
def _block_pass_411(consts, zT, g, b, D_B, work):
    """WIDTH value-only passes of the 4dDRCM (n = 4, m = q = 1) advanced together.

    Lane by lane this is the step of aqf._kernels._filter_core without sensitivities, the
    same IEEE operations in the same order, each a vector instruction over the lanes
    (aqf._vector): the pre-array (eq. 12), MWGS of its rows last to first, and the read-off
    of the innovation b, its D_B and the next U, D, zhat. Where a lane's branch differs
    (a missing sample, a row with D_dag <= 0) a select keeps what the scalar code keeps.
    In: the slots of ``consts``, the state in ``work``, zT (N, WIDTH) the series. Out:
    g (N + 1, 4, WIDTH) = U D zhat, b and D_B (N, WIDTH), NaN at a missing sample.
    """
    N = zT.shape[0]
    zero = vsplat(0.0)
    one = vsplat(1.0)
    nan = vsplat(np.nan)
    for t in range(N + 1):
        for r in range(4):
            acc = zero
            for c in range(4):
                acc = acc + vload(work, _U + 4 * r + c) * vload(work, _D + c) * vload(work, _ZHAT + c)
            vstore(g, 4 * t + r, acc)
        if t == N:
            break
        zt = vload(zT, t)
        # -- pre-array (eq. 12): rows zhat | Phi U (with Gamma U_Q) | H U (with U_R) ----
        for k in range(36):
            vstore(work, _PRE + k, zero)
        vstore(work, _WD, vload(consts, _DQ))
        for c in range(4):
            vstore(work, _WD + 1 + c, vload(work, _D + c))
            vstore(work, _PRE + 1 + c, vload(work, _ZHAT + c))
        vstore(work, _WD + 5, vload(consts, _DR))
        for r in range(4):
            vstore(work, _PRE + 6 * (1 + r), vload(consts, _GUQ + r))
            for c in range(4):
                acc = zero
                for e in range(c + 1):
                    acc = acc + vload(consts, _PHI + 4 * r + e) * vload(work, _U + 4 * e + c)
                vstore(work, _PRE + 6 * (1 + r) + 1 + c, acc)
        zbar = zt / vload(consts, _URD)
        vstore(work, _PRE + 5, vwhere_number(zt, -zbar, zero))
        for c in range(4):
            acc = zero
            for e in range(c + 1):
                acc = acc + vload(consts, _H + e) * vload(work, _U + 4 * e + c)
            vstore(work, _PRE + 31 + c, vwhere_number(zt, acc, zero))
        vstore(work, _PRE + 35, vwhere_number(zt, vload(consts, _UR), zero))
        # -- MWGS of the rows, last to first --------------------------------------------
        for r in range(6):
            for c in range(6):
                vstore(work, _A + 6 * r + c, one if r == c else zero)
        for j in range(5, -1, -1):
            for c in range(6):
                vstore(work, _WBT + 6 * j + c, vload(work, _WD + c) * vload(work, _PRE + 6 * j + c))
            acc = zero
            for c in range(6):
                acc = acc + vload(work, _PRE + 6 * j + c) * vload(work, _WBT + 6 * j + c)
            vstore(work, _DK + j, acc)
            if j == 0:
                break
            for i2 in range(j):
                s = zero
                for c in range(6):
                    s = s + vload(work, _PRE + 6 * i2 + c) * vload(work, _WBT + 6 * j + c)
                coef = s / acc
                vstore(work, _A + 6 * i2 + j, vwhere_positive(acc, coef, vload(work, _A + 6 * i2 + j)))
                for c in range(6):
                    old = vload(work, _PRE + 6 * i2 + c)
                    vstore(work, _PRE + 6 * i2 + c, vwhere_positive(acc, old - coef * vload(work, _PRE + 6 * j + c), old))
        # -- read off ----------------------------------------------------------------
        vstore(b, t, vwhere_number(zt, -vload(work, _A + 5), nan))
        vstore(D_B, t, vwhere_number(zt, vload(work, _DK + 5), nan))
        for r in range(4):
            vstore(work, _ZHAT + r, vload(work, _A + 1 + r))
            vstore(work, _D + r, vload(work, _DK + 1 + r))
            for c in range(4):
                vstore(work, _U + 4 * r + c, vload(work, _A + 6 * (1 + r) + 1 + c))


@njit(inline="always", nogil=True, error_model="numpy")
def _block_window_sums(zT, g, W_slots, rows_k, burn_in, s, sums):
    """:func:`_window_sums` of every lane of a block (m = 1, n = 4), the same operations in
    the same order lane by lane: slot 0 of ``sums`` the sum of the finite eps^2, slot 1 their
    number. W_slots: slot 4 r + c holds W*[r, c] of each lane."""
    N = zT.shape[0]
    zero = vsplat(0.0)
    one = vsplat(1.0)
    ss = zero
    present = zero
    for t in range(burn_in, N - s + 1):
        for r in range(rows_k.shape[0]):
            acc = zero
            for c in range(4):
                acc = acc + vload(g, 4 * t + c) * vload(W_slots, 4 * r + c)
            e = vload(zT, t + rows_k[r]) - acc
            ss = vwhere_finite(e, ss + e * e, ss)
            present = vwhere_finite(e, present + one, present)
    vstore(sums, 0, ss)
    vstore(sums, 1, present)


@njit(cache=True, nogil=True, error_model="numpy")
def _lanes_411(objective, Phi, Gamma, H, Q, R, x0bar, Pi0, z, rows_j, rows_k, burn_in, weight, W, out):
    """n = 4, m = 1, q = 1 (the 4dDRCM): the lanes in blocks of WIDTH, each block one
    vectorised filter pass (:func:`_block_pass_411`) and vectorised window sums, then each
    lane's value from its sums (the reductions of :func:`_lane_value`, the same order)."""
    L, N = z.shape[0], z.shape[1]
    nr = rows_k.shape[0]
    s = _window_length(rows_k)
    consts = np.empty((_CONST_SLOTS, WIDTH))
    work = np.empty((_WORK_SLOTS, WIDTH))
    zT = np.empty((N, WIDTH))
    g = np.empty((N + 1, 4, WIDTH))
    b = np.empty((N, WIDTH))
    D_B = np.empty((N, WIDTH))
    W_slots = np.zeros((4 * nr, WIDTH))
    sums = np.zeros((2, WIDTH))
    ok = np.empty(WIDTH, dtype=np.bool_)
    for first in range(0, L, WIDTH):
        for i in range(WIDTH):
            l = first + i
            ok[i] = l < L and _setup_lane_411(Phi[l], Gamma[l], H[l], Q[l], R[l], x0bar[l], Pi0[l], z[l], consts,
                                              work, i) == _kernels._OK  # fmt: skip
            if not ok[i]:
                _idle_lane_411(consts, work, i)
            for t in range(N):
                zT[t, i] = z[l, t, 0] if ok[i] else np.nan
            if ok[i]:
                _window_matrix(Phi[l], H[l], rows_j, rows_k, W[l])
            for r in range(nr):
                for c in range(4):
                    W_slots[4 * r + c, i] = W[l, r, c] if ok[i] else 0.0
        _block_pass_411(consts, zT, g, b, D_B, work)
        if objective != 2:
            _block_window_sums(zT, g, W_slots, rows_k, burn_in, s, sums)
        for i in range(min(WIDTH, L - first)):
            l = first + i
            if ok[i]:
                n_obs, ll, ratio = _innovation_sums(objective, b[:, i : i + 1], D_B[:, i : i + 1])
                out[l] = _objective_value(objective, n_obs, ll, ratio, sums[0, i], int(sums[1, i]), nr, weight)
            else:
                out[l] = np.nan


def _stack(arrays: list[np.ndarray]) -> np.ndarray:
    return np.ascontiguousarray(np.stack(arrays), dtype=np.float64)


def lockstep_values(systems, z_lanes: np.ndarray, rows, *, objective: str, burn_in: int = 0, weight: float = 1.0):
    """The value-only objective of every lane in one compiled call.

    Parameters
    ----------
    systems : list of L :class:`aqf.lqg.LqgSystem` of the same sizes (one per lane).
    z_lanes : (L, N, m) the series of each lane, NaN where missing; every sample fully
        measured or fully missing (:func:`aqf._kernels.kernel_covers`).
    rows : the (j, k) rows of W* (``ObservabilityStructure.rows``).
    objective : a key of :data:`OBJECTIVES`.
    burn_in : AQF windows left out at the start.
    weight : the weight of the innovation-variance condition.

    Returns
    -------
    values : (L,) the objective per lane; NaN where the lane failed (a UD factorisation,
        a non-finite sample, no window): the caller decides what a failed lane means.
    W : (L, n, n) W* (eq. 7) of each lane, the matrix its AQF window residuals used.
    """
    S0 = systems[0]
    n, m, q = S0.n, S0.m, S0.q
    L = len(systems)
    mats = [_stack([getattr(S, name) for S in systems]) for name in ("Phi", "Gamma", "H", "Q", "R", "x0bar", "Pi0")]
    rows_j, rows_k, _ = _kernels._rows_arrays(rows)
    W = np.empty((L, len(rows), n))
    values = np.empty(L)
    kernel = _lanes_411 if (n, m, q) == (4, 1, 1) else _lanes_any
    kernel(OBJECTIVES[objective], *mats, np.ascontiguousarray(z_lanes, dtype=np.float64), rows_j, rows_k,
           int(burn_in), float(weight), W, values)  # fmt: skip
    return values, W
