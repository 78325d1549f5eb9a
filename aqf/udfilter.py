"""The extended orthogonalized UD filter (Algorithm 1) and its adaptive version (Algorithm 2).

One MWGS array step per sample propagates the UD factors of the a priori covariance,
P[t] = U_P D_P U_P^T, and zhat[t] = (U_P D_P)^{-1} g[t], where g[t] = E[x[t] | z[0..t-1]]
is the one-step predictor of eq. 2. The adaptive filter differentiates every array step
with respect to theta (``mwgs_derivative``) and so carries dU_P, dD_P, dzhat without any
Riccati differentiation. The whitened innovations b[t] = (U_B D_B)^{-1} r[t] and the
factors D_B of B[t] = R + H P H^T come out of the same step and give the likelihood.

This is the readable numpy reference. :func:`aqf._kernels.ud_filter_fast` is the same
filter compiled (it returns the same :class:`UDFilterRun`, to rounding), and the one
switch between the two is :mod:`aqf.backend`: every filter pass goes through
:func:`aqf.functional.run_filter`, which runs this code under
:func:`aqf.backend.use_reference` and the kernel otherwise. A change to the filter is
made here first and then mirrored in the kernel; ``tests/test_kernels.py`` holds the two
to agreement.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.linalg import solve_triangular

from .lqg import LqgSystem
from .mwgs import mwgs, mwgs_derivative
from .ud import ud_factor, ud_factor_derivative

__all__ = ["UDFilterRun", "ud_filter"]


class UDFilterRun(NamedTuple):
    """The a priori estimates and the innovations of one pass over z[0..N-1].

    Shapes (N samples, n states, m outputs, p parameters). Where z[t] is missing the
    innovation arrays hold NaN at t.
    """

    g: np.ndarray
    """(N+1, n) g[t] = E[x[t] | z[0..t-1]], g[0] = x0bar (eq. 2, eq. 13)."""
    U: np.ndarray
    """(N+1, n, n) U_P[t]."""
    d: np.ndarray
    """(N+1, n) D_P[t]."""
    b: np.ndarray
    """(N, m) whitened innovations (U_B D_B)^{-1} r[t]."""
    d_B: np.ndarray
    """(N, m) D_B[t] of B[t] = U_B D_B U_B^T."""
    U_B: np.ndarray
    """(N, m, m) U_B[t]."""
    dg: np.ndarray | None
    """(p, N+1, n) dg[t]/dtheta_i (Algorithm 2), or None."""
    db: np.ndarray | None
    """(p, N, m)."""
    dd_B: np.ndarray | None
    """(p, N, m)."""


def _ud_with_derivative(M: np.ndarray, dM: np.ndarray, name: str, allow_singular: bool = False):
    U, d = ud_factor(M, name=name, allow_singular=allow_singular)
    dU, dd = ud_factor_derivative(U, d, dM)
    return U, d, dU, dd


def ud_filter(system: LqgSystem, z: np.ndarray, *, sensitivities: bool = True) -> UDFilterRun:
    """Run Algorithm 1 (and Algorithm 2 when ``sensitivities``) over the series.

    Parameters
    ----------
    system : LqgSystem
        S(theta) with its derivatives.
    z : (N, m) array
        Measurements; NaN marks a missing component (time update only for the whole
        sample when all are missing; the observed components otherwise).
    sensitivities : bool
        Also propagate the derivatives (Algorithm 2).

    Returns
    -------
    UDFilterRun

    Notes
    -----
    Pre-array (eq. 12), k = 1 + n + m rows, q + n + m columns, weights diag(D_Q, D_P, D_R)::

        [ 0         | zhat^T  | -zbar^T ]      zbar = (U_R D_R)^{-1} z
        [ Gamma U_Q | Phi U_P | 0       ]
        [ 0         | H U_P   | U_R     ]

    After MWGS: A_dag[0, 1:1+n] = zhat[t+1]^T, A_dag[1:1+n, 1:1+n] = U_P[t+1],
    D_dag[1:1+n] = D_P[t+1], A_dag[0, 1+n:] = -b[t]^T, A_dag[1+n:, 1+n:] = U_B,
    D_dag[1+n:] = D_B (docs/method.md section 4.3).
    """
    S = system
    N = z.shape[0]
    n, m, q, p = S.n, S.m, S.q, S.p
    sens = sensitivities and p > 0

    # Algorithm 2, steps 1-4: UD factors of Pi0, Q, R and their derivatives
    U_Pi, d_Pi, dU_Pi, dd_Pi = _ud_with_derivative(S.Pi0, S.dPi0, "Pi0")
    U_Q, d_Q, dU_Q, dd_Q = _ud_with_derivative(S.Q, S.dQ, "Q", allow_singular=True)

    g = np.empty((N + 1, n))
    U_P_all = np.empty((N + 1, n, n))
    D_P_all = np.empty((N + 1, n))
    b_all = np.full((N, m), np.nan)
    D_B_all = np.full((N, m), np.nan)
    U_B_all = np.full((N, m, m), np.nan)
    dg = np.empty((p, N + 1, n)) if sens else None
    db_all = np.full((p, N, m), np.nan) if sens else None
    dD_B_all = np.full((p, N, m), np.nan) if sens else None

    U, d = U_Pi, d_Pi
    UD = U * d
    zhat = solve_triangular(UD, S.x0bar, lower=False)  # zhat0 = (U D)^-1 x0bar
    if sens:
        dU, dd = dU_Pi, dd_Pi
        # dzhat0 = (U D)^-1 [dx0bar - d(U D) zhat0]
        dzhat = np.stack(
            [solve_triangular(UD, S.dx0bar[i] - (dU[i] * d + U * dd[i]) @ zhat, lower=False) for i in range(p)]
        )

    r_cache: dict[tuple[bool, ...], tuple] = {}

    for t in range(N + 1):
        U_P_all[t], D_P_all[t] = U, d
        g[t] = (U * d) @ zhat  # g = U_P D_P zhat, eq. 13
        if sens:
            for i in range(p):
                dg[i, t] = (dU[i] * d + U * dd[i]) @ zhat + (U * d) @ dzhat[i]  # eq. 21 without the sign
        if t == N:
            break

        obs = np.isfinite(z[t])
        mo = int(obs.sum())
        key = tuple(obs)
        if mo and key not in r_cache:
            Ro = S.R[np.ix_(obs, obs)]
            dRo = S.dR[:, obs][:, :, obs]
            r_cache[key] = _ud_with_derivative(Ro, dRo, "R")
        k, cols = 1 + n + mo, q + n + mo
        pre = np.zeros((k, cols))
        w = np.empty(cols)
        w[:q], w[q : q + n] = d_Q, d
        pre[0, q : q + n] = zhat
        pre[1 : 1 + n, :q] = S.Gamma @ U_Q
        pre[1 : 1 + n, q : q + n] = S.Phi @ U
        if mo:
            U_R, d_R, dU_R, dd_R = r_cache[key]
            zo = z[t, obs]
            URD = U_R * d_R
            zbar = solve_triangular(URD, zo, lower=False)
            Ho = S.H[obs]
            w[q + n :] = d_R
            pre[0, q + n :] = -zbar
            pre[1 + n :, q : q + n] = Ho @ U
            pre[1 + n :, q + n :] = U_R
        res = mwgs(pre, w)
        A_dag, d_dag = res.A_dag, res.d_dag

        if sens:
            dpre = np.zeros((p, k, cols))
            dw = np.zeros((p, cols))
            for i in range(p):
                dw[i, :q], dw[i, q : q + n] = dd_Q[i], dd[i]
                dpre[i, 0, q : q + n] = dzhat[i]
                dpre[i, 1 : 1 + n, :q] = S.dGamma[i] @ U_Q + S.Gamma @ dU_Q[i]
                dpre[i, 1 : 1 + n, q : q + n] = S.dPhi[i] @ U + S.Phi @ dU[i]
                if mo:
                    # d zbar = -(U_R D_R)^-1 d(U_R D_R) zbar
                    dzbar = -solve_triangular(URD, (dU_R[i] * d_R + U_R * dd_R[i]) @ zbar, lower=False)
                    dw[i, q + n :] = dd_R[i]
                    dpre[i, 0, q + n :] = -dzbar
                    dpre[i, 1 + n :, q : q + n] = S.dH[i][obs] @ U + Ho @ dU[i]
                    dpre[i, 1 + n :, q + n :] = dU_R[i]
            dres = mwgs_derivative(res, dpre, w, dw)

        if mo:
            idx = np.flatnonzero(obs)
            b_all[t, idx] = -A_dag[0, 1 + n :]
            D_B_all[t, idx] = d_dag[1 + n :]
            U_B_all[t][np.ix_(idx, idx)] = A_dag[1 + n :, 1 + n :]
            if sens:
                db_all[:, t, idx] = -dres.dA_dag[:, 0, 1 + n :]
                dD_B_all[:, t, idx] = dres.dd_dag[:, 1 + n :]

        zhat = A_dag[0, 1 : 1 + n].copy()
        U = A_dag[1 : 1 + n, 1 : 1 + n].copy()
        d = d_dag[1 : 1 + n].copy()
        if sens:
            dzhat = dres.dA_dag[:, 0, 1 : 1 + n].copy()
            dU = dres.dA_dag[:, 1 : 1 + n, 1 : 1 + n].copy()
            dd = dres.dd_dag[:, 1 : 1 + n].copy()

    return UDFilterRun(g, U_P_all, D_P_all, b_all, D_B_all, U_B_all, dg, db_all, dD_B_all)
