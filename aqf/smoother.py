"""Fixed-interval smoothing in UD factors on the UD filter's pass (Rauch-Tung-Striebel).

The UD filter (Algorithm 1, :mod:`aqf.udfilter`) stores, for every sample, the a priori
estimate g[t] and the UD factors P[t] = U_P D_P U_P^T. The smoother needs two more
things per sample and forms neither a covariance difference nor a covariance inverse
of its own:

1. The filtered factors P[t|t] = U_f D_f U_f^T and x[t|t], by the same MWGS array step as
   the filter (eq. 12) with the time update left out (Phi = I, no Gamma column)::

       [ zhat^T   | -zbar^T ]                       [ zhat_f^T ]
       [ U_P      | 0       ]  weights (D_P, D_R)  ->  U_f, D_f,  x[t|t] = U_f D_f zhat_f
       [ H_o U_P  | U_R     ]

   (the observed rows only; at a missing sample the prior factors are kept).
2. Backward from x[N-1|N] = x[N-1|N-1], P[N-1|N] = P[N-1|N-1], the RTS recursion [1]

       J[t] = P[t|t] Phi^T P[t+1]^{-1}            (triangular solves with U_P, D_P of t+1)
       x[t|N] = x[t|t] + J[t] (x[t+1|N] - g[t+1])
       P[t|N] = (I - J Phi) P[t|t] (I - J Phi)^T + J Gamma Q Gamma^T J^T + J P[t+1|N] J^T,

   the last line being P[t|t] + J (P[t+1|N] - P[t+1]) J^T rewritten as a sum of positive
   semidefinite terms, and factored directly as U_s D_s U_s^T by one MWGS of the array
   [(I - J Phi) U_f | J Gamma U_Q | J U_s[t+1]] with weights (D_f, D_Q, D_s[t+1]).

The sum form needs no cancellation: an error of J along a direction in which P[t|t] is
tiny is multiplied by that tiny variance (on the ill-conditioned measurement of Grewal and
Andrews the covariance-difference forms lose every digit, docs/method.md). A zero D_P
(a singular P[t+1]) is taken as a pseudo-inverse. Lag covariances are the RTS ones,
Cov(x[t], x[s] | z[0..N-1]) = J[t] ... J[s-1] P[s|N] for t < s, which
:func:`linear_functional_variance` sums for the variance of a day's average.

References
----------
[1] Rauch H.E., Tung F., Striebel C.T. Maximum likelihood estimates of linear dynamic
    systems. AIAA Journal, 1965, vol. 3, no. 8, pp. 1445-1450.
[2] Bierman G.J. Factorization Methods for Discrete Sequential Estimation. Academic Press,
    1977 (UD factors and the MWGS array step used for both factorisations above).
"""

from __future__ import annotations

from typing import NamedTuple

import math

import numpy as np
from scipy.linalg import solve_triangular

from .backend import uses_reference
from .lqg import LqgSystem
from .mwgs import mwgs
from .ud import ud_factor
from .udfilter import UDFilterRun

__all__ = ["SmootherRun", "ud_rts_smoother", "linear_functional_variance"]


class SmootherRun(NamedTuple):
    """Smoothed states and covariances of z[0..N-1] (N samples, n states)."""

    state: np.ndarray
    """(N, n) x[t|N] = E[x[t] | z[0..N-1]]."""
    U: np.ndarray
    """(N, n, n) U_s[t] of P[t|N] = U_s D_s U_s^T."""
    d: np.ndarray
    """(N, n) D_s[t]."""
    J: np.ndarray
    """(N, n, n) the smoother gains J[t] (J[N-1] = 0)."""

    @property
    def covariance(self) -> np.ndarray:
        """(N, n, n) P[t|N] = U_s D_s U_s^T."""
        return np.einsum("tij,tj,tkj->tik", self.U, self.d, self.U)


def _filtered_factors(system: LqgSystem, run: UDFilterRun, z: np.ndarray):
    """x[t|t] (N, n) and the factors U_f (N, n, n), D_f (N, n) by the measurement-only array."""
    N, n = z.shape[0], system.n
    x_f = run.g[:N].copy()
    U_f = run.U[:N].copy()
    d_f = run.d[:N].copy()
    r_cache: dict[tuple[bool, ...], tuple[np.ndarray, np.ndarray]] = {}
    for t in range(N):
        obs = np.isfinite(z[t])
        if not obs.any():
            continue
        key = tuple(obs)
        if key not in r_cache:
            r_cache[key] = ud_factor(system.R[np.ix_(obs, obs)], name="R")
        U_R, d_R = r_cache[key]
        U, d = run.U[t], run.d[t]
        mo = U_R.shape[0]
        pre = np.zeros((1 + n + mo, n + mo))
        pre[0, :n] = solve_triangular(U * d, run.g[t], lower=False)  # zhat = (U D)^-1 g
        pre[0, n:] = -solve_triangular(U_R * d_R, z[t, obs], lower=False)  # -zbar
        pre[1 : 1 + n, :n] = U
        pre[1 + n :, :n] = system.H[obs] @ U
        pre[1 + n :, n:] = U_R
        res = mwgs(pre, np.concatenate([d, d_R]))
        U_f[t] = res.A_dag[1 : 1 + n, 1 : 1 + n]
        d_f[t] = res.d_dag[1 : 1 + n]
        x_f[t] = (U_f[t] * d_f[t]) @ res.A_dag[0, 1 : 1 + n]
    return x_f, U_f, d_f


def _gain(U_f, d_f, Phi, U_next, d_next):
    """J = P[t|t] Phi^T P[t+1]^{-1} with P[t+1] = U D U^T by triangular solves (pseudo-inverse
    for a zero D)."""
    X = (U_f * d_f) @ (U_f.T @ Phi.T)  # P[t|t] Phi^T
    Y = solve_triangular(U_next, X.T, lower=False, unit_diagonal=True)  # U^-1 X^T
    inv_d = np.divide(1.0, d_next, out=np.zeros_like(d_next), where=d_next > 0)
    return solve_triangular(U_next.T, Y * inv_d[:, None], lower=True, unit_diagonal=True).T


# -- compiled kernels (numba): the same arithmetic, one call per pass ----------------------
# Measured on the 4dDRCM, 2 shared cores under load: the numpy loop takes 6 s for two days
# (576 samples; per-sample MWGS and triangular solves, small LAPACK calls under threaded
# BLAS); with the kernel, aqf.estimate(..., smooth=True) takes 0.22 s for 30 days
# (8640 samples) against 0.11 s without smoothing.
from . import _kernels as _numba_setup  # noqa: E402,F401  (numba's cache directory)
from numba import njit  # noqa: E402


@njit(cache=True, nogil=True)
def _mwgs_k(pre, w, A, dvec):
    """MWGS of the rows of ``pre`` (k, r) with weights w: pre D_w pre^T = A diag(dvec) A^T.
    ``pre`` is overwritten (aqf.mwgs.mwgs, same arithmetic)."""
    k, r = pre.shape
    for i in range(k):
        for j in range(k):
            A[i, j] = 1.0 if i == j else 0.0
    for j in range(k - 1, -1, -1):
        dj = 0.0
        for c in range(r):
            dj += pre[j, c] * w[c] * pre[j, c]
        dvec[j] = dj
        if j == 0 or dj <= 0.0:
            continue
        for i in range(j):
            acc = 0.0
            for c in range(r):
                acc += pre[i, c] * w[c] * pre[j, c]
            coef = acc / dj
            A[i, j] = coef
            for c in range(r):
                pre[i, c] -= coef * pre[j, c]


@njit(cache=True, nogil=True)
def _smoother_kernel(Phi, GUQ, d_Q, H, U_R, d_R, z, g, U_P, d_P, x_s, U_s, d_s, J_all):
    N, n = z.shape[0], Phi.shape[0]
    m, q = H.shape[0], GUQ.shape[1]
    x_f = np.empty((N, n))
    U_f = np.empty((N, n, n))
    d_f = np.empty((N, n))
    k1 = 1 + n + m
    pre1 = np.zeros((k1, n + m))
    w1 = np.empty(n + m)
    A1 = np.empty((k1, k1))
    dv1 = np.empty(k1)
    zb = np.empty(m)
    for t in range(N):
        for i in range(n):
            x_f[t, i] = g[t, i]
            d_f[t, i] = d_P[t, i]
            for j in range(n):
                U_f[t, i, j] = U_P[t, i, j]
        if math.isnan(z[t, 0]):
            continue
        pre1[:, :] = 0.0
        for r in range(n - 1, -1, -1):  # zhat = (U D)^-1 g
            acc = g[t, r]
            for c in range(r + 1, n):
                acc -= U_P[t, r, c] * d_P[t, c] * pre1[0, c]
            pre1[0, r] = acc / d_P[t, r]
        for r in range(m - 1, -1, -1):  # zbar = (U_R D_R)^-1 z
            acc = z[t, r]
            for c in range(r + 1, m):
                acc -= U_R[r, c] * d_R[c] * zb[c]
            zb[r] = acc / d_R[r]
            pre1[0, n + r] = -zb[r]
        for i in range(n):
            for j in range(n):
                pre1[1 + i, j] = U_P[t, i, j]
            w1[i] = d_P[t, i]
        for i in range(m):
            for j in range(n):
                acc = 0.0
                for c in range(n):
                    acc += H[i, c] * U_P[t, c, j]
                pre1[1 + n + i, j] = acc
            for j in range(m):
                pre1[1 + n + i, n + j] = U_R[i, j]
            w1[n + i] = d_R[i]
        _mwgs_k(pre1, w1, A1, dv1)
        for i in range(n):
            d_f[t, i] = dv1[1 + i]
            for j in range(n):
                U_f[t, i, j] = A1[1 + i, 1 + j]
        for i in range(n):
            acc = 0.0
            for c in range(n):
                acc += U_f[t, i, c] * d_f[t, c] * A1[0, 1 + c]
            x_f[t, i] = acc
    # backward pass
    for i in range(n):
        x_s[N - 1, i] = x_f[N - 1, i]
        d_s[N - 1, i] = d_f[N - 1, i]
        for j in range(n):
            U_s[N - 1, i, j] = U_f[N - 1, i, j]
    r2 = 2 * n + q
    pre2 = np.empty((n, r2))
    w2 = np.empty(r2)
    A2 = np.empty((n, n))
    dv2 = np.empty(n)
    X = np.empty((n, n))
    Y = np.empty((n, n))
    J = np.empty((n, n))
    UDf = np.empty((n, n))
    IJP = np.empty((n, n))
    for t in range(N - 2, -1, -1):
        for i in range(n):
            for j in range(n):
                UDf[i, j] = U_f[t, i, j] * d_f[t, j]
        for i in range(n):  # X = P[t|t] Phi^T = U_f D_f (Phi U_f)^T
            for j in range(n):
                acc = 0.0
                for c in range(n):
                    pu = 0.0
                    for e in range(n):
                        pu += Phi[j, e] * U_f[t, e, c]
                    acc += UDf[i, c] * pu
                X[i, j] = acc
        # Y = D^+ U^-1 X^T (columns of X^T), then J^T = U^-T Y
        for col in range(n):
            for r in range(n - 1, -1, -1):
                acc = X[col, r]
                for c in range(r + 1, n):
                    acc -= U_P[t + 1, r, c] * Y[c, col]
                Y[r, col] = acc
        for r in range(n):
            dn = d_P[t + 1, r]
            for col in range(n):
                Y[r, col] = Y[r, col] / dn if dn > 0.0 else 0.0
        for col in range(n):
            for r in range(n):
                acc = Y[r, col]
                for c in range(r):
                    acc -= U_P[t + 1, c, r] * J[col, c]
                J[col, r] = acc
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += J[i, j] * (x_s[t + 1, j] - g[t + 1, j])
                J_all[t, i, j] = J[i, j]
            x_s[t, i] = x_f[t, i] + acc
        for i in range(n):  # I - J Phi
            for j in range(n):
                acc = 1.0 if i == j else 0.0
                for c in range(n):
                    acc -= J[i, c] * Phi[c, j]
                IJP[i, j] = acc
        for i in range(n):
            for j in range(n):
                acc = 0.0
                acc2 = 0.0
                for c in range(n):
                    acc += IJP[i, c] * U_f[t, c, j]
                    acc2 += J[i, c] * U_s[t + 1, c, j]
                pre2[i, j] = acc
                pre2[i, n + q + j] = acc2
            for j in range(q):
                acc = 0.0
                for c in range(n):
                    acc += J[i, c] * GUQ[c, j]
                pre2[i, n + j] = acc
        for j in range(n):
            w2[j] = d_f[t, j]
            w2[n + q + j] = d_s[t + 1, j]
        for j in range(q):
            w2[n + j] = d_Q[j]
        _mwgs_k(pre2, w2, A2, dv2)
        for i in range(n):
            d_s[t, i] = dv2[i]
            for j in range(n):
                U_s[t, i, j] = A2[i, j]


def _smoother_fast(system: LqgSystem, run: UDFilterRun, z: np.ndarray) -> SmootherRun:
    N, n = z.shape[0], system.n
    U_R, d_R = ud_factor(system.R, name="R")
    U_Q, d_Q = ud_factor(system.Q, name="Q", allow_singular=True)
    x_s = np.empty((N, n))
    U_s = np.empty((N, n, n))
    d_s = np.empty((N, n))
    J_all = np.zeros((N, n, n))
    f = lambda a: np.ascontiguousarray(a, dtype=float)  # noqa: E731
    _smoother_kernel(
        f(system.Phi), f(system.Gamma @ U_Q), f(d_Q), f(system.H), f(U_R), f(d_R), f(z),
        f(run.g), f(run.U), f(run.d), x_s, U_s, d_s, J_all,
    )  # fmt: skip
    return SmootherRun(x_s, U_s, d_s, J_all)


def ud_rts_smoother(
    system: LqgSystem, run: UDFilterRun, z: np.ndarray, *, compiled: bool | None = None
) -> SmootherRun:
    """The RTS smoother in UD factors on a UD filter pass (module docstring).

    Parameters
    ----------
    system : LqgSystem
        The system the filter ran with.
    run : UDFilterRun
        Its pass over ``z`` (sensitivities not needed).
    z : (N, m) array
        The measurements, NaN where missing.
    compiled : bool, optional
        Use the numba kernel (every sample fully measured or fully missing, always so for
        one output); False, or a partially missing multi-output sample, runs the numpy
        reference below (the same arithmetic). Default: as :mod:`aqf.backend` says.

    Returns
    -------
    SmootherRun
    """
    z = np.asarray(z, dtype=float).reshape(run.b.shape)
    obs = np.isfinite(z)
    if compiled is None:
        compiled = not uses_reference()
    if compiled and np.all(obs.all(axis=1) | ~obs.any(axis=1)):
        return _smoother_fast(system, run, z)
    N, n = z.shape[0], system.n
    x_f, U_f, d_f = _filtered_factors(system, run, z)
    U_Q, d_Q = ud_factor(system.Q, name="Q", allow_singular=True)
    GU_Q = system.Gamma @ U_Q
    Phi = system.Phi
    x_s = np.empty((N, n))
    U_s = np.empty((N, n, n))
    d_s = np.empty((N, n))
    J_all = np.zeros((N, n, n))
    x_s[-1], U_s[-1], d_s[-1] = x_f[-1], U_f[-1], d_f[-1]
    eye = np.eye(n)
    w = np.empty(2 * n + d_Q.size)
    for t in range(N - 2, -1, -1):
        J = _gain(U_f[t], d_f[t], Phi, run.U[t + 1], run.d[t + 1])
        x_s[t] = x_f[t] + J @ (x_s[t + 1] - run.g[t + 1])
        pre = np.hstack([(eye - J @ Phi) @ U_f[t], J @ GU_Q, J @ U_s[t + 1]])
        w[:n], w[n : n + d_Q.size], w[n + d_Q.size :] = d_f[t], d_Q, d_s[t + 1]
        res = mwgs(pre, w)
        U_s[t], d_s[t] = res.A_dag, res.d_dag
        J_all[t] = J
    return SmootherRun(x_s, U_s, d_s, J_all)


@njit(cache=True, nogil=True)
def _functional_variance_kernel(U, d, J, a, c):
    """The backward pass of :func:`linear_functional_variance` over one span, compiled."""
    T, n = d.shape
    Pc = np.empty((T, n))
    y = np.empty(n)
    total = 0.0
    for t in range(T):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += U[t, k, j] * c[k]
            y[j] = d[t, j] * s
        cPc = 0.0
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += U[t, i, j] * y[j]
            Pc[t, i] = s
            cPc += c[i] * s
        total += a[t] * a[t] * cPc
    v = np.empty(n)
    Jv = np.empty(n)
    for i in range(n):
        v[i] = a[T - 1] * Pc[T - 1, i]
    for k in range(T - 2, -1, -1):
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += J[k, i, j] * v[j]
            Jv[i] = s
        if a[k] != 0.0:
            cJv = 0.0
            for i in range(n):
                cJv += c[i] * Jv[i]
            total += 2.0 * a[k] * cJv
        for i in range(n):
            v[i] = a[k] * Pc[k, i] + Jv[i]
    return total


def linear_functional_variance(smoothed: SmootherRun, weights: np.ndarray, c: np.ndarray,
                               compiled: bool | None = None) -> float:
    """Var(sum_t a[t] c^T x[t] | z) for sample weights a (N,) and a state functional c (n,).

    Var = sum_t a_t^2 c^T P[t|N] c + 2 sum_{t<s} a_t a_s c^T J[t] ... J[s-1] P[s|N] c, one
    backward pass with v[t] = a[t] P[t|N] c + J[t] v[t+1]: the cross terms of t are
    a[t] c^T J[t] v[t+1]. Only the span where a != 0 is visited. ``compiled`` (default: the
    kernels unless :func:`aqf.backend.use_reference`) runs the same pass as one numba call.
    """
    a = np.asarray(weights, dtype=float)
    nz = np.flatnonzero(a)
    if nz.size == 0:
        return 0.0
    lo, hi = int(nz[0]), int(nz[-1])
    U, d, J = smoothed.U[lo : hi + 1], smoothed.d[lo : hi + 1], smoothed.J[lo : hi + 1]
    if compiled is None:
        compiled = not uses_reference()
    if compiled:
        # writeable C arrays: numba types a read-only array apart (the models' readout vectors
        # are), which would compile a second specialisation at run time, outside aqf.warmup
        f = lambda x: np.require(x, dtype=float, requirements=("C", "W"))  # noqa: E731
        return max(float(_functional_variance_kernel(f(U), f(d), f(J), f(a[lo : hi + 1]), f(c))), 0.0)
    Pc = np.einsum("tij,tj,tkj,k->ti", U, d, U, c)  # P[t|N] c
    total = float(np.sum(a[lo : hi + 1] ** 2 * (Pc @ c)))
    v = a[hi] * Pc[-1]
    for k in range(hi - lo - 1, -1, -1):
        if a[lo + k] != 0.0:
            total += 2.0 * a[lo + k] * float(c @ (J[k] @ v))
        v = a[lo + k] * Pc[k] + J[k] @ v
    return max(total, 0.0)
