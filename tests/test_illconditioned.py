"""An ill-conditioned measurement update where the conventional Kalman filter breaks down
and the UD filter (Algorithm 1) does not.

Source: M. S. Grewal and A. P. Andrews, "Kalman Filtering: Theory and Practice Using
MATLAB" (2nd ed., Wiley 2001), Chapter 6 "Implementation Methods", Section 6.2 on
roundoff, the ill-conditioned measurement example (numbered Example 6.2 in some
printings; the construction goes back to Dyer and McReynolds' square-root filtering):
    n = 3, measurement sensitivity H = [[1, 1, 1], [1, 1, 1 + delta]], P0 = I_3,
    R = delta^2 I_2, with delta^2 < eps_roundoff < delta,
so that in machine precision H P0 H^T + R rounds to the singular [[3, 3+d], [3+d, 3+2d]]
and the conventional update either fails to invert B or produces a covariance that is
not positive semidefinite. The n = 2 variant H = [[1, 1], [1, 1 + delta]] is the same
construction and is tested too.

Here: Phi = I, no process noise (Gamma = 0), one update with z = 0; the exact a
posteriori covariance is computed in 50-digit mpmath.

Measured (float64, numpy LAPACK): n = 3, delta = 1e-8: conventional P has eigenvalue
-4.6e-4 and max error 0.22; UD filter D = (5.0e-17, 0.5, 0.5), error 3.5e-9.
n = 2, delta = 3e-9: conventional eigenvalue -8.2e-7, error 0.11; UD error 1.6e-9.
For delta = 1e-9 numpy reports B singular (LinAlgError) in the conventional filter.
"""

from __future__ import annotations

import mpmath
import numpy as np
import pytest
from mpmath import mp

import aqf
from aqf.kalman import kalman_predictor
from aqf.lqg import LqgSystem
from tolerances import MP_DPS

EPS = np.finfo(float).eps


def _system(n: int, delta: float) -> LqgSystem:
    H = np.ones((2, n))
    H[1, -1] += delta
    p = 1  # one dummy parameter; all derivatives zero
    return LqgSystem(
        Phi=np.eye(n), Gamma=np.zeros((n, 1)), H=H, Q=np.eye(1), R=delta**2 * np.eye(2),
        x0bar=np.zeros(n), Pi0=np.eye(n),
        dPhi=np.zeros((p, n, n)), dGamma=np.zeros((p, n, 1)), dH=np.zeros((p, 2, n)),
        dQ=np.zeros((p, 1, 1)), dR=np.zeros((p, 2, 2)), dx0bar=np.zeros((p, n)), dPi0=np.zeros((p, n, n)),
    )  # fmt: skip


def _exact_posterior(n: int, delta: float) -> np.ndarray:
    """P1 = P0 - P0 H^T (H P0 H^T + R)^-1 H P0 in 50 digits (Phi = I, Q = 0)."""
    mp.dps = MP_DPS
    d = mpmath.mpf(delta)
    H = mpmath.matrix(2, n)
    for j in range(n):
        H[0, j] = H[1, j] = 1
    H[1, n - 1] = 1 + d
    B = H * H.T + d**2 * mpmath.eye(2)
    P = mpmath.eye(n) - H.T * mpmath.inverse(B) * H
    return np.array(P.tolist(), dtype=float)


CASES = [(3, 1e-8), (3, 3e-9), (3, 1e-9), (2, 3e-9), (2, 1e-9), (2, 1e-8)]


@pytest.mark.parametrize("n,delta", CASES)
def test_conventional_kf_breaks_ud_filter_does_not(n, delta):
    assert delta**2 < EPS < delta  # the book's condition
    S = _system(n, delta)
    z = np.zeros((1, 2))
    exact = _exact_posterior(n, delta)

    # conventional filter: B singular to working precision, or P1 not PSD / far off
    try:
        P_kf = kalman_predictor(S, z, sensitivities=False).P[1]
    except np.linalg.LinAlgError:
        kf_broken = True
    else:
        min_eig = np.linalg.eigvalsh(P_kf)[0]
        kf_broken = min_eig < -1e-12 or np.max(np.abs(P_kf - exact)) > 1e-3 or not np.all(np.isfinite(P_kf))
    assert kf_broken, "the conventional Kalman filter was expected to lose positive definiteness"

    # UD filter: D > 0, U unit upper, and U D U^T close to the exact posterior
    run = aqf.ud_filter(S, z, sensitivities=False)
    U, d = run.U[1], run.d[1]
    assert np.all(d > 0)
    assert np.all(np.diag(U) == 1.0) and np.all(np.tril(U, -1) == 0.0)
    P_ud = (U * d) @ U.T
    assert np.max(np.abs(P_ud - exact)) < 1e-6  # measured <= 2.1e-8 over these cases
    assert np.all(np.isfinite(run.g))


def test_ud_filter_stays_positive_over_repeated_updates():
    """Ten repetitions of the ill-conditioned update: D stays positive throughout."""
    S = _system(3, 1e-8)
    run = aqf.ud_filter(S, np.zeros((10, 2)), sensitivities=False)
    assert np.all(run.d > 0)
    P = np.einsum("tij,tj,tkj->tik", run.U, run.d, run.U)
    assert np.all(np.linalg.eigvalsh(P)[:, 0] > -1e-15)
