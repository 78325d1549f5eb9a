"""Compiled kernels of the adaptive UD filter (Algorithms 1 + 2) and of the AQF assembly.

Each kernel mirrors a numpy reference that stays beside its algorithm, with the same
contract:

- :func:`ud_filter_fast` mirrors :func:`aqf.udfilter.ud_filter` (the same
  :class:`UDFilterRun`): the UD factorisations of Pi0, Q, R and their derivatives, one
  MWGS array step per sample (eq. 12) and its derivative (Algorithm 2), all in one
  compiled call (``@njit(cache=True)``) with no allocation inside the time loop;
- :func:`window_residuals` mirrors :func:`aqf.functional.window_residuals_reference`
  (eq. 15, 18, 21);
- :func:`staircase` mirrors :func:`aqf.observability.staircase_reference` (the test of
  W*'s rows that :func:`aqf.observability.check_observable` applies at every theta).

Which of the two runs is chosen in one place, :mod:`aqf.backend` (the kernels by
default, the reference under ``aqf.backend.use_reference()``), read by
:func:`aqf.functional.run_filter` and :func:`aqf.functional.residuals_from_run`.
``tests/test_kernels.py`` holds every kernel to its reference.

What the kernel covers: any n, m, q, p, with every sample either fully measured or
fully missing (always the case for m = 1). A multi-output series with *partially*
missing samples, and every input that makes a UD factorisation fail (so that the
reference raises its usual error), go to the numpy reference.

The per-step code (``_filter_core``) is inlined into one kernel per size: the 4dDRCM
sizes (n = 4, m = 1, q = 1, p = 2 / no sensitivities) get their own kernels with
constant loop bounds (1.8x faster), every other size the generic ``_filter_kernel``.

Compilation happens once per machine: ``cache=True`` stores the machine code in
``$NUMBA_CACHE_DIR`` if set, else next to this file in ``__pycache__``, else (read-only
package directory) in numba's user-wide cache ``~/.cache/numba``, else in a per-user
directory under the temp dir (:func:`_ensure_cache_dir`). Call :func:`aqf.warmup`
(in ``aqf/warmup.py``) when a worker starts so that no request pays the compile or
cache-load latency (docs/performance.md quotes both).
"""

from __future__ import annotations

import math
import os
import tempfile

import numpy as np


def _writable_dir(path: str) -> bool:
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
        return True
    except OSError:
        return False


def _ensure_cache_dir() -> None:
    """Make ``cache=True`` work when the package directory is read-only.

    numba looks for a cache directory in this order: $NUMBA_CACHE_DIR, ``__pycache__``
    next to this file, the user-wide cache (``$XDG_CACHE_HOME/numba`` or
    ``~/.cache/numba``). When none of those is writable (a read-only install run by a
    user without a home), use a per-user directory under the system temp dir rather
    than fail at import.
    """
    from numba.core import config

    if config.CACHE_DIR:
        return
    if _writable_dir(os.path.join(os.path.dirname(os.path.abspath(__file__)), "__pycache__")):
        return
    xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    if _writable_dir(os.path.join(xdg, "numba")):
        return
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    config.CACHE_DIR = os.path.join(tempfile.gettempdir(), f"aqf-numba-cache-{uid}")


_ensure_cache_dir()

from numba import njit  # noqa: E402

from .udfilter import UDFilterRun, ud_filter

__all__ = [
    "ud_filter_fast", "kernel_inputs", "window_residuals", "observability_derivative", "kernel_covers", "staircase",
    "pack_system", "pack_observability", "public_aqf_pass", "public_loglikelihood_pass",
]

# Kernel status codes (anything but OK re-runs the reference, which raises the right error).
_OK = 0
_BAD_PI0 = 1
_BAD_Q = 2
_BAD_R = 3
_NONFINITE = 4

_TINY = np.finfo(float).tiny


# ---------------------------------------------------------------------------------------
# UD factorisation and its derivative (aqf.ud, same arithmetic)
# ---------------------------------------------------------------------------------------
@njit(cache=True, nogil=True, error_model="numpy")
def _ud_factor(P, U, d, allow_singular):
    """P = U diag(d) U^T into U, d; returns False when a pivot fails (see aqf.ud.ud_factor)."""
    n = P.shape[0]
    for i in range(n):
        for j in range(n):
            if not math.isfinite(P[i, j]):
                return False
    scale = _TINY
    for i in range(n):
        a = abs(P[i, i])
        if a > scale:
            scale = a
    for i in range(n):
        for j in range(n):
            U[i, j] = 1.0 if i == j else 0.0
        d[i] = 0.0
    for j in range(n - 1, -1, -1):
        acc = 0.0
        for k in range(j + 1, n):
            acc += d[k] * U[j, k] * U[j, k]
        dj = P[j, j] - acc
        if dj > 0.0 and not (allow_singular and dj <= 1e-14 * scale):
            d[j] = dj
            for i in range(j):
                acc = 0.0
                for k in range(j + 1, n):
                    acc += d[k] * U[i, k] * U[j, k]
                U[i, j] = (P[i, j] - acc) / dj
        elif allow_singular and dj >= -1e-12 * scale:
            d[j] = 0.0
        else:
            return False
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def _ud_derivative(U, d, dP, dU, dd, work):
    """dU, dd of the UD factors in direction dP: S = U^-1 dP U^-T, dd = diag S, dU = U triu(S,1) D^-1."""
    n = U.shape[0]
    # work = U^-1 dP (unit upper back substitution, column by column)
    for c in range(n):
        for i in range(n - 1, -1, -1):
            acc = dP[i, c]
            for k in range(i + 1, n):
                acc -= U[i, k] * work[k, c]
            work[i, c] = acc
    # S = work U^-T  <=>  S^T = U^-1 work^T; S[r, i] by back substitution over i
    S = dU  # use dU as scratch for S, then overwrite
    for r in range(n):
        for i in range(n - 1, -1, -1):
            acc = work[r, i]
            for k in range(i + 1, n):
                acc -= U[i, k] * S[r, k]
            S[r, i] = acc
    for i in range(n):
        dd[i] = S[i, i]
    # N = triu(S, 1) / d (0 where d == 0), stored in work
    for i in range(n):
        for j in range(n):
            if j > i and d[j] > 0.0:
                work[i, j] = S[i, j] / d[j]
            else:
                work[i, j] = 0.0
    # dU = U N
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(i, j):
                acc += U[i, k] * work[k, j]
            dU[i, j] = acc


# ---------------------------------------------------------------------------------------
# The filter: Algorithm 1 (+ Algorithm 2 when sens)
# ---------------------------------------------------------------------------------------
@njit(inline="always", nogil=True, error_model="numpy")
def _factor_inputs(Pi0, Q, R, z, U, d, U_Q, d_Q, U_R, d_R):
    """The UD factors of Pi0, Q (may be singular) and R into (U, d), (U_Q, d_Q), (U_R, d_R),
    and whether the series is free of infinities: the kernel status (_OK or the failure)."""
    if not _ud_factor(Pi0, U, d, False):
        return _BAD_PI0
    if not _ud_factor(Q, U_Q, d_Q, True):
        return _BAD_Q
    if not _ud_factor(R, U_R, d_R, False):
        return _BAD_R
    for t in range(z.shape[0]):
        for j in range(z.shape[1]):
            if math.isinf(z[t, j]):
                return _NONFINITE
    return _OK


@njit(inline="always", nogil=True, error_model="numpy")
def _constant_blocks(n, m, q, Gamma, U_Q, U_R, d_R, GUQ, URD):
    """The blocks of the pre-array (eq. 12) that no step changes: GUQ = Gamma U_Q, URD = U_R D_R."""
    for r in range(n):
        for c in range(q):
            acc = 0.0
            for k in range(c + 1):
                acc += Gamma[r, k] * U_Q[k, c]
            GUQ[r, c] = acc
    for r in range(m):
        for c in range(m):
            URD[r, c] = U_R[r, c] * d_R[c]


@njit(inline="always", nogil=True, error_model="numpy")
def _initial_estimate(n, x0bar, U, d, zhat):
    """zhat0 = (U D)^-1 x0bar by back substitution (U unit upper)."""
    for r in range(n - 1, -1, -1):
        acc = x0bar[r]
        for k in range(r + 1, n):
            acc -= U[r, k] * d[k] * zhat[k]
        zhat[r] = acc / (U[r, r] * d[r])


@njit(inline="always", nogil=True, error_model="numpy")
def _input_derivatives(n, m, q, p, Gamma, dGamma, dQ, dR, dx0bar, dPi0, U, d, U_Q, d_Q, U_R, d_R, zhat):
    """Algorithm 2, steps 1-4: the derivatives of the UD factors of Pi0, Q, R, whether Q or
    R depends on each parameter (their blocks of dA and dD_w vanish otherwise), of the
    constant blocks GUQ = Gamma U_Q, URD = U_R D_R and of zhat0 = (U D)^-1 x0bar:
    (dU, dd, dd_Q, dU_R, dd_R, has_dQ, has_dR, dGUQ, dURD, dzhat), p >= 1 rows each."""
    pmax = max(p, 1)
    dU = np.zeros((pmax, n, n))
    dd = np.zeros((pmax, n))
    dU_Q = np.zeros((pmax, q, q))
    dd_Q = np.zeros((pmax, q))
    dU_R = np.zeros((pmax, m, m))
    dd_R = np.zeros((pmax, m))
    wn = np.empty((n, n))
    wq = np.empty((q, q))
    wm = np.empty((m, m))
    has_dQ = np.zeros(pmax, dtype=np.bool_)
    has_dR = np.zeros(pmax, dtype=np.bool_)
    for i in range(p):
        _ud_derivative(U, d, dPi0[i], dU[i], dd[i], wn)
        _ud_derivative(U_Q, d_Q, dQ[i], dU_Q[i], dd_Q[i], wq)
        _ud_derivative(U_R, d_R, dR[i], dU_R[i], dd_R[i], wm)
        for r in range(q):
            for c in range(q):
                if dQ[i, r, c] != 0.0:
                    has_dQ[i] = True
        for r in range(m):
            for c in range(m):
                if dR[i, r, c] != 0.0:
                    has_dR[i] = True
    dGUQ = np.zeros((pmax, n, q))  # dGamma U_Q + Gamma dU_Q
    for i in range(p):
        for r in range(n):
            for c in range(q):
                acc = 0.0
                for k in range(q):
                    acc += dGamma[i, r, k] * U_Q[k, c] + Gamma[r, k] * dU_Q[i, k, c]
                dGUQ[i, r, c] = acc
    dURD = np.zeros((pmax, m, m))
    for i in range(p):
        for r in range(m):
            for c in range(m):
                dURD[i, r, c] = dU_R[i, r, c] * d_R[c] + U_R[r, c] * dd_R[i, c]
    dzhat = np.zeros((pmax, n))
    rhs = np.empty(n)
    for i in range(p):
        for r in range(n):
            acc = 0.0
            for k in range(n):
                acc += (dU[i, r, k] * d[k] + U[r, k] * dd[i, k]) * zhat[k]
            rhs[r] = dx0bar[i, r] - acc
        for r in range(n - 1, -1, -1):
            acc = rhs[r]
            for k in range(r + 1, n):
                acc -= U[r, k] * d[k] * dzhat[i, k]
            dzhat[i, r] = acc / (U[r, r] * d[r])
    return dU, dd, dd_Q, dU_R, dd_R, has_dQ, has_dR, dGUQ, dURD, dzhat


@njit(inline="always", nogil=True, error_model="numpy")
def _filter_core(
    n, m, q, p,
    Phi, Gamma, H, Q, R, x0bar, Pi0,
    dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0,
    z, g, U_P_all, D_P_all, b_all, D_B_all, U_B_all, dg, db_all, dD_B_all,
):
    """One pass; the sizes are arguments so that a wrapper with constant sizes gets a
    specialised (unrolled) copy after inlining."""
    N = z.shape[0]
    kmax = 1 + n + m
    cmax = q + n + m

    # -- UD of Pi0, Q, R and their derivatives (Algorithm 2, steps 1-4) ------------------
    U = np.empty((n, n))
    d = np.empty(n)
    U_Q = np.empty((q, q))
    d_Q = np.empty(q)
    U_R = np.empty((m, m))
    d_R = np.empty(m)
    status = _factor_inputs(Pi0, Q, R, z, U, d, U_Q, d_Q, U_R, d_R)
    if status != _OK:
        return status
    # -- constant blocks, zhat0 = (U D)^-1 x0bar, the derivatives of all three ------------
    GUQ = np.zeros((n, q))  # Gamma U_Q
    URD = np.empty((m, m))  # U_R D_R
    _constant_blocks(n, m, q, Gamma, U_Q, U_R, d_R, GUQ, URD)
    zhat = np.empty(n)
    _initial_estimate(n, x0bar, U, d, zhat)
    pmax = max(p, 1)
    dU, dd, dd_Q, dU_R, dd_R, has_dQ, has_dR, dGUQ, dURD, dzhat = _input_derivatives(
        n, m, q, p, Gamma, dGamma, dQ, dR, dx0bar, dPi0, U, d, U_Q, d_Q, U_R, d_R, zhat
    )

    # -- work arrays --------------------------------------------------------------------
    pre = np.zeros((kmax, cmax))
    w = np.zeros(cmax)
    A = np.zeros((kmax, kmax))  # A_dag
    dk = np.zeros(kmax)  # D_dag
    WBt = np.zeros((kmax, cmax))
    dpre = np.zeros((kmax, cmax))
    dw = np.zeros(cmax)
    T1 = np.zeros((kmax, kmax))
    Mx = np.zeros((kmax, kmax))
    dA = np.zeros((pmax, kmax, kmax))
    ddk = np.zeros((pmax, kmax))
    zbar = np.empty(m)
    dzbar = np.empty(m)
    tmp = np.empty(m)

    for t in range(N + 1):
        # store U_P[t], D_P[t], g[t] = U D zhat and dg[t] (eq. 13, 21)
        for r in range(n):
            D_P_all[t, r] = d[r]
            acc = 0.0
            for c in range(n):
                U_P_all[t, r, c] = U[r, c]
                acc += U[r, c] * d[c] * zhat[c]
            g[t, r] = acc
        for i in range(p):
            for r in range(n):
                acc = 0.0
                for c in range(n):
                    acc += (dU[i, r, c] * d[c] + U[r, c] * dd[i, c]) * zhat[c] + U[r, c] * d[c] * dzhat[i, c]
                dg[i, t, r] = acc
        if t == N:
            break

        # A missing sample keeps the full array size with zero measurement rows and
        # columns: MWGS then leaves them alone (D_dag = 0, no deflation) and the other
        # entries are computed with the same operations as the reduced array, plus exact
        # zeros. Constant sizes let the compiler unroll the loops.
        mo = m if math.isfinite(z[t, 0]) else 0
        k = kmax
        cols = cmax

        # -- pre-array (eq. 12) --------------------------------------------------------
        for r in range(k):
            for c in range(cols):
                pre[r, c] = 0.0
        for c in range(q):
            w[c] = d_Q[c]
        for c in range(n):
            w[q + c] = d[c]
            pre[0, q + c] = zhat[c]
        for c in range(m):
            w[q + n + c] = d_R[c]
        for r in range(n):
            for c in range(q):
                pre[1 + r, c] = GUQ[r, c]
            for c in range(n):
                acc = 0.0
                for e in range(c + 1):
                    acc += Phi[r, e] * U[e, c]
                pre[1 + r, q + c] = acc
        if mo:
            # zbar = (U_R D_R)^-1 z
            for r in range(m - 1, -1, -1):
                acc = z[t, r]
                for e in range(r + 1, m):
                    acc -= URD[r, e] * zbar[e]
                zbar[r] = acc / URD[r, r]
            for c in range(m):
                pre[0, q + n + c] = -zbar[c]
            for r in range(m):
                for c in range(n):
                    acc = 0.0
                    for e in range(c + 1):
                        acc += H[r, e] * U[e, c]
                    pre[1 + n + r, q + c] = acc
                for c in range(m):
                    pre[1 + n + r, q + n + c] = U_R[r, c]

        # -- MWGS of the rows, last to first (aqf.mwgs.mwgs) ---------------------------
        for r in range(k):
            for c in range(k):
                A[r, c] = 1.0 if r == c else 0.0
        for j in range(k - 1, -1, -1):
            for c in range(cols):
                WBt[j, c] = w[c] * pre[j, c]
            acc = 0.0
            for c in range(cols):
                acc += pre[j, c] * WBt[j, c]
            dk[j] = acc
            if j == 0:
                break
            if acc > 0.0:
                for i2 in range(j):
                    s = 0.0
                    for c in range(cols):
                        s += pre[i2, c] * WBt[j, c]
                    coef = s / acc
                    A[i2, j] = coef
                    for c in range(cols):
                        pre[i2, c] -= coef * pre[j, c]
        # pre now holds B^T (k x cols), WBt = B^T D_w (row j computed when row j was final)

        # -- derivative (aqf.mwgs.mwgs_derivative) ------------------------------------
        for i in range(p):
            for r in range(k):
                for c in range(cols):
                    dpre[r, c] = 0.0
            for c in range(q):
                dw[c] = dd_Q[i, c]
            for c in range(n):
                dw[q + c] = dd[i, c]
                dpre[0, q + c] = dzhat[i, c]
            for c in range(m):
                dw[q + n + c] = dd_R[i, c]
            for r in range(n):
                for c in range(q):
                    dpre[1 + r, c] = dGUQ[i, r, c]
                for c in range(n):
                    # U unit upper, dU strictly upper triangular
                    acc = dPhi[i, r, c]
                    for e in range(c):
                        acc += dPhi[i, r, e] * U[e, c] + Phi[r, e] * dU[i, e, c]
                    dpre[1 + r, q + c] = acc
            if mo:
                # dzbar = -(U_R D_R)^-1 d(U_R D_R) zbar
                for r in range(m):
                    acc = 0.0
                    for e in range(m):
                        acc += dURD[i, r, e] * zbar[e]
                    tmp[r] = acc
                for r in range(m - 1, -1, -1):
                    acc = tmp[r]
                    for e in range(r + 1, m):
                        acc -= URD[r, e] * dzbar[e]
                    dzbar[r] = acc / URD[r, r]
                for c in range(m):
                    dpre[0, q + n + c] = dzbar[c]  # -(-dzbar)
                for r in range(m):
                    for c in range(n):
                        acc = dH[i, r, c]
                        for e in range(c):
                            acc += dH[i, r, e] * U[e, c] + H[r, e] * dU[i, e, c]
                        dpre[1 + n + r, q + c] = acc
                    for c in range(m):
                        dpre[1 + n + r, q + n + c] = dU_R[i, r, c]
            # T1 = dA^T D_w B  (k x k), then X^T = A_dag^-1 T1 in place
            # zero blocks of dA^T: row 0 and the H rows have none in the Q columns, the
            # Phi rows none in the R columns
            for r in range(k):
                e0 = 0 if (r >= 1 and r <= n) else q
                e1 = q + n if (r >= 1 and r <= n) else cols
                for c in range(k):
                    acc = 0.0
                    for e in range(e0, e1):
                        acc += dpre[r, e] * WBt[c, e]
                    T1[r, c] = acc
            for r in range(k - 2, -1, -1):
                for e in range(r + 1, k):
                    a = A[r, e]
                    for c in range(k):
                        T1[r, c] -= a * T1[e, c]
            # M = triu(X^T,1) + triu(X,1) + triu(Y,1), Y = B^T dD_w B; scaled by 1/D_dag
            for r in range(k):
                for c in range(k):
                    Mx[r, c] = 0.0
            y0 = 0 if has_dQ[i] else q
            y1 = cols if (has_dR[i] and mo) else q + n
            for r in range(k):
                for c in range(r, k):
                    acc = 0.0
                    for e in range(y0, y1):
                        acc += pre[r, e] * dw[e] * pre[c, e]
                    if c == r:
                        ddk[i, r] = 2.0 * T1[r, r] + acc
                    else:
                        Mx[r, c] = (T1[r, c] + T1[c, r] + acc) / dk[c]
            # dA_dag = A_dag M (strictly upper)
            for r in range(k):
                for c in range(k):
                    acc = 0.0
                    for e in range(r, c):
                        acc += A[r, e] * Mx[e, c]
                    dA[i, r, c] = acc

        # -- read off the blocks (docs/method.md section 4.3) --------------------------------------
        if mo:
            for c in range(m):
                b_all[t, c] = -A[0, 1 + n + c]
                D_B_all[t, c] = dk[1 + n + c]
                for e in range(m):
                    U_B_all[t, c, e] = A[1 + n + c, 1 + n + e]
            for i in range(p):
                for c in range(m):
                    db_all[i, t, c] = -dA[i, 0, 1 + n + c]
                    dD_B_all[i, t, c] = ddk[i, 1 + n + c]
        else:  # no innovation at a missing sample
            for c in range(m):
                b_all[t, c] = np.nan
                D_B_all[t, c] = np.nan
                for e in range(m):
                    U_B_all[t, c, e] = np.nan
            for i in range(p):
                for c in range(m):
                    db_all[i, t, c] = np.nan
                    dD_B_all[i, t, c] = np.nan
        for r in range(n):
            zhat[r] = A[0, 1 + r]
            d[r] = dk[1 + r]
            for c in range(n):
                U[r, c] = A[1 + r, 1 + c]
        for i in range(p):
            for r in range(n):
                dzhat[i, r] = dA[i, 0, 1 + r]
                dd[i, r] = ddk[i, 1 + r]
                for c in range(n):
                    dU[i, r, c] = dA[i, 1 + r, 1 + c]
    return _OK


@njit(cache=True, nogil=True, error_model="numpy")
def _filter_kernel(
    Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0,
    z, sens, g, U_P_all, D_P_all, b_all, D_B_all, U_B_all, dg, db_all, dD_B_all,
):
    """Any sizes."""
    p = dPhi.shape[0] if sens else 0
    return _filter_core(
        Phi.shape[0], H.shape[0], Gamma.shape[1], p,
        Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0,
        z, g, U_P_all, D_P_all, b_all, D_B_all, U_B_all, dg, db_all, dD_B_all,
    )


@njit(cache=True, nogil=True, error_model="numpy")
def _filter_kernel_4112(
    Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0,
    z, g, U_P_all, D_P_all, b_all, D_B_all, U_B_all, dg, db_all, dD_B_all,
):
    """n = 4, m = 1, q = 1, p = 2 with sensitivities (the 4dDRCM): constant sizes."""
    return _filter_core(
        4, 1, 1, 2,
        Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0,
        z, g, U_P_all, D_P_all, b_all, D_B_all, U_B_all, dg, db_all, dD_B_all,
    )


@njit(cache=True, nogil=True, error_model="numpy")
def _filter_kernel_4113(
    Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0,
    z, g, U_P_all, D_P_all, b_all, D_B_all, U_B_all, dg, db_all, dD_B_all,
):
    """n = 4, m = 1, q = 1, p = 3 with sensitivities (the 4dDRCM with R estimated): constant sizes."""
    return _filter_core(
        4, 1, 1, 3,
        Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0,
        z, g, U_P_all, D_P_all, b_all, D_B_all, U_B_all, dg, db_all, dD_B_all,
    )


@njit(cache=True, nogil=True, error_model="numpy")
def _filter_kernel_411(
    Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0,
    z, g, U_P_all, D_P_all, b_all, D_B_all, U_B_all, dg, db_all, dD_B_all,
):
    """n = 4, m = 1, q = 1 without sensitivities (the 4dDRCM): constant sizes."""
    return _filter_core(
        4, 1, 1, 0,
        Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0,
        z, g, U_P_all, D_P_all, b_all, D_B_all, U_B_all, dg, db_all, dD_B_all,
    )


def _f64(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def kernel_covers(z: np.ndarray) -> bool:
    """Whether the compiled kernel handles the series z (N, m): no partially missing sample."""
    if z.ndim != 2:
        return False
    if z.shape[1] == 1:
        return True
    fin = np.isfinite(z)
    return bool(np.all(fin.all(axis=1) | ~fin.any(axis=1)))


def kernel_inputs(system) -> tuple[np.ndarray, ...]:
    """The 14 arrays of ``system`` as the kernels take them (float64, C order), in the
    order Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0."""
    S = system
    return (
        _f64(S.Phi), _f64(S.Gamma), _f64(S.H), _f64(S.Q), _f64(S.R), _f64(S.x0bar), _f64(S.Pi0),
        _f64(S.dPhi), _f64(S.dGamma), _f64(S.dH), _f64(S.dQ), _f64(S.dR), _f64(S.dx0bar), _f64(S.dPi0),
    )


def ud_filter_fast(system, z, *, sensitivities: bool = True, inputs: tuple | None = None) -> UDFilterRun:
    """Algorithm 1 (and 2 with ``sensitivities``) by the compiled kernel.

    Same contract and results as :func:`aqf.udfilter.ud_filter` (to rounding, ~1e-13).
    ``inputs``: :func:`kernel_inputs` of ``system`` when the caller has them already.
    """
    S = system
    z = np.asarray(z, dtype=np.float64)
    if z.ndim != 2 or not kernel_covers(z):
        return ud_filter(S, z, sensitivities=sensitivities)
    z = np.ascontiguousarray(z)
    N, m = z.shape
    mats = kernel_inputs(S) if inputs is None else inputs
    n, q, p = mats[0].shape[0], mats[1].shape[1], mats[7].shape[0]
    sens = bool(sensitivities and p > 0)
    g = np.empty((N + 1, n))
    U_P_all = np.empty((N + 1, n, n))
    D_P_all = np.empty((N + 1, n))
    b_all = np.empty((N, m))  # the kernel writes NaN at missing samples
    D_B_all = np.empty((N, m))
    U_B_all = np.empty((N, m, m))
    if sens:
        dg = np.empty((p, N + 1, n))
        db_all = np.empty((p, N, m))
        dD_B_all = np.empty((p, N, m))
    else:
        dg = np.empty((0, N + 1, n))
        db_all = dD_B_all = np.empty((0, N, m))
    if n == 4 and m == 1 and q == 1 and (p in (2, 3) or not sens):
        kern = (_filter_kernel_4112 if p == 2 else _filter_kernel_4113) if sens else _filter_kernel_411
        status = kern(*mats, z, g, U_P_all, D_P_all, b_all, D_B_all, U_B_all, dg, db_all, dD_B_all)
    else:
        status = _filter_kernel(*mats, z, sens, g, U_P_all, D_P_all, b_all, D_B_all, U_B_all, dg, db_all, dD_B_all)
    if status != _OK:
        # the reference raises the matching error (not positive definite, non-finite input)
        return ud_filter(S, z, sensitivities=sensitivities)
    if not sens:
        dg = db_all = dD_B_all = None
    return UDFilterRun(g, U_P_all, D_P_all, b_all, D_B_all, U_B_all, dg, db_all, dD_B_all)


@njit(cache=True, nogil=True, error_model="numpy")
def _observability_derivative(Phi, W, dPhi, dH, rows_j, rows_k, dW):
    """dW*/dtheta_i by the product rule (aqf.observability.observability_matrix_derivative)."""
    p = dW.shape[0]
    nr, n = W.shape
    for i in range(p):
        for r in range(nr):
            if rows_k[r] == 0:
                for c in range(n):
                    dW[i, r, c] = dH[i, rows_j[r], c]
            else:
                for c in range(n):
                    a1 = 0.0
                    a2 = 0.0
                    for e in range(n):
                        a1 += dW[i, r - 1, e] * Phi[e, c]
                        a2 += W[r - 1, e] * dPhi[i, e, c]
                    dW[i, r, c] = a1 + a2


@njit(cache=True, nogil=True, error_model="numpy")
def _window_residuals(z, rows_j, rows_k, g, dg, W, dW, burn_in, eps, deps):
    """eps[t, r] = z[t + k_r, j_r] - (W g[t])_r and deps = -(dW g + W dg) (eq. 15, 21).

    NaN where the window component is missing (or t < burn_in); returns the number of
    components present. The formulas of aqf.functional.window_residuals_reference.
    """
    T, nr = eps.shape
    n = W.shape[1]
    p = deps.shape[0]
    present = 0
    for t in range(T):
        for r in range(nr):
            acc = 0.0
            for c in range(n):
                acc += g[t, c] * W[r, c]
            e = z[t + rows_k[r], rows_j[r]] - acc
            if t < burn_in:
                e = np.nan
            eps[t, r] = e
            fin = math.isfinite(e)
            if fin:
                present += 1
            for i in range(p):
                if fin:
                    a1 = 0.0
                    a2 = 0.0
                    for c in range(n):
                        a1 += g[t, c] * dW[i, r, c]
                        a2 += dg[i, t, c] * W[r, c]
                    deps[i, t, r] = -(a1 + a2)
                else:
                    deps[i, t, r] = np.nan
    return present


_ROWS_CACHE: dict = {}


def _rows_arrays(rows):
    out = _ROWS_CACHE.get(rows)
    if out is None:
        arr = np.asarray(rows, dtype=np.int64).reshape(len(rows), 2)
        out = (np.ascontiguousarray(arr[:, 0]), np.ascontiguousarray(arr[:, 1]), int(arr[:, 1].max()) + 1)
        if len(_ROWS_CACHE) < 64:
            _ROWS_CACHE[rows] = out
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _staircase(Phi, H, rows_j, rows_k, rtol, basis, last):
    """The orthogonal staircase of aqf.observability.staircase_reference, compiled.

    Row r of W* (eq. 7) is h_j (k = 0) or Phi^T applied to the last basis vector of its
    chain; twice classical Gram-Schmidt against the basis so far; the row is dependent
    when its orthogonal part is not > rtol times its length. Returns (the first dependent
    row or -1, that row's relative part).
    """
    n = Phi.shape[0]
    nr = rows_j.shape[0]
    v = np.empty(n)
    c = np.empty(nr)
    for r in range(nr):
        j = rows_j[r]
        for i in range(n):
            if rows_k[r] == 0:
                v[i] = H[j, i]
            else:
                acc = 0.0
                for e in range(n):
                    acc += Phi[e, i] * last[j, e]
                v[i] = acc
        length = 0.0
        for i in range(n):
            length += v[i] * v[i]
        length = math.sqrt(length)
        for _ in range(2):
            for b in range(r):
                acc = 0.0
                for i in range(n):
                    acc += basis[b, i] * v[i]
                c[b] = acc
            for i in range(n):
                acc = 0.0
                for b in range(r):
                    acc += basis[b, i] * c[b]
                v[i] -= acc
        part = 0.0
        for i in range(n):
            part += v[i] * v[i]
        part = math.sqrt(part)
        if not part > rtol * length:
            return r, (part / length if length > 0 else 0.0)
        for i in range(n):
            last[j, i] = v[i] / part
            basis[r, i] = last[j, i]
    return -1, 0.0


def staircase(Phi, H, rows, rtol: float) -> tuple[int, float]:
    """(first dependent row of W* or -1, its relative orthogonal part), by :func:`_staircase`."""
    rows_j, rows_k, _ = _rows_arrays(rows)
    Phi, H = _f64(Phi), _f64(H)
    n = Phi.shape[0]
    return _staircase(Phi, H, rows_j, rows_k, float(rtol), np.empty((rows_j.shape[0], n)), np.empty((H.shape[0], n)))


def observability_derivative(system, structure, W) -> np.ndarray:
    """dW*/dtheta, (p, n, n), of ``system`` with W* = ``W``, compiled (the product rule
    of :func:`aqf.observability.observability_matrix_derivative`)."""
    rows_j, rows_k, _ = _rows_arrays(structure.rows)
    W = _f64(W)
    dW = np.empty((system.dPhi.shape[0], rows_j.shape[0], W.shape[1]))
    _observability_derivative(_f64(system.Phi), W, _f64(system.dPhi), _f64(system.dH), rows_j, rows_k, dW)
    return dW


def window_residuals(z, structure, g, dg, W, burn_in=0, *, system=None, dW=None):
    """The AQF window residuals (eq. 15, 18, 21), compiled: ``(eps, deps, present)``.

    The contract of :func:`aqf.functional.window_residuals_reference` (the numpy
    reference, parameters and results there), the same sums in the same order: ``eps``
    (T, n), ``deps`` (p, T, n) or None without ``dg``, ``present`` the number of finite
    components of ``eps``; T = N - s + 1. With ``dg`` given, dW*/dtheta is computed here
    from ``system`` (the product rule of :func:`aqf.observability.observability_matrix_derivative`),
    unless the caller gives it as ``dW`` (:func:`observability_derivative`).
    """
    rows_j, rows_k, s = _rows_arrays(structure.rows)
    T = z.shape[0] - s + 1
    nr = rows_j.shape[0]
    W = np.ascontiguousarray(W, dtype=np.float64)
    eps = np.empty((T, nr))
    if dg is None:
        deps_out = np.empty((0, T, nr))
        dg_in = np.empty((0, T, g.shape[1]))
        dW_in = np.empty((0, nr, g.shape[1]))
    else:
        deps_out = np.empty((dg.shape[0], T, nr))
        dg_in = np.ascontiguousarray(dg, dtype=np.float64)
        dW_in = observability_derivative(system, structure, W) if dW is None else _f64(dW)
    present = _window_residuals(
        np.ascontiguousarray(z, dtype=np.float64), rows_j, rows_k,
        np.ascontiguousarray(g, dtype=np.float64), dg_in, W, dW_in, int(burn_in), eps, deps_out,
    )
    return eps, (None if dg is None else deps_out), int(present)


# ---------------------------------------------------------------------------------------
# The public value/gradient calls in one compiled call (aqf.functional)
# ---------------------------------------------------------------------------------------
# aqf.aqf_value_and_gradient, aqf.aqf_value and aqf.loglikelihood of a 4dDRCM-size model
# (n = 4, m = q = 1, p = 2 or 3) run the filter kernel above, the window kernel and the
# sums in one call on flat arrays prepared once per theta: a handful of arguments for
# numba to dispatch instead of 34, no output arrays to allocate in Python, and only a
# float and a fresh gradient returned. The sums run in the order of the lockstep kernels
# (aqf._lockstep): sequentially over the present components, t then r.
_LOG_2PI = math.log(2.0 * math.pi)
#: Entries of the flat arrays of :func:`pack_system` (+ this per parameter) and :func:`pack_observability`.
_SYSTEM_SIZE = 16 + 4 + 4 + 1 + 1 + 4 + 16
_OBSERVABILITY_SIZE = 16


def pack_system(inputs: tuple) -> np.ndarray | None:
    """The :func:`kernel_inputs` of a 4dDRCM-size system (n = 4, m = q = 1, p = 2 or 3) as
    one flat float64 array for :func:`public_aqf_pass` and :func:`public_loglikelihood_pass`;
    None for other sizes (the public calls then take the wrappers above)."""
    Phi, Gamma, H, dPhi = inputs[0], inputs[1], inputs[2], inputs[7]
    if Phi.shape != (4, 4) or Gamma.shape != (4, 1) or H.shape != (1, 4) or dPhi.shape[0] not in (2, 3):
        return None
    return np.concatenate([a.reshape(-1) for a in inputs])


def pack_observability(W: np.ndarray, dW: np.ndarray) -> np.ndarray:
    """W* (4, 4) and dW*/dtheta (p, 4, 4) as one flat float64 array for :func:`public_aqf_pass`."""
    return np.concatenate((_f64(W).reshape(-1), _f64(dW).reshape(-1)))


@njit(inline="always", nogil=True, error_model="numpy")
def _unpack_system(packed):
    """The 14 arrays of :func:`pack_system`, as views, and p."""
    p = (packed.shape[0] - _SYSTEM_SIZE) // _SYSTEM_SIZE
    Phi = packed[0:16].reshape((4, 4))
    Gamma = packed[16:20].reshape((4, 1))
    H = packed[20:24].reshape((1, 4))
    Q = packed[24:25].reshape((1, 1))
    R = packed[25:26].reshape((1, 1))
    x0bar = packed[26:30]
    Pi0 = packed[30:46].reshape((4, 4))
    o = _SYSTEM_SIZE
    dPhi = packed[o : o + 16 * p].reshape((p, 4, 4))
    o += 16 * p
    dGamma = packed[o : o + 4 * p].reshape((p, 4, 1))
    o += 4 * p
    dH = packed[o : o + 4 * p].reshape((p, 1, 4))
    o += 4 * p
    dQ = packed[o : o + p].reshape((p, 1, 1))
    o += p
    dR = packed[o : o + p].reshape((p, 1, 1))
    o += p
    dx0bar = packed[o : o + 4 * p].reshape((p, 4))
    o += 4 * p
    dPi0 = packed[o : o + 16 * p].reshape((p, 4, 4))
    return p, Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0


@njit(inline="always", nogil=True, error_model="numpy")
def _public_filter(packed, z, sens, g, dg, b_all, D_B_all, db_all, dD_B_all):
    """One pass of the 4dDRCM-size kernel over z into the given arrays (the rest are scratch)."""
    p, Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0 = _unpack_system(packed)
    N = z.shape[0]
    U_P_all = np.empty((N + 1, 4, 4))
    D_P_all = np.empty((N + 1, 4))
    U_B_all = np.empty((N, 1, 1))
    if not sens:
        return _filter_kernel_411(
            Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0,
            z, g, U_P_all, D_P_all, b_all, D_B_all, U_B_all, dg, db_all, dD_B_all,
        )
    if p == 2:
        return _filter_kernel_4112(
            Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0,
            z, g, U_P_all, D_P_all, b_all, D_B_all, U_B_all, dg, db_all, dD_B_all,
        )
    return _filter_kernel_4113(
        Phi, Gamma, H, Q, R, x0bar, Pi0, dPhi, dGamma, dH, dQ, dR, dx0bar, dPi0,
        z, g, U_P_all, D_P_all, b_all, D_B_all, U_B_all, dg, db_all, dD_B_all,
    )


@njit(inline="always", nogil=True, error_model="numpy")
def _aqf_sums(eps, deps, n_windows, grad):
    """J = sum eps^2 / (2 N') (eq. 17) and dJ/dtheta_i = sum eps deps_i / N' (eq. 20) into
    grad (its length the parameters to sum), summed sequentially over the present
    components, t then r; returns J. Shared by the public pass and the full lanes
    (aqf._lockstep)."""
    T, nr = eps.shape
    ps = grad.shape[0]
    for i in range(ps):
        grad[i] = 0.0
    ss = 0.0
    for t in range(T):
        for r in range(nr):
            e = eps[t, r]
            if math.isfinite(e):
                ss += e * e
                for i in range(ps):
                    grad[i] += e * deps[i, t, r]
    for i in range(ps):
        grad[i] /= n_windows
    return ss / (2.0 * n_windows)


@njit(inline="always", nogil=True, error_model="numpy")
def _likelihood_sums(b, D_B, db, dD_B, grad):
    """(n_obs, log L) and d log L / dtheta into grad (its length the parameters to sum):
    the terms of aqf.functional.loglikelihood_from_run summed sequentially over the
    measured components in sample order. Shared by the public pass and the lanes of
    aqf._lockstep."""
    N, m = b.shape
    ps = grad.shape[0]
    for i in range(ps):
        grad[i] = 0.0
    ll = 0.0
    n_obs = 0
    for t in range(N):
        for j in range(m):
            bb = b[t, j]
            if math.isfinite(bb):
                D = D_B[t, j]
                n_obs += 1
                ll += _LOG_2PI + math.log(D) + D * bb * bb
                for i in range(ps):
                    grad[i] += dD_B[i, t, j] / D + 2.0 * D * bb * db[i, t, j] + bb * bb * dD_B[i, t, j]
    for i in range(ps):
        grad[i] *= -0.5
    return n_obs, -0.5 * ll


@njit(cache=True, nogil=True, error_model="numpy")
def _public_aqf_pass(packed, observed, z, rows_j, rows_k, burn_in, sens):
    """(status, present, J, dJ) of the AQF (eq. 17, 20) at the system of ``packed``."""
    N = z.shape[0]
    p = (packed.shape[0] - _SYSTEM_SIZE) // _SYSTEM_SIZE
    ps = p if sens else 0
    g = np.empty((N + 1, 4))
    dg = np.empty((ps, N + 1, 4))
    status = _public_filter(
        packed, z, sens, g, dg, np.empty((N, 1)), np.empty((N, 1)), np.empty((ps, N, 1)), np.empty((ps, N, 1))
    )
    grad = np.zeros(ps)
    if status != _OK:
        return status, 0, 0.0, grad
    nr = rows_j.shape[0]
    T = N - (np.max(rows_k) + 1) + 1
    W = observed[0:_OBSERVABILITY_SIZE].reshape((4, 4))
    dW = observed[_OBSERVABILITY_SIZE : _OBSERVABILITY_SIZE * (1 + ps)].reshape((ps, 4, 4))
    eps = np.empty((T, nr))
    deps = np.empty((ps, T, nr))
    present = _window_residuals(z, rows_j, rows_k, g, dg, W, dW, burn_in, eps, deps)
    return status, present, _aqf_sums(eps, deps, present / nr, grad), grad


@njit(cache=True, nogil=True, error_model="numpy")
def _public_loglikelihood_pass(packed, z, sens):
    """(status, n_obs, log L, d log L / dtheta) at the system of ``packed`` (aqf.functional.loglikelihood_from_run)."""
    N = z.shape[0]
    p = (packed.shape[0] - _SYSTEM_SIZE) // _SYSTEM_SIZE
    ps = p if sens else 0
    b = np.empty((N, 1))
    D_B = np.empty((N, 1))
    db = np.empty((ps, N, 1))
    dD_B = np.empty((ps, N, 1))
    status = _public_filter(packed, z, sens, np.empty((N + 1, 4)), np.empty((ps, N + 1, 4)), b, D_B, db, dD_B)
    grad = np.zeros(ps)
    if status != _OK:
        return status, 0, 0.0, grad
    n_obs, ll = _likelihood_sums(b, D_B, db, dD_B, grad)
    return status, n_obs, ll, grad


_F64 = np.dtype(np.float64)


def _as_kernel_series(z: np.ndarray) -> np.ndarray | None:
    """z (N, 1) as the one type the public passes are compiled for (float64, C order,
    writeable): a problem's own series as it is, another layout copied; None if not (N, 1)."""
    if z.ndim != 2 or z.shape[1] != 1:
        return None
    flags = z.flags
    if z.dtype is _F64 and flags.c_contiguous and flags.writeable:
        return z
    return np.array(z, dtype=np.float64, order="C")


def public_aqf_pass(packed, observed, z, rows, burn_in: int, sensitivities: bool):
    """``(J, dJ/dtheta or None)`` of the AQF (eq. 17, 20) in one compiled call, or None.

    ``packed``: :func:`pack_system` of S(theta); ``observed``: :func:`pack_observability`
    of its W* and dW*/dtheta; ``z`` the problem's (N, 1) series; ``rows`` the structure's
    rows. The filter and window kernels of :func:`ud_filter_fast` and
    :func:`window_residuals`, so eps and deps are theirs bit for bit; J and dJ are summed
    sequentially over the present components (aqf.functional.AqfResiduals sums the same
    terms by BLAS). None where the wrappers must run instead (a failed factorisation, no
    window present, a series not (N, 1)): they raise the error.
    """
    z = _as_kernel_series(z)
    if z is None:
        return None
    rows_j, rows_k, _ = _rows_arrays(rows)
    status, present, value, grad = _public_aqf_pass(packed, observed, z, rows_j, rows_k, int(burn_in), bool(sensitivities))
    if status != _OK or present == 0:
        return None
    return value, (grad if sensitivities else None)


def public_loglikelihood_pass(packed, z, sensitivities: bool):
    """``(log L, gradient or None, n_obs)`` in one compiled call, or None (see :func:`public_aqf_pass`).

    The filter kernel of :func:`ud_filter_fast`; the terms of
    :func:`aqf.functional.loglikelihood_from_run` summed sequentially over the measured samples.
    """
    z = _as_kernel_series(z)
    if z is None:
        return None
    status, n_obs, value, grad = _public_loglikelihood_pass(packed, z, bool(sensitivities))
    if status != _OK:
        return None
    return value, (grad if sensitivities else None), int(n_obs)
