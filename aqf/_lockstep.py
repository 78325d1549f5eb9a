"""Filter passes of many parameter points in one compiled call (lanes): value-only passes
(:func:`lockstep_values`) and full passes with their sensitivities (:func:`lockstep_full`).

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

Full passes (:func:`lockstep_full`, for :meth:`aqf.objective.Objective.evaluate` and
:func:`aqf.objective.evaluate_many`): the 4dDRCM sizes with p = 2 or 3 (R estimated). One
call runs, per lane, Algorithm 2 with its sensitivities, the staircase test of W*'s rows
(:func:`aqf.observability.check_observable`), W* and dW*/dtheta, the window residuals eps and
deps (eq. 15, 21), the residual vector f and df/dtheta, J and its gradient (eq. 17, 20), with
R estimated the innovation-variance condition and its row of f, or for the MLE minus the
log-likelihood per sample, its gradient and the expected information, and the standardized
innovations: all that the one-by-one path assembles in Python around the filter kernel.
The filter runs in vector blocks of four lanes (:func:`_block_full_pass_411`: the step of
``_filter_core`` with p sensitivities, the same IEEE operations in the same order lane by
lane, a select where the scalar code branches); a block of one lane (a call of one lane,
the last lane of 4 k + 1) runs ``_filter_core`` itself, whose bits are the vector lane's.
So a lane's results are the same alone and in any batch (``tests/test_full_lanes.py``).
eps, deps, f, df/dtheta and the innovations are those of the one-by-one path bit for bit,
J and its gradient those of the public one-call pass (the sums of
:func:`aqf._kernels._aqf_sums`), the rest (the likelihood, the information, the condition)
summed in sample order where the one-by-one path lets numpy or BLAS sum.

CPU per full pass at N = 288 (``python -m benchmarks.lanes --lanes --full-lanes 1 4 16``,
``time.thread_time``, medians of 25 interleaved repetitions, load average 9-10 on the two
cores): the AQF 300 us one by one, 241 us alone (one lane), 125 / 140 us per lane in calls
of 4 / 16 lanes; the MLE 315, 225, 101 / 117 us. Inside ``identify`` fits, where every
theta is new, a pass alone costs the same as one by one (~285 us): the scalar filter with
its sensitivities is most of it; the lanes pay off when a driver batches many subjects'
passes through :func:`aqf.objective.evaluate_many` (docs/performance.md).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import _kernels  # imported before numba: it sets up the numba cache directory
from ._kernels import _filter_core
from numba import njit

from ._vector import WIDTH, vload, vsplat, vstore, vwhere_finite, vwhere_number, vwhere_positive

__all__ = ["lockstep_values", "lockstep_full", "FullLanes", "VALUE_RTOL", "OBJECTIVES"]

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
    """Over the measured innovations, in sample order: their number, for the likelihood
    (objective 2) the sum of log 2 pi + log D_B + D_B b^2 (aqf._kernels._likelihood_sums,
    else 0) and of D_B b^2."""
    N, m = b_all.shape
    ll = 0.0
    if objective == 2:
        n_obs, half = _kernels._likelihood_sums(b_all, D_B_all, np.empty((0, N, m)), np.empty((0, N, m)), np.empty(0))
        ll = -2.0 * half
    n_obs = 0
    ratio = 0.0
    for t in range(N):
        for j in range(m):
            bb = b_all[t, j]
            if math.isfinite(bb):
                n_obs += 1
                ratio += D_B_all[t, j] * (bb * bb)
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
def _lane_factors_411(Pi0, Q, R, z):
    """The UD factors of Pi0, Q, R of one lane (aqf._kernels._factor_inputs) and the status."""
    U = np.empty((4, 4))
    d = np.empty(4)
    U_Q = np.empty((1, 1))
    d_Q = np.empty(1)
    U_R = np.empty((1, 1))
    d_R = np.empty(1)
    status = _kernels._factor_inputs(Pi0, Q, R, z, U, d, U_Q, d_Q, U_R, d_R)
    return status, U, d, U_Q, d_Q, U_R, d_R


@njit(inline="always", nogil=True, error_model="numpy")
def _store_lane_411(Phi, H, U, d, zhat, GUQ, d_Q, d_R, URD, U_R, consts, work, i):
    """Lane i's system, UD factors, constant blocks and estimate into the slots."""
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


@njit(inline="always", nogil=True, error_model="numpy")
def _setup_lane_411(Phi, Gamma, H, Q, R, x0bar, Pi0, z, consts, work, i):
    """Lane i of a block: the UD factors, constant blocks and initial estimate of
    aqf._kernels._filter_core (the same helpers) into the slots; the kernel status and,
    for the sensitivities, (U, d, U_Q, d_Q, U_R, d_R, zhat)."""
    status, U, d, U_Q, d_Q, U_R, d_R = _lane_factors_411(Pi0, Q, R, z)
    zhat = np.empty(4)
    if status != _kernels._OK:
        return status, U, d, U_Q, d_Q, U_R, d_R, zhat
    GUQ = np.zeros((4, 1))
    URD = np.empty((1, 1))
    _kernels._constant_blocks(4, 1, 1, Gamma, U_Q, U_R, d_R, GUQ, URD)
    _kernels._initial_estimate(4, x0bar, U, d, zhat)
    _store_lane_411(Phi, H, U, d, zhat, GUQ, d_Q, d_R, URD, U_R, consts, work, i)
    return status, U, d, U_Q, d_Q, U_R, d_R, zhat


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
def _block_prediction(work, g, t):
    """g[t] = U D zhat of every lane of a block into slots 4 t + r of g."""
    zero = vsplat(0.0)
    for r in range(4):
        acc = zero
        for c in range(4):
            acc = acc + vload(work, _U + 4 * r + c) * vload(work, _D + c) * vload(work, _ZHAT + c)
        vstore(g, 4 * t + r, acc)


@njit(inline="always", nogil=True, error_model="numpy")
def _block_pre_array(consts, work, zt):
    """The pre-array (eq. 12) of a block's step into its slots, rows zhat | Phi U (with
    Gamma U_Q) | H U (with U_R), the measurement row and column zero where zt is missing;
    returns zbar = z / (U_R D_R)."""
    zero = vsplat(0.0)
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
    return zbar


@njit(inline="always", nogil=True, error_model="numpy")
def _block_mwgs(work):
    """MWGS of the pre-array's rows, last to first (aqf.mwgs.mwgs), a select where a lane's
    D_dag <= 0: A_dag, D_dag and W B^T into their slots, B^T in place of the pre-array."""
    zero = vsplat(0.0)
    one = vsplat(1.0)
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


@njit(inline="always", nogil=True, error_model="numpy")
def _block_read_off(work, zt, b, D_B, t):
    """The innovation b, its D_B (NaN where zt is missing) and the next U, D, zhat."""
    nan = vsplat(np.nan)
    vstore(b, t, vwhere_number(zt, -vload(work, _A + 5), nan))
    vstore(D_B, t, vwhere_number(zt, vload(work, _DK + 5), nan))
    for r in range(4):
        vstore(work, _ZHAT + r, vload(work, _A + 1 + r))
        vstore(work, _D + r, vload(work, _DK + 1 + r))
        for c in range(4):
            vstore(work, _U + 4 * r + c, vload(work, _A + 6 * (1 + r) + 1 + c))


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
    for t in range(N + 1):
        _block_prediction(work, g, t)
        if t == N:
            break
        zt = vload(zT, t)
        _block_pre_array(consts, work, zt)
        _block_mwgs(work)
        _block_read_off(work, zt, b, D_B, t)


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
                                              work, i)[0] == _kernels._OK  # fmt: skip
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


# ---------------------------------------------------------------------------------------
# Full passes: the value with its sensitivities, what aqf.objective.Objective.evaluate needs
# ---------------------------------------------------------------------------------------
#: A full lane's status beyond the kernel's (aqf._kernels): W*'s rows dependent at theta
#: (the staircase of aqf.observability.check_observable), or no AQF window component present.
_UNOBSERVABLE = 5
_NO_WINDOW = 6


class FullLanes(NamedTuple):
    """What :func:`lockstep_full` computes for L lanes (p parameters, N samples, T windows,
    nr rows of W*); lane l is index l of every array. For the MLE the window arrays have
    T = 0."""

    status: np.ndarray
    """(L,) 0 where the lane's pass is complete, else why not (a kernel status of
    :mod:`aqf._kernels`, :data:`_UNOBSERVABLE`, :data:`_NO_WINDOW`)."""
    value: np.ndarray
    """(L,) the AQF J (eq. 17, plus 0.5 (w c)^2 with the condition; |f|^2 / 2 to rounding),
    or minus the log-likelihood per measured sample."""
    grad: np.ndarray
    """(L, p) its gradient in theta (eq. 20; J^T f to rounding), or minus the score per measured sample."""
    info: np.ndarray
    """(L, p, p) MLE: the expected information per measured sample."""
    n_obs: np.ndarray
    """(L,) measured samples."""
    n_windows: np.ndarray
    """(L,) AQF: N' = components present / nr."""
    n_f: np.ndarray
    """(L,) AQF: the length of f (the components present, plus the condition's entry)."""
    condition: np.ndarray
    """(L,) AQF with the condition: c = log mean(r^2 / B)."""
    condition_grad: np.ndarray
    """(L, p) its gradient dc/dtheta."""
    condition_terms: np.ndarray
    """(L, N) r^2 / (B mean) - 1 per sample, NaN where missing."""
    g: np.ndarray
    """(L, N + 1, 4) the filter's predictions (``UDFilterRun.g``) and dg (L, p, N + 1, 4)."""
    dg: np.ndarray
    b: np.ndarray
    """(L, N, 1) the whitened innovations, D_B, db, dD_B as ``UDFilterRun`` holds them."""
    D_B: np.ndarray
    db: np.ndarray
    dD_B: np.ndarray
    innovations: np.ndarray
    """(L, N, 1) b sqrt(D_B), NaN where missing."""
    eps: np.ndarray
    """(L, T, nr) the window residuals (eq. 15), deps (L, p, T, nr) their derivatives (eq. 21)."""
    deps: np.ndarray
    f: np.ndarray
    """(L, T nr + 1): the first n_f entries the residual vector with 0.5 |f|^2 = J."""
    jac: np.ndarray
    """(L, T nr + 1, p): the first n_f rows df/dtheta."""


@njit(inline="always", nogil=True, error_model="numpy")
def _condition_lane(b, D_B, db, dD_B, grad, terms):
    """c = log mean(D_B b^2) over the measured samples, dc/dtheta into grad and the
    per-sample terms D_B b^2 / mean - 1 (aqf.functional.innovation_condition, its
    operations, the means summed in sample order)."""
    N = b.shape[0]
    P = grad.shape[0]
    n = 0
    ratio = 0.0
    for i in range(P):
        grad[i] = 0.0
    for t in range(N):
        bb = b[t, 0]
        if math.isfinite(bb):
            D = D_B[t, 0]
            n += 1
            ratio += D * (bb * bb)
            for i in range(P):
                grad[i] += dD_B[i, t, 0] * bb * bb + 2.0 * D * bb * db[i, t, 0]
    mean = ratio / n
    for i in range(P):
        grad[i] = grad[i] / n / mean
    for t in range(N):
        terms[t] = D_B[t, 0] * (b[t, 0] * b[t, 0]) / mean - 1.0
    return math.log(mean)


@njit(inline="always", nogil=True, error_model="numpy")
def _least_squares_lane(eps, deps, n_windows, f, jac):
    """f = eps / sqrt(N') and df/dtheta = deps / sqrt(N') over the present components, t
    then r (aqf.functional.AqfResiduals.least_squares); returns their number."""
    T, nr = eps.shape
    P = deps.shape[0]
    scale = 1.0 / math.sqrt(n_windows)
    k = 0
    for t in range(T):
        for r in range(nr):
            e = eps[t, r]
            if math.isfinite(e):
                f[k] = e * scale
                for i in range(P):
                    jac[k, i] = deps[i, t, r] * scale
                k += 1
    return k


@njit(inline="always", nogil=True, error_model="numpy")
def _likelihood_lane(b, D_B, db, dD_B, grad, info, a, c):
    """Minus the log-likelihood per measured sample and its gradient into grad (the sums of
    aqf._kernels._likelihood_sums), the expected information per sample into info (the
    terms of aqf.covariance.fisher_information summed in sample order); returns
    (value, n_obs)."""
    N = b.shape[0]
    P = grad.shape[0]
    n, ll = _kernels._likelihood_sums(b, D_B, db, dD_B, grad)
    half = np.zeros((P, P))
    for i in range(P):
        grad[i] = -grad[i] / n
        for j in range(P):
            info[i, j] = 0.0
    for t in range(N):
        bb = b[t, 0]
        if not math.isfinite(bb):
            continue
        D = D_B[t, 0]
        root = math.sqrt(D)
        for i in range(P):
            a[i] = dD_B[i, t, 0] / D
            c[i] = (dD_B[i, t, 0] * bb + D * db[i, t, 0]) / root
        for i in range(P):
            for j in range(P):
                half[i, j] += a[i] * a[j]
                info[i, j] += c[i] * c[j]
    for i in range(P):
        for j in range(P):
            info[i, j] = (0.5 * half[i, j] + info[i, j]) / n
    return -ll / n, n


@njit(inline="always", nogil=True, error_model="numpy")
def _aqf_lane(objective, z, rows_j, rows_k, burn_in, weight, rtol, Phi, H, dPhi, dH, l, out, W, dW, basis, last):
    """The AQF of lane l from its filter pass: W* (eq. 7) after the staircase test of its
    rows, dW*/dtheta, the window residuals and their derivatives (the kernels of
    aqf._kernels.window_residuals), f and df/dtheta, for objective 1 the condition's
    entry; J and its gradient (aqf._kernels._aqf_sums, the public pass's sums, plus the
    condition's term 0.5 (w c)^2). Returns the lane's status."""
    (status, value, grad, info, n_obs, n_windows, n_f, cond, cond_grad, terms,
     g, dg, b, D_B, db, dD_B, innov, eps, deps, f, jac) = out  # fmt: skip
    nr = rows_j.shape[0]
    dependent, _ = _kernels._staircase(Phi, H, rows_j, rows_k, rtol, basis, last)
    if dependent >= 0:
        return _UNOBSERVABLE
    _window_matrix(Phi, H, rows_j, rows_k, W)
    _kernels._observability_derivative(Phi, W, dPhi, dH, rows_j, rows_k, dW)
    present = _kernels._window_residuals(z, rows_j, rows_k, g[l], dg[l], W, dW, burn_in, eps[l], deps[l])
    if present == 0:
        return _NO_WINDOW
    n_windows[l] = present / nr
    value[l] = _kernels._aqf_sums(eps[l], deps[l], n_windows[l], grad[l])
    k = _least_squares_lane(eps[l], deps[l], n_windows[l], f[l], jac[l])
    if objective == 1:
        cval = _condition_lane(b[l], D_B[l], db[l], dD_B[l], cond_grad[l], terms[l])
        cond[l] = cval
        f[l, k] = weight * cval
        for i in range(dPhi.shape[0]):
            jac[l, k, i] = weight * cond_grad[l, i]
            grad[l, i] += jac[l, k, i] * f[l, k]
        value[l] += 0.5 * f[l, k] * f[l, k]
        k += 1
    n_f[l] = k
    return _kernels._OK


# The sensitivities of a block (Algorithm 2) in slots after those of the value-only pass:
# the derivative's work arrays dpre, dD_w, T1, M, dD_dag, then per parameter its state
# dU, dd, dzhat; and per parameter its constants dPhi, dGamma U_Q, dH, dD_Q, dD_R,
# d(U_R D_R), dU_R and whether Q and R depend on it (1.0 or 0.0).
_DPRE, _DW, _T1, _MX, _DDK, _DSTATE = 144, 180, 186, 222, 258, 264
_DU, _DD, _DZHAT, _DSTATE_SIZE = 0, 16, 20, 24
_DPHI, _DGUQ, _DH, _DDQ, _DDR, _DURD, _DUR, _HAS_DQ, _HAS_DR, _DCONST_SIZE = 0, 16, 20, 24, 25, 26, 27, 28, 29, 30


@njit(inline="always", nogil=True, error_model="numpy")
def _setup_full_lane_411(P, Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0, z, consts, work, i):
    """Lane i of a block with P sensitivities: :func:`_setup_lane_411`'s slots and the
    derivatives of aqf._kernels._input_derivatives (the helper of _filter_core); the status."""
    status, U, d, U_Q, d_Q, U_R, d_R, zhat = _setup_lane_411(Phi, Gamma, H, Q, R, x0bar, Pi0, z, consts, work, i)
    if status != _kernels._OK:
        return status
    dU, dd, dd_Q, dU_R, dd_R, has_dQ, has_dR, dGUQ, dURD, dzhat = _kernels._input_derivatives(
        4, 1, 1, P, Gamma, dGamma, dQ, dR, dx0bar, dPi0, U, d, U_Q, d_Q, U_R, d_R, zhat
    )
    for k in range(P):
        cs = _CONST_SLOTS + _DCONST_SIZE * k
        ws = _DSTATE + _DSTATE_SIZE * k
        for r in range(4):
            for c in range(4):
                consts[cs + _DPHI + 4 * r + c, i] = dPhi[k, r, c]
                work[ws + _DU + 4 * r + c, i] = dU[k, r, c]
            consts[cs + _DGUQ + r, i] = dGUQ[k, r, 0]
            consts[cs + _DH + r, i] = dH[k, 0, r]
            work[ws + _DD + r, i] = dd[k, r]
            work[ws + _DZHAT + r, i] = dzhat[k, r]
        consts[cs + _DDQ, i] = dd_Q[k, 0]
        consts[cs + _DDR, i] = dd_R[k, 0]
        consts[cs + _DURD, i] = dURD[k, 0, 0]
        consts[cs + _DUR, i] = dU_R[k, 0, 0]
        consts[cs + _HAS_DQ, i] = 1.0 if has_dQ[k] else 0.0
        consts[cs + _HAS_DR, i] = 1.0 if has_dR[k] else 0.0
    return status


@njit(inline="always", nogil=True, error_model="numpy")
def _idle_full_lane_411(P, consts, work, i):
    """:func:`_idle_lane_411` with zero sensitivities."""
    _idle_lane_411(consts, work, i)
    for k in range(_DCONST_SIZE * P):
        consts[_CONST_SLOTS + k, i] = 0.0
    for k in range(_DSTATE_SIZE * P):
        work[_DSTATE + k, i] = 0.0


@njit(inline="always", nogil=True, error_model="numpy")
def _block_prediction_derivative(P, work, dg, t):
    """dg[t] = d(U D zhat) of every lane of a block and parameter k into slots (t P + k) 4 + r."""
    zero = vsplat(0.0)
    for k in range(P):
        ws = _DSTATE + _DSTATE_SIZE * k
        for r in range(4):
            acc = zero
            for c in range(4):
                u = vload(work, _U + 4 * r + c)
                dc = vload(work, _D + c)
                acc = acc + ((vload(work, ws + _DU + 4 * r + c) * dc + u * vload(work, ws + _DD + c)) * vload(work, _ZHAT + c)
                             + u * dc * vload(work, ws + _DZHAT + c))  # fmt: skip
            vstore(dg, (t * P + k) * 4 + r, acc)


@njit(inline="always", nogil=True, error_model="numpy")
def _block_dpre(consts, work, zt, zbar, k):
    """The derivative of the pre-array and of D_w in direction k (aqf.mwgs.mwgs_derivative's
    inputs, as _filter_core builds them), the measurement row zero where zt is missing."""
    zero = vsplat(0.0)
    cs = _CONST_SLOTS + _DCONST_SIZE * k
    ws = _DSTATE + _DSTATE_SIZE * k
    for j in range(36):
        vstore(work, _DPRE + j, zero)
    vstore(work, _DW, vload(consts, cs + _DDQ))
    for c in range(4):
        vstore(work, _DW + 1 + c, vload(work, ws + _DD + c))
        vstore(work, _DPRE + 1 + c, vload(work, ws + _DZHAT + c))
    vstore(work, _DW + 5, vload(consts, cs + _DDR))
    for r in range(4):
        vstore(work, _DPRE + 6 * (1 + r), vload(consts, cs + _DGUQ + r))
        for c in range(4):
            acc = vload(consts, cs + _DPHI + 4 * r + c)
            for e in range(c):
                acc = acc + (vload(consts, cs + _DPHI + 4 * r + e) * vload(work, _U + 4 * e + c)
                             + vload(consts, _PHI + 4 * r + e) * vload(work, ws + _DU + 4 * e + c))  # fmt: skip
            vstore(work, _DPRE + 6 * (1 + r) + 1 + c, acc)
    dzbar = (zero + vload(consts, cs + _DURD) * zbar) / vload(consts, _URD)
    vstore(work, _DPRE + 5, vwhere_number(zt, dzbar, zero))
    for c in range(4):
        acc = vload(consts, cs + _DH + c)
        for e in range(c):
            acc = acc + (vload(consts, cs + _DH + e) * vload(work, _U + 4 * e + c)
                         + vload(consts, _H + e) * vload(work, ws + _DU + 4 * e + c))  # fmt: skip
        vstore(work, _DPRE + 31 + c, vwhere_number(zt, acc, zero))
    vstore(work, _DPRE + 35, vwhere_number(zt, vload(consts, cs + _DUR), zero))


@njit(inline="always", nogil=True, error_model="numpy")
def _block_mwgs_derivative(consts, work, zt, k):
    """dA_dag (through M) and dD_dag of direction k: T1 = dA^T D_w B solved by A_dag, then
    M and dD_dag (the sums of _filter_core, a select where a lane's Q or R does not depend
    on the parameter or its sample is missing)."""
    zero = vsplat(0.0)
    two = vsplat(2.0)
    cs = _CONST_SLOTS + _DCONST_SIZE * k
    for r in range(6):
        e0 = 0 if (r >= 1 and r <= 4) else 1
        e1 = 5 if (r >= 1 and r <= 4) else 6
        for c in range(6):
            acc = zero
            for e in range(e0, e1):
                acc = acc + vload(work, _DPRE + 6 * r + e) * vload(work, _WBT + 6 * c + e)
            vstore(work, _T1 + 6 * r + c, acc)
    for r in range(4, -1, -1):
        for e in range(r + 1, 6):
            a = vload(work, _A + 6 * r + e)
            for c in range(6):
                vstore(work, _T1 + 6 * r + c, vload(work, _T1 + 6 * r + c) - a * vload(work, _T1 + 6 * e + c))
    has_q = vload(consts, cs + _HAS_DQ)
    has_r = vwhere_number(zt, vload(consts, cs + _HAS_DR), zero)
    for r in range(6):
        for c in range(r, 6):
            acc = vwhere_positive(has_q, zero + vload(work, _PRE + 6 * r) * vload(work, _DW) * vload(work, _PRE + 6 * c), zero)
            for e in range(1, 5):
                acc = acc + vload(work, _PRE + 6 * r + e) * vload(work, _DW + e) * vload(work, _PRE + 6 * c + e)
            acc = vwhere_positive(has_r, acc + vload(work, _PRE + 6 * r + 5) * vload(work, _DW + 5) * vload(work, _PRE + 6 * c + 5), acc)
            if c == r:
                vstore(work, _DDK + r, two * vload(work, _T1 + 7 * r) + acc)
            else:
                vstore(work, _MX + 6 * r + c, (vload(work, _T1 + 6 * r + c) + vload(work, _T1 + 6 * c + r) + acc) / vload(work, _DK + c))


@njit(inline="always", nogil=True, error_model="numpy")
def _block_dA(work, r, c):
    """dA_dag[r, c] = sum_{r <= e < c} A_dag[r, e] M[e, c] (0 for c <= r)."""
    acc = vsplat(0.0)
    for e in range(r, c):
        acc = acc + vload(work, _A + 6 * r + e) * vload(work, _MX + 6 * e + c)
    return acc


@njit(inline="always", nogil=True, error_model="numpy")
def _block_read_off_derivative(P, work, zt, db, dD_B, t, k):
    """db, dD_B of direction k (NaN where zt is missing) and its next dU, dd, dzhat."""
    nan = vsplat(np.nan)
    ws = _DSTATE + _DSTATE_SIZE * k
    vstore(db, t * P + k, vwhere_number(zt, -_block_dA(work, 0, 5), nan))
    vstore(dD_B, t * P + k, vwhere_number(zt, vload(work, _DDK + 5), nan))
    for r in range(4):
        vstore(work, ws + _DZHAT + r, _block_dA(work, 0, 1 + r))
        vstore(work, ws + _DD + r, vload(work, _DDK + 1 + r))
        for c in range(4):
            vstore(work, ws + _DU + 4 * r + c, _block_dA(work, 1 + r, 1 + c))


@njit(inline="always", nogil=True, error_model="numpy")
def _block_full_pass_411(P, consts, zT, g, dg, b, D_B, db, dD_B, work):
    """WIDTH passes of the 4dDRCM with P sensitivities (Algorithm 2) advanced together.

    Lane by lane the step of aqf._kernels._filter_core with p = P, the same IEEE operations
    in the same order, each a vector instruction over the lanes: the value-only step of
    :func:`_block_pass_411` and, per parameter, the derivative of the pre-array, of MWGS
    (T1, M, dD_dag, dA_dag) and the read-off. A select stands where the scalar code
    branches (a missing sample, D_dag <= 0, a parameter Q or R does not depend on).
    Out: g and b, D_B as :func:`_block_pass_411`; dg (N + 1, P, 4, WIDTH), db and dD_B
    (N, P, WIDTH).
    """
    N = zT.shape[0]
    for t in range(N + 1):
        _block_prediction(work, g, t)
        _block_prediction_derivative(P, work, dg, t)
        if t == N:
            break
        zt = vload(zT, t)
        zbar = _block_pre_array(consts, work, zt)
        _block_mwgs(work)
        for k in range(P):
            _block_dpre(consts, work, zt, zbar, k)
            _block_mwgs_derivative(consts, work, zt, k)
            _block_read_off_derivative(P, work, zt, db, dD_B, t, k)
        _block_read_off(work, zt, b, D_B, t)


@njit(inline="always", nogil=True, error_model="numpy")
def _full_block(P, packed, z, first, consts, work, zT, gB, dgB, bB, DBB, dbB, dDBB, out):
    """Lanes first .. first + WIDTH - 1 (those that exist) through :func:`_block_full_pass_411`,
    their g, dg, b, D_B, db, dD_B into ``out``; their status into ``out``."""
    status, g, dg, b, D_B, db, dD_B = out[0], out[10], out[11], out[12], out[13], out[14], out[15]
    L, N = z.shape[0], z.shape[1]
    for i in range(WIDTH):
        l = first + i
        st = -1
        if l < L:
            _, Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0 = _kernels._unpack_system(packed[l])
            st = _setup_full_lane_411(P, Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0, z[l],
                                      consts, work, i)  # fmt: skip
            status[l] = st
        if st != _kernels._OK:
            _idle_full_lane_411(P, consts, work, i)
        for t in range(N):
            zT[t, i] = z[l, t, 0] if st == _kernels._OK else np.nan
    _block_full_pass_411(P, consts, zT, gB, dgB, bB, DBB, dbB, dDBB, work)
    for i in range(min(WIDTH, L - first)):
        l = first + i
        if status[l] != _kernels._OK:
            continue
        for t in range(N + 1):
            for r in range(4):
                g[l, t, r] = gB[t, r, i]
                for k in range(P):
                    dg[l, k, t, r] = dgB[t, k, r, i]
        for t in range(N):
            b[l, t, 0] = bB[t, i]
            D_B[l, t, 0] = DBB[t, i]
            for k in range(P):
                db[l, k, t, 0] = dbB[t, k, i]
                dD_B[l, k, t, 0] = dDBB[t, k, i]


@njit(inline="always", nogil=True, error_model="numpy")
def _full_lanes(P, objective, packed, z, rows_j, rows_k, burn_in, weight, rtol, out):
    """Every lane's full pass with P sensitivities, then the innovations and the AQF
    (:func:`_aqf_lane`) or the likelihood (:func:`_likelihood_lane`) of each lane.

    The lanes run in blocks of WIDTH through :func:`_block_full_pass_411`; a block of one
    lane (a call of one lane, the last of 4 k + 1) runs aqf._kernels._filter_core (the very
    code of ud_filter_fast), which gives the same bits as a lane of the vector block
    (``tests/test_lockstep.py``) at a quarter of the block's cost. P is an argument so
    that each wrapper gets its constant-size copy.
    """
    (status, value, grad, info, n_obs, n_windows, n_f, cond, cond_grad, terms,
     g, dg, b, D_B, db, dD_B, innov, eps, deps, f, jac) = out  # fmt: skip
    L, N = z.shape[0], z.shape[1]
    nr = rows_j.shape[0]
    U_P = np.empty((N + 1, 4, 4))
    D_P = np.empty((N + 1, 4))
    U_B = np.empty((N, 1, 1))
    consts = np.empty((_CONST_SLOTS + _DCONST_SIZE * P, WIDTH))
    work = np.empty((_DSTATE + _DSTATE_SIZE * P, WIDTH))
    zT = np.empty((N, WIDTH))
    gB = np.empty((N + 1, 4, WIDTH))
    dgB = np.empty((N + 1, P, 4, WIDTH))
    bB = np.empty((N, WIDTH))
    DBB = np.empty((N, WIDTH))
    dbB = np.empty((N, P, WIDTH))
    dDBB = np.empty((N, P, WIDTH))
    W = np.empty((nr, 4))
    dW = np.empty((P, nr, 4))
    basis = np.empty((nr, 4))
    last = np.empty((1, 4))
    a = np.empty(P)
    c = np.empty(P)
    for first in range(0, L, WIDTH):
        if L - first == 1:
            _, Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0 = _kernels._unpack_system(packed[first])
            status[first] = _filter_core(
                4, 1, 1, P, Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0,
                z[first], g[first], U_P, D_P, b[first], D_B[first], U_B, dg[first], db[first], dD_B[first],
            )  # fmt: skip
        else:
            _full_block(P, packed, z, first, consts, work, zT, gB, dgB, bB, DBB, dbB, dDBB, out)
        for l in range(first, min(first + WIDTH, L)):
            if status[l] != _kernels._OK:
                continue
            _, Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0 = _kernels._unpack_system(packed[l])
            for t in range(N):
                innov[l, t, 0] = b[l, t, 0] * math.sqrt(D_B[l, t, 0])
            if objective == 2:
                value[l], n_obs[l] = _likelihood_lane(b[l], D_B[l], db[l], dD_B[l], grad[l], info[l], a, c)
            else:
                n = 0
                for t in range(N):
                    if math.isfinite(b[l, t, 0]):
                        n += 1
                n_obs[l] = n
                status[l] = _aqf_lane(objective, z[l], rows_j, rows_k, burn_in, weight, rtol, Phi, H, dPhi, dH, l,
                                      out, W, dW, basis, last)  # fmt: skip


@njit(cache=True, nogil=True, error_model="numpy")
def _full_lanes_2(objective, packed, z, rows_j, rows_k, burn_in, weight, rtol, out):
    """Two parameters (the 4dDRCM with R known)."""
    _full_lanes(2, objective, packed, z, rows_j, rows_k, burn_in, weight, rtol, out)


@njit(cache=True, nogil=True, error_model="numpy")
def _full_lanes_3(objective, packed, z, rows_j, rows_k, burn_in, weight, rtol, out):
    """Three parameters (the 4dDRCM with R estimated)."""
    _full_lanes(3, objective, packed, z, rows_j, rows_k, burn_in, weight, rtol, out)


def lockstep_full(packed: np.ndarray, z_lanes: np.ndarray, rows, *, objective: str, burn_in: int = 0,
                  weight: float = 1.0, rtol: float) -> FullLanes:  # fmt: skip
    """The full pass (value and sensitivities) of every lane in one compiled call.

    Parameters
    ----------
    packed : (L, k) :func:`aqf._kernels.pack_system` of each lane's S(theta), a 4dDRCM size
        (n = 4, m = q = 1) with p = 2 or 3 parameters.
    z_lanes : (L, N, 1) the series of each lane, NaN where missing.
    rows : the (j, k) rows of W* (``ObservabilityStructure.rows``).
    objective : a key of :data:`OBJECTIVES`.
    burn_in : AQF windows left out at the start.
    weight : the weight of the innovation-variance condition.
    rtol : the staircase's threshold for a dependent row of W* (aqf.observability).

    Returns
    -------
    :class:`FullLanes`; a lane whose status is not 0 holds nothing to read.
    """
    L, N = z_lanes.shape[0], z_lanes.shape[1]
    p = (packed.shape[1] - _kernels._SYSTEM_SIZE) // _kernels._SYSTEM_SIZE
    rows_j, rows_k, s = _kernels._rows_arrays(rows)
    nr = rows_j.shape[0]
    T = 0 if objective == "mle" else N - s + 1
    nan = np.nan
    out = FullLanes(
        np.zeros(L, dtype=np.int64), np.full(L, nan), np.zeros((L, p)), np.zeros((L, p, p)),
        np.zeros(L, dtype=np.int64), np.full(L, nan), np.zeros(L, dtype=np.int64), np.full(L, nan),
        np.zeros((L, p)), np.full((L, N), nan), np.empty((L, N + 1, 4)), np.empty((L, p, N + 1, 4)),
        np.empty((L, N, 1)), np.empty((L, N, 1)), np.empty((L, p, N, 1)), np.empty((L, p, N, 1)),
        np.empty((L, N, 1)), np.empty((L, T, nr)), np.empty((L, p, T, nr)), np.empty((L, T * nr + 1)),
        np.empty((L, T * nr + 1, p)),
    )  # fmt: skip
    kernel = _full_lanes_2 if p == 2 else _full_lanes_3
    kernel(OBJECTIVES[objective], np.ascontiguousarray(packed, dtype=np.float64),
           np.ascontiguousarray(z_lanes, dtype=np.float64), rows_j, rows_k, int(burn_in), float(weight),
           float(rtol), tuple(out))  # fmt: skip
    return out
