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

Each lane runs :func:`aqf._kernels._filter_core`, the very code of
:func:`aqf._kernels.ud_filter_fast`, so the filter's g, b and D_B of a lane are those of
the one-by-one pass bit for bit. The reductions run in sample order where the one-by-one
path lets numpy sum (pairwise, BLAS), so a value agrees with
:meth:`aqf.objective.Objective.value_only` to rounding, within :data:`VALUE_RTOL`
(``tests/test_lockstep.py``); a lane's value never depends on the other lanes of the call.

Why lanes one after the other and not interleaved: the structure-of-arrays layout (lane
index innermost, every step a loop over the lanes) was built and measured, and numba's
LLVM does not vectorise those loops (it cannot prove the work arrays do not alias; the
machine code is scalar), so it ran no faster per lane than this loop over
``_filter_core``, and at 8-16 lanes slower (each small lane loop has a fixed cost).

What the kernel covers is what ``ud_filter_fast`` covers (every sample fully measured or
fully missing); the caller sends any other series one by one.
"""

from __future__ import annotations

import math

import numpy as np

from . import _kernels  # imported before numba: it sets up the numba cache directory
from ._kernels import _filter_core
from numba import njit

__all__ = ["lockstep_values", "VALUE_RTOL", "OBJECTIVES"]

#: A lockstep value against the one-by-one value of the same lane: the filter is equal bit
#: for bit, the final sums over ~300 samples run in another order (a few ulps each).
VALUE_RTOL = 1e-12

#: What a lane's value is: 0 the AQF J, 1 the AQF J plus the innovation-variance condition
#: 0.5 (w log mean(r^2 / B))^2, 2 minus the log-likelihood per measured sample.
OBJECTIVES = {"aqf": 0, "aqf+condition": 1, "mle": 2}

_LOG_2PI = float(np.log(2.0 * np.pi))


@njit(inline="always", nogil=True, error_model="numpy")
def _lane_value(objective, z, g, b_all, D_B_all, Phi, H, rows_j, rows_k, burn_in, weight, W):
    """W* (eq. 7) of one lane into W, and the lane's value of ``objective`` (:data:`OBJECTIVES`).

    The AQF window residual is that of aqf._kernels._window_residuals, in the same order:
    eps[t, r] = z[t + k_r, j_r] - sum_c g[t, c] W[r, c]; J = sum eps^2 / (2 N'), N' the
    components present / n. NaN when no component (or no innovation) is present.
    """
    N, m = z.shape
    n = Phi.shape[0]
    nr = rows_j.shape[0]
    s = 0
    for r in range(nr):
        if rows_k[r] + 1 > s:
            s = rows_k[r] + 1
    for r in range(nr):
        for c in range(n):
            if rows_k[r] == 0:
                W[r, c] = H[rows_j[r], c]
            else:
                acc = 0.0
                for e in range(n):
                    acc += W[r - 1, e] * Phi[e, c]
                W[r, c] = acc
    # the innovations: sum of log D_B + D_B b^2 (likelihood) and of D_B b^2 (condition)
    n_obs = 0
    ll = 0.0
    ratio = 0.0
    for t in range(N):
        for j in range(m):
            bb = b_all[t, j]
            if math.isfinite(bb):
                D = D_B_all[t, j]
                n_obs += 1
                ll += _LOG_2PI + math.log(D) + D * bb * bb
                ratio += D * (bb * bb)
    if n_obs == 0:
        return np.nan
    if objective == 2:
        return 0.5 * ll / n_obs
    ss = 0.0
    present = 0
    for t in range(burn_in, N - s + 1):
        for r in range(nr):
            acc = 0.0
            for c in range(n):
                acc += g[t, c] * W[r, c]
            e = z[t + rows_k[r], rows_j[r]] - acc
            if math.isfinite(e):
                present += 1
                ss += e * e
    if present == 0:
        return np.nan
    v = ss / (2.0 * (present / nr))
    if objective == 1:
        cval = weight * math.log(ratio / n_obs)
        v += 0.5 * cval * cval
    return v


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


@njit(cache=True, nogil=True, error_model="numpy")
def _lanes_411(objective, Phi, Gamma, H, Q, R, x0bar, Pi0, z, rows_j, rows_k, burn_in, weight, W, out):
    """n = 4, m = 1, q = 1 (the 4dDRCM): constant sizes."""
    _lanes(4, 1, 1, objective, Phi, Gamma, H, Q, R, x0bar, Pi0, z, rows_j, rows_k, burn_in, weight, W, out)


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
