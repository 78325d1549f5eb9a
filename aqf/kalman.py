"""The conventional Kalman predictor of eq. 2 with forward sensitivities.

This is the textbook recursion with the Riccati equation differentiated term by term.
It is the independent baseline against which the UD filter (Algorithms 1-2) is tested,
and it is public for users who want it. In the original coordinates it is as accurate as the UD filter on the 4dDRCM at
theta0 = (1e-4, 1e-4); what loses accuracy there is any filter run in the standard
observable (DSOM) coordinates, where cond(W) ~ 1e8 (docs/method.md section 3.4). The UD filter
keeps D > 0 where the conventional covariance update loses definiteness (the
ill-conditioned example of the tests).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .lqg import LqgSystem

__all__ = ["KalmanRun", "kalman_predictor"]


class KalmanRun(NamedTuple):
    """Shapes: N samples, n states, m outputs, p parameters; NaN where z[t] is missing."""

    g: np.ndarray
    """(N+1, n) a priori estimates g[t]."""
    P: np.ndarray
    """(N+1, n, n) a priori covariances P[t]."""
    r: np.ndarray
    """(N, m) innovations r[t] = z[t] - H g[t]."""
    B: np.ndarray
    """(N, m, m) innovation covariances B[t] = R + H P[t] H^T."""
    dg: np.ndarray | None
    """(p, N+1, n)."""
    dP: np.ndarray | None
    """(p, N+1, n, n)."""
    dr: np.ndarray | None
    """(p, N, m)."""
    dB: np.ndarray | None
    """(p, N, m, m)."""


def kalman_predictor(system: LqgSystem, z: np.ndarray, *, sensitivities: bool = True) -> KalmanRun:
    """Run eq. 2 (and its theta-derivative) over z (N, m); a sample with any NaN is skipped.

    r = z - H g,  B = R + H P H^T,  K = Phi P H^T B^-1,
    g+ = Phi g + K r,  P+ = Phi P Phi^T + Gamma Q Gamma^T - K B K^T.
    """
    S = system
    N = z.shape[0]
    n, m, p = S.n, S.m, S.p
    sens = sensitivities and p > 0
    g = np.empty((N + 1, n))
    P = np.empty((N + 1, n, n))
    r_all = np.full((N, m), np.nan)
    B_all = np.full((N, m, m), np.nan)
    dg = np.empty((p, N + 1, n)) if sens else None
    dP = np.empty((p, N + 1, n, n)) if sens else None
    dr_all = np.full((p, N, m), np.nan) if sens else None
    dB_all = np.full((p, N, m, m), np.nan) if sens else None

    gt, Pt = S.x0bar.astype(float), S.Pi0.astype(float)
    GQG = S.Gamma @ S.Q @ S.Gamma.T
    if sens:
        dgt, dPt = S.dx0bar.astype(float), S.dPi0.astype(float)
        dGQG = np.stack(
            [
                S.dGamma[i] @ S.Q @ S.Gamma.T + S.Gamma @ S.dQ[i] @ S.Gamma.T + S.Gamma @ S.Q @ S.dGamma[i].T
                for i in range(p)
            ]
        )
    for t in range(N + 1):
        g[t], P[t] = gt, Pt
        if sens:
            dg[:, t], dP[:, t] = dgt, dPt
        if t == N:
            break
        g_next = S.Phi @ gt
        P_next = S.Phi @ Pt @ S.Phi.T + GQG
        if sens:
            dg_next = np.stack([S.dPhi[i] @ gt + S.Phi @ dgt[i] for i in range(p)])
            dP_next = np.stack(
                [
                    S.dPhi[i] @ Pt @ S.Phi.T + S.Phi @ dPt[i] @ S.Phi.T + S.Phi @ Pt @ S.dPhi[i].T + dGQG[i]
                    for i in range(p)
                ]
            )
        if np.all(np.isfinite(z[t])):
            r = z[t] - S.H @ gt  # r = z - H g, eq. 2
            B = S.R + S.H @ Pt @ S.H.T  # B = R + H P H^T, eq. 2
            PHt = Pt @ S.H.T
            K = np.linalg.solve(B, (S.Phi @ PHt).T).T  # K = Phi P H^T B^-1 (B symmetric)
            g_next = g_next + K @ r
            P_next = P_next - K @ B @ K.T
            r_all[t], B_all[t] = r, B
            if sens:
                for i in range(p):
                    dr = -S.dH[i] @ gt - S.H @ dgt[i]
                    dB = S.dR[i] + S.dH[i] @ PHt + S.H @ dPt[i] @ S.H.T + PHt.T @ S.dH[i].T
                    dnum = S.dPhi[i] @ PHt + S.Phi @ dPt[i] @ S.H.T + S.Phi @ Pt @ S.dH[i].T
                    dK = np.linalg.solve(B, (dnum - K @ dB).T).T
                    dg_next[i] += dK @ r + K @ dr
                    dP_next[i] -= dK @ B @ K.T + K @ dB @ K.T + K @ B @ dK.T
                    dr_all[i, t], dB_all[i, t] = dr, dB
        gt, Pt = g_next, 0.5 * (P_next + P_next.T)
        if sens:
            dgt, dPt = dg_next, 0.5 * (dP_next + np.swapaxes(dP_next, 1, 2))
    return KalmanRun(g, P, r_all, B_all, dg, dP, dr_all, dB_all)
