"""The K-harmonic daily-rhythm model (with an optional drifting mean) in mpmath.

Written from the model's definition (docs/method.md and the aqf.models.drcm module
docstring), not from its code: the matrices are rebuilt from theta in extended precision,

    Phi = diag(Rot(omega tau), d, 1, Rot(2 omega tau), ..., Rot(K omega tau)),  d = exp(-lambda tau),
    Gamma = sigma sqrt(1 - d^2) e_3 (and drift sqrt(tau / 1440) e_4 as a second column),
    H = [1, ..., 1], Q = I, R = model.R,

with the derivatives with respect to (lambda, sigma[, drift]) by hand; the result is an
:class:`reference.mp_kalman.MpSystem` for :func:`reference.mp_kalman.mp_aqf` and
:func:`reference.mp_kalman.mp_loglik`.
"""

from __future__ import annotations

from mpmath import mp, mpf

from .mp_kalman import MpSystem, _zeros


def mp_drcm_system(model, theta, *, dps: int = 50) -> MpSystem:
    """``model`` an ``aqf.Drcm`` with its prior resolved; theta = (lambda, sigma[, drift])."""
    mp.dps = dps
    K, drift = int(model.harmonics), bool(model.drift)
    n, q = 2 * K + 2, 2 if drift else 1
    p = 3 if drift else 2
    lam, sig = mpf(float(theta[0])), mpf(float(theta[1]))
    tau, period = mpf(float(model.tau)), mpf(float(model.period))
    omega = 2 * mp.pi / period
    d = mp.exp(-lam * tau)
    root = mp.sqrt(1 - d * d)
    Phi = _zeros(n, n)
    pairs = [(0, 1)] + [(2 * k, 2 * k + 1) for k in range(2, K + 1)]
    for k, (i, j) in enumerate(pairs, start=1):
        c, s = mp.cos(k * omega * tau), mp.sin(k * omega * tau)
        Phi[i][i], Phi[i][j], Phi[j][i], Phi[j][j] = c, -s, s, c
    Phi[2][2], Phi[3][3] = d, mpf(1)
    Gamma = _zeros(n, q)
    Gamma[2][0] = sig * root
    dPhi = [_zeros(n, n) for _ in range(p)]
    dPhi[0][2][2] = -tau * d
    dGamma = [_zeros(n, q) for _ in range(p)]
    dGamma[0][2][0] = sig * tau * d * d / root
    dGamma[1][2][0] = root
    if drift:
        step = mp.sqrt(tau / 1440)
        Gamma[3][1] = mpf(float(theta[2])) * step
        dGamma[2][3][1] = step
    Pi0 = [[mpf(float(v)) for v in row] for row in model.Pi0]
    dPi0 = [_zeros(n, n) for _ in range(p)]
    if model.stationary_deviation:
        Pi0[2][2] = sig * sig
        dPi0[1][2][2] = 2 * sig
    Q = _zeros(q, q)
    for i in range(q):
        Q[i][i] = mpf(float(model.Q)) if i == 0 else mpf(1)
    zero = mpf(0)
    return MpSystem(
        Phi=Phi, Gamma=Gamma, H=[mpf(1)] * n, Q=Q, R=mpf(float(model.R)),
        x0bar=[mpf(float(v)) for v in model.x0bar], Pi0=Pi0, dPhi=dPhi, dGamma=dGamma,
        dH=[[zero] * n for _ in range(p)], dQ=[_zeros(q, q) for _ in range(p)], dR=[zero] * p,
        dx0bar=[[zero] * n for _ in range(p)], dPi0=dPi0,
    )  # fmt: skip
