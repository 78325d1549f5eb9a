"""A conventional Kalman filter with the Rauch-Tung-Striebel fixed-interval smoother.

Written from the textbook recursions (Rauch, Tung, Striebel, AIAA J. 3(8), 1965), without
any code of :mod:`aqf`; the covariance form with explicit inverses, in float64 (numpy)
or in extended precision (mpmath, ``dps`` digits)::

    filter:   B = H P H^T + R,  K = P H^T B^-1,
              x[t|t] = g + K (z - H g),  P[t|t] = P - K B K^T,
              g+ = Phi x[t|t],  P+ = Phi P[t|t] Phi^T + Gamma Q Gamma^T
    smoother: J = P[t|t] Phi^T P[t+1|t]^-1,
              x[t|N] = x[t|t] + J (x[t+1|N] - g[t+1]),
              P[t|N] = P[t|t] + J (P[t+1|N] - P[t+1|t]) J^T

A sample updates with its observed components (H, R restricted to them); a sample with
none skips the update. ``joint_covariance`` chains the cross-covariances
P[t, s|N] = J[t] ... J[s-1] P[s|N] (float64).
"""

from __future__ import annotations

import mpmath
import numpy as np
from mpmath import mp


def _float_ops():
    mat = lambda a: np.array(a, dtype=float, ndmin=2)  # noqa: E731
    return mat, np.linalg.inv, lambda a: np.array(a, dtype=float)


def _mp_ops(dps):
    mp.dps = dps

    def mat(a):
        a = np.array(a, dtype=float, ndmin=2)
        return mpmath.matrix([[mpmath.mpf(float(v)) for v in row] for row in a])

    return mat, mpmath.inverse, lambda a: np.array(a.tolist(), dtype=float)


def _passes(S, z, dps):
    """Forward filter and backward RTS pass; returns the lists the smoother builds."""
    mat, inv, out = _float_ops() if dps is None else _mp_ops(dps)
    z = np.asarray(z, dtype=float).reshape(len(z), -1)
    Phi, GQG = mat(S.Phi), mat(S.Gamma @ S.Q @ S.Gamma.T)
    g, P = mat(S.x0bar.reshape(-1, 1)), mat(S.Pi0)
    xf, Pf, gp, Pp = [], [], [], []
    for zt in z:
        gp.append(g), Pp.append(P)
        o = np.isfinite(zt)
        if o.any():
            H, R = mat(S.H[o]), mat(S.R[np.ix_(o, o)])
            B = H * P * H.T + R if dps else H @ P @ H.T + R
            K = P * H.T * inv(B) if dps else P @ H.T @ inv(B)
            x1 = g + K * (mat(zt[o].reshape(-1, 1)) - H * g) if dps else g + K @ (zt[o].reshape(-1, 1) - H @ g)
            P1 = P - K * B * K.T if dps else P - K @ B @ K.T
        else:
            x1, P1 = g, P
        xf.append(x1), Pf.append(P1)
        g, P = (Phi * x1, Phi * P1 * Phi.T + GQG) if dps else (Phi @ x1, Phi @ P1 @ Phi.T + GQG)
    N = len(z)
    xs, Ps, Js = [None] * N, [None] * N, [None] * N
    xs[-1], Ps[-1] = xf[-1], Pf[-1]
    for t in range(N - 2, -1, -1):
        if dps:
            J = Pf[t] * Phi.T * inv(Pp[t + 1])
            xs[t] = xf[t] + J * (xs[t + 1] - gp[t + 1])
            Ps[t] = Pf[t] + J * (Ps[t + 1] - Pp[t + 1]) * J.T
        else:
            J = Pf[t] @ Phi.T @ inv(Pp[t + 1])
            xs[t] = xf[t] + J @ (xs[t + 1] - gp[t + 1])
            Ps[t] = Pf[t] + J @ (Ps[t + 1] - Pp[t + 1]) @ J.T
        Js[t] = J
    return xs, Ps, Js, out


def rts_smoother(S, z, *, dps: int | None = None):
    """Smoothed states (N, n) and covariances (N, n, n) of z (N,) or (N, m) for the LqgSystem S.

    ``dps=None`` computes in float64; an integer, in mpmath with that many digits.
    """
    xs, Ps, _, out = _passes(S, z, dps)
    return np.array([out(x).reshape(-1) for x in xs]), np.array([out(p) for p in Ps])


def joint_covariance(S, z, c):
    """(N, N) Cov(c^T x[t], c^T x[s] | z) for all t, s (float64)."""
    _, Ps, Js, _ = _passes(S, z, None)
    N = len(Ps)
    C = np.empty((N, N))
    for s in range(N):
        M = Ps[s]
        C[s, s] = c @ M @ c
        for t in range(s - 1, -1, -1):
            M = Js[t] @ M  # P[t, s|N]
            C[t, s] = C[s, t] = c @ M @ c
    return C
