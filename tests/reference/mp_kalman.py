"""Extended-precision (mpmath) reference: Kalman predictor, forward sensitivities, AQF.

Written from docs/method.md sections 1-7 only (no aqf code is called): the 4dDRCM matrices are
rebuilt from theta in mpmath (eq. 3-5), the predictor of eq. 2 is the textbook recursion

    r = z - H g,  B = R + H P H^T,  K = Phi P H^T / B,
    g+ = Phi g + K r,  P+ = Phi P Phi^T + Gamma Q Gamma^T - K B K^T,

and its theta-derivative is the term-by-term forward sensitivity of the same formulas
(including the Riccati recursion). The AQF (eq. 15, 17, 20, 21) is assembled from
W = [H; H Phi; H Phi^2; H Phi^3] in the original coordinates: eps[t] = Z_t - W g[t],
deps = -(dW g + W dg), J = 1/(2 N') sum |eps|^2, dJ = 1/N' sum eps^T deps.
A missing z[t] (NaN) skips the update; an AQF window component on a missing sample is
dropped and N' = (components present) / n (the convention of aqf/functional.py).

Only single-output systems (m = 1) are supported: B is a scalar, so no matrix inverse
is needed in extended precision. Matrices are plain lists of mpf (faster than
mpmath.matrix for n = 4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mpmath
from mpmath import mp, mpf

__all__ = ["MpSystem", "mp_drcm4_system", "mp_kalman", "mp_aqf", "mp_loglik", "mp_fd_gradient", "mp_aqf_fd_gradient"]


# ---- tiny dense linear algebra on lists of mpf ---------------------------------------
def _zeros(r, c):
    return [[mpf(0)] * c for _ in range(r)]


def _mm(A, B):
    Bt = list(zip(*B))
    return [[mpmath.fsum(a * b for a, b in zip(row, col)) for col in Bt] for row in A]


def _mv(A, x):
    return [mpmath.fsum(a * b for a, b in zip(row, x)) for row in A]


def _vm(x, A):  # row vector times matrix
    return [mpmath.fsum(x[i] * A[i][j] for i in range(len(x))) for j in range(len(A[0]))]


def _T(A):
    return [list(r) for r in zip(*A)]


def _add(*Ms):
    return [[mpmath.fsum(M[i][j] for M in Ms) for j in range(len(Ms[0][0]))] for i in range(len(Ms[0]))]


def _scale(a, M):
    return [[a * x for x in row] for row in M]


def _outer(x, y):
    return [[a * b for b in y] for a in x]


def _dot(x, y):
    return mpmath.fsum(a * b for a, b in zip(x, y))


@dataclass
class MpSystem:
    """x+ = Phi x + Gamma w, z = H x + v (single output); d* are lists over theta_i."""

    Phi: list
    Gamma: list  # (n, q)
    H: list  # (n,) the single row
    Q: list  # (q, q)
    R: mpf
    x0bar: list
    Pi0: list
    dPhi: list
    dGamma: list
    dH: list
    dQ: list
    dR: list
    dx0bar: list
    dPi0: list

    @property
    def n(self):
        return len(self.Phi)

    @property
    def p(self):
        return len(self.dPhi)


def mp_drcm4_system(model, theta, *, dps: int = 50) -> MpSystem:
    """The 4dDRCM of eq. 3-5 (docs/method.md section 2) in mpmath at theta = (lambda, sigma),
    or (lambda, sigma, R) when the measurement noise variance is a parameter (dR/dR = 1).

    ``model`` is an :class:`aqf.Drcm4` whose prior has been resolved (explicit x0bar and
    Pi0 in original coordinates); only its scalar settings and those two arrays are read
    (``model.R`` only when theta has two components). With ``stationary_deviation``
    Pi0[2, 2] = sigma^2. The float inputs (tau, period, R, Q, theta, x0bar, Pi0) are taken
    as exact binary numbers.
    """
    mp.dps = dps
    return _mp_drcm4_system_mp(model, [mpf(float(v)) for v in theta])


def _mp_drcm4_system_mp(model, th) -> MpSystem:
    """As :func:`mp_drcm4_system` with theta given as mpf (not rounded to float64)."""
    p = len(th)
    if p not in (2, 3):
        raise ValueError(f"theta must be (lambda, sigma) or (lambda, sigma, R), got {p} numbers")
    lam, sig = th[0], th[1]
    R = th[2] if p == 3 else mpf(float(model.R))
    tau, period = mpf(float(model.tau)), mpf(float(model.period))
    omega = 2 * mp.pi / period
    c, s = mp.cos(omega * tau), mp.sin(omega * tau)
    d = mp.exp(-lam * tau)
    root = mp.sqrt(1 - d * d)
    one, zero = mpf(1), mpf(0)
    Phi = [[c, -s, zero, zero], [s, c, zero, zero], [zero, zero, d, zero], [zero, zero, zero, one]]
    Gamma = [[zero], [zero], [sig * root], [zero]]
    H = [one, one, one, one]
    # derivatives: dd/dlambda = -tau d; d(root)/dlambda = tau d^2 / root
    dPhi = [_zeros(4, 4) for _ in range(p)]
    dPhi[0][2][2] = -tau * d
    dGamma = [_zeros(4, 1) for _ in range(p)]
    dGamma[0][2][0] = sig * tau * d * d / root
    dGamma[1][2][0] = root
    Pi0 = [[mpf(float(v)) for v in row] for row in model.Pi0]
    dPi0 = [_zeros(4, 4) for _ in range(p)]
    if model.stationary_deviation:
        Pi0[2][2] = sig * sig
        dPi0[1][2][2] = 2 * sig
    dR = [zero] * p
    if p == 3:
        dR[2] = one
    return MpSystem(
        Phi=Phi,
        Gamma=Gamma,
        H=H,
        Q=[[mpf(float(model.Q))]],
        R=R,
        x0bar=[mpf(float(v)) for v in model.x0bar],
        Pi0=Pi0,
        dPhi=dPhi,
        dGamma=dGamma,
        dH=[[zero] * 4 for _ in range(p)],
        dQ=[[[zero]] for _ in range(p)],
        dR=dR,
        dx0bar=[[zero] * 4 for _ in range(p)],
        dPi0=dPi0,
    )


def _is_missing(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def mp_kalman(S: MpSystem, z, *, sensitivities: bool = True):
    """Eq. 2 and its forward sensitivity in mpmath.

    Returns (g, dg, r, B, dr, dB): g[t] (N+1 lists), dg[i][t], and per t the innovation r,
    its variance B and their derivatives (None where z[t] is missing).
    """
    n, p = S.n, S.p
    Phi, PhiT, H = S.Phi, _T(S.Phi), S.H
    GQG = _mm(_mm(S.Gamma, S.Q), _T(S.Gamma))
    if sensitivities:
        dGQG = [
            _add(
                _mm(_mm(S.dGamma[i], S.Q), _T(S.Gamma)),
                _mm(_mm(S.Gamma, S.dQ[i]), _T(S.Gamma)),
                _mm(_mm(S.Gamma, S.Q), _T(S.dGamma[i])),
            )
            for i in range(p)
        ]
    g, P = list(S.x0bar), [row[:] for row in S.Pi0]
    dg = [list(v) for v in S.dx0bar] if sensitivities else None
    dP = [[row[:] for row in M] for M in S.dPi0] if sensitivities else None
    gs, dgs = [g], [[v] for v in dg] if sensitivities else None
    rs, Bs, drs, dBs = [], [], [], []
    for zt in z:
        zt = float(zt)
        g_new = _mv(Phi, g)
        P_new = _add(_mm(_mm(Phi, P), PhiT), GQG)
        if sensitivities:
            dg_new = [_add([_mv(S.dPhi[i], g)], [_mv(Phi, dg[i])])[0] for i in range(p)]
            dP_new = [
                _add(
                    _mm(_mm(S.dPhi[i], P), PhiT),
                    _mm(_mm(Phi, dP[i]), PhiT),
                    _mm(_mm(Phi, P), _T(S.dPhi[i])),
                    dGQG[i],
                )
                for i in range(p)
            ]
        if math.isnan(zt):
            rs.append(None), Bs.append(None), drs.append(None), dBs.append(None)
        else:
            PHt = _mv(P, H)  # P H^T
            B = S.R + _dot(H, PHt)
            r = mpf(zt) - _dot(H, g)
            num = _mv(Phi, PHt)  # Phi P H^T
            K = [k / B for k in num]
            g_new = [a + k * r for a, k in zip(g_new, K)]
            P_new = _add(P_new, _scale(-B, _outer(K, K)))
            rs.append(r), Bs.append(B)
            if sensitivities:
                dr_t, dB_t = [], []
                for i in range(p):
                    dr = -_dot(S.dH[i], g) - _dot(H, dg[i])
                    dB = S.dR[i] + 2 * _dot(S.dH[i], PHt) + _dot(H, _mv(dP[i], H))
                    dnum = [
                        a + b + c
                        for a, b, c in zip(_mv(S.dPhi[i], PHt), _mv(Phi, _mv(dP[i], H)), _mv(Phi, _mv(P, S.dH[i])))
                    ]
                    dK = [(dn - k * dB) / B for dn, k in zip(dnum, K)]
                    dg_new[i] = [a + dk * r + k * dr for a, dk, k in zip(dg_new[i], dK, K)]
                    # d(K B K^T) = dK B K^T + K dB K^T + K B dK^T
                    dKBK = _add(_scale(B, _outer(dK, K)), _scale(dB, _outer(K, K)), _scale(B, _outer(K, dK)))
                    dP_new[i] = _add(dP_new[i], _scale(-1, dKBK))
                    dr_t.append(dr), dB_t.append(dB)
                drs.append(dr_t), dBs.append(dB_t)
            else:
                drs.append(None), dBs.append(None)
        g, P = g_new, P_new
        gs.append(g)
        if sensitivities:
            dg, dP = dg_new, dP_new
            for i in range(p):
                dgs[i].append(dg[i])
    return gs, dgs, rs, Bs, drs, dBs


def _obs_matrix(S: MpSystem, s: int):
    rows = [list(S.H)]
    for _ in range(s - 1):
        rows.append(_vm(rows[-1], S.Phi))
    drows = []
    for i in range(S.p):
        dr = [list(S.dH[i])]
        for k in range(1, s):
            dr.append([a + b for a, b in zip(_vm(dr[-1], S.Phi), _vm(rows[k - 1], S.dPhi[i]))])
        drows.append(dr)
    return rows, drows


def mp_aqf(S: MpSystem, z, *, s: int = 4, gradient: bool = True):
    """J (eq. 17) and dJ/dtheta (eq. 20-21) in mpmath; returns (J, [dJ_i])."""
    N = len(z)
    gs, dgs, *_ = mp_kalman(S, z, sensitivities=gradient)
    W, dW = _obs_matrix(S, s)
    T = N - s + 1
    total, present = mpf(0), 0
    grad = [mpf(0)] * S.p
    for t in range(T):
        g = gs[t]
        for k in range(s):
            zk = float(z[t + k])
            if math.isnan(zk):
                continue
            e = mpf(zk) - _dot(W[k], g)
            total += e * e
            present += 1
            if gradient:
                for i in range(S.p):
                    de = -(_dot(dW[i][k], g) + _dot(W[k], dgs[i][t]))
                    grad[i] += e * de
    n_windows = mpf(present) / S.n
    return total / (2 * n_windows), [gi / n_windows for gi in grad]


def mp_loglik(S: MpSystem, z, *, gradient: bool = True):
    """Prediction-error log-likelihood -1/2 sum [log 2 pi + log B + r^2 / B] and its gradient."""
    _, _, rs, Bs, drs, dBs = mp_kalman(S, z, sensitivities=gradient)
    val = mpf(0)
    grad = [mpf(0)] * S.p
    for t, (r, B) in enumerate(zip(rs, Bs)):
        if r is None:
            continue
        val -= (mp.log(2 * mp.pi) + mp.log(B) + r * r / B) / 2
        if gradient:
            for i in range(S.p):
                dr, dB = drs[t][i], dBs[t][i]
                grad[i] -= (dB / B + 2 * r * dr / B - r * r * dB / (B * B)) / 2
    return val, grad


def mp_fd_gradient(model, theta, z, *, functional: str = "aqf", rel_step: float = 1e-15, dps: int = 50, s: int = 4):
    """Central differences of the mpmath J (``functional="aqf"``) or log L (``"loglik"``)
    with a tiny step (truncation O(h^2) ~ 1e-30).

    An independent check of the mpmath sensitivity recursion that uses only the value.
    The step is applied to the mpmath theta, not rounded to float64.
    """
    mp.dps = dps

    def value(th):
        S = _mp_drcm4_system_mp(model, th)
        if functional == "aqf":
            return mp_aqf(S, z, s=s, gradient=False)[0]
        return mp_loglik(S, z, gradient=False)[0]

    grad = []
    for i in range(len(theta)):
        vals = []
        for sign in (+1, -1):
            th = [mpf(float(v)) for v in theta]
            th[i] += sign * mpf(rel_step) * th[i]
            vals.append(value(th))
        grad.append((vals[0] - vals[1]) / (2 * mpf(rel_step) * mpf(float(theta[i]))))
    return grad


def mp_aqf_fd_gradient(model, theta, z, *, rel_step: float = 1e-15, dps: int = 50, s: int = 4):
    """:func:`mp_fd_gradient` of the AQF."""
    return mp_fd_gradient(model, theta, z, functional="aqf", rel_step=rel_step, dps=dps, s=s)
