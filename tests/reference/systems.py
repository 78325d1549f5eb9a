"""Test systems and finite-difference helpers shared by the numerical tests.

``random_system(rng, theta, ...)`` builds an LQG system that depends affinely / through
products on theta, with its exact derivatives, so the filters can be differentiated by
finite differences of the *same* function of theta. All randomness comes from a
``numpy.random.default_rng`` passed in (seeded by the caller).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aqf.lqg import LqgSystem


def random_spd(rng: np.random.Generator, n: int, log10_cond: float = 3.0) -> np.ndarray:
    """A random SPD matrix with condition number 10**log10_cond (random eigenvectors)."""
    Qm, _ = np.linalg.qr(rng.standard_normal((n, n)))
    ev = 10.0 ** np.linspace(0.0, -log10_cond, n) if n > 1 else np.ones(1)
    ev = rng.permutation(ev)
    P = (Qm * ev) @ Qm.T
    return 0.5 * (P + P.T)


@dataclass(frozen=True)
class RandomFamily:
    """theta -> LqgSystem with exact derivatives; the pieces are fixed random arrays.

    Phi = Phi0 + sum_i theta_i Phi_i                 (scaled to spectral radius < 1)
    Gamma = G0 + sum_i theta_i G_i,  H = H0 + sum_i theta_i H_i
    Q = LQ LQ^T + qI, R = LR LR^T + rI, Pi0 = LP LP^T + I/2 with L* = L*0 + sum theta_i L*_i
    x0bar = x0 + sum_i theta_i x_i
    """

    Phi: np.ndarray  # (p+1, n, n)
    G: np.ndarray  # (p+1, n, q)
    H: np.ndarray  # (p+1, m, n)
    LQ: np.ndarray  # (p+1, q, q)
    LR: np.ndarray  # (p+1, m, m)
    LP: np.ndarray  # (p+1, n, n)
    x0: np.ndarray  # (p+1, n)

    @property
    def p(self) -> int:
        return self.Phi.shape[0] - 1

    @staticmethod
    def _lin(A, theta):
        return A[0] + np.tensordot(theta, A[1:], axes=1)

    @staticmethod
    def _sq(L, dL, theta, floor):
        Lt = RandomFamily._lin(L, theta)
        M = Lt @ Lt.T + floor * np.eye(Lt.shape[0])
        dM = np.stack([dL[i] @ Lt.T + Lt @ dL[i].T for i in range(dL.shape[0])])
        return M, dM

    def system(self, theta) -> LqgSystem:
        theta = np.asarray(theta, dtype=float)
        Q, dQ = self._sq(self.LQ, self.LQ[1:], theta, 0.1)
        R, dR = self._sq(self.LR, self.LR[1:], theta, 0.1)
        Pi0, dPi0 = self._sq(self.LP, self.LP[1:], theta, 0.5)
        return LqgSystem(
            Phi=self._lin(self.Phi, theta),
            Gamma=self._lin(self.G, theta),
            H=self._lin(self.H, theta),
            Q=Q,
            R=R,
            x0bar=self._lin(self.x0, theta),
            Pi0=Pi0,
            dPhi=self.Phi[1:].copy(),
            dGamma=self.G[1:].copy(),
            dH=self.H[1:].copy(),
            dQ=dQ,
            dR=dR,
            dx0bar=self.x0[1:].copy(),
            dPi0=dPi0,
        )


def random_family(rng: np.random.Generator, n: int, m: int, q: int, p: int) -> RandomFamily:
    """A random parametrised family; theta near 0 keeps Phi stable (radius ~ 0.9)."""
    Phi0 = rng.standard_normal((n, n))
    Phi0 *= 0.9 / max(np.max(np.abs(np.linalg.eigvals(Phi0))), 1e-12)
    Phi = np.concatenate([Phi0[None], 0.1 * rng.standard_normal((p, n, n))])
    return RandomFamily(
        Phi=Phi,
        G=rng.standard_normal((p + 1, n, q)) * np.r_[1.0, [0.3] * p][:, None, None],
        H=rng.standard_normal((p + 1, m, n)) * np.r_[1.0, [0.3] * p][:, None, None],
        LQ=rng.standard_normal((p + 1, q, q)) * np.r_[1.0, [0.3] * p][:, None, None],
        LR=rng.standard_normal((p + 1, m, m)) * np.r_[1.0, [0.3] * p][:, None, None],
        LP=rng.standard_normal((p + 1, n, n)) * np.r_[1.0, [0.3] * p][:, None, None],
        x0=rng.standard_normal((p + 1, n)),
    )


def simulate_system(rng: np.random.Generator, S: LqgSystem, N: int) -> np.ndarray:
    """z (N, m) from S with x[0] ~ N(x0bar, Pi0)."""
    x = S.x0bar + np.linalg.cholesky(S.Pi0) @ rng.standard_normal(S.n)
    LQ, LR = np.linalg.cholesky(S.Q), np.linalg.cholesky(S.R)
    z = np.empty((N, S.m))
    for t in range(N):
        z[t] = S.H @ x + LR @ rng.standard_normal(S.m)
        x = S.Phi @ x + S.Gamma @ (LQ @ rng.standard_normal(S.q))
    return z


def central_difference(f, x: np.ndarray, i: int, h: float) -> np.ndarray:
    """(f(x + h e_i) - f(x - h e_i)) / 2h, error O(h^2)."""
    xp, xm = np.array(x, dtype=float), np.array(x, dtype=float)
    xp[i] += h
    xm[i] -= h
    return (np.asarray(f(xp)) - np.asarray(f(xm))) / (2.0 * h)


def richardson(f, x: np.ndarray, i: int, h: float) -> np.ndarray:
    """Richardson-extrapolated central difference (4 D(h/2) - D(h)) / 3, error O(h^4)."""
    return (4.0 * central_difference(f, x, i, h / 2.0) - central_difference(f, x, i, h)) / 3.0


def rel_err(a, b, floor: float = 0.0) -> float:
    """max |a - b| / max(|b|_max, floor): a normwise relative error."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = max(float(np.max(np.abs(b))) if b.size else 0.0, floor)
    return float(np.max(np.abs(a - b))) / scale if scale > 0 else float(np.max(np.abs(a - b)))


def ud_covariances(run) -> np.ndarray:
    """P[t] = U D U^T for every t of a UD filter run."""
    return np.einsum("tij,tj,tkj->tik", run.U, run.d, run.U)


def obs_matrix_single_output(S: LqgSystem, s: int):
    """W = [H; H Phi; ...; H Phi^(s-1)] and dW by d(Phi^k) = sum_j Phi^j dPhi Phi^(k-1-j)
    (m = 1; written independently of aqf.observability)."""
    H = S.H[0]
    pw = [np.linalg.matrix_power(S.Phi, k) for k in range(s)]
    W = np.stack([H @ pw[k] for k in range(s)])
    dW = np.zeros((S.p, s, S.n))
    for i in range(S.p):
        for k in range(s):
            dW[i, k] = S.dH[i][0] @ pw[k] + sum(H @ pw[j] @ S.dPhi[i] @ pw[k - 1 - j] for j in range(k))
    return W, dW


def aqf_from_kalman(S: LqgSystem, z: np.ndarray, s: int = 4):
    """J and dJ from the conventional KF with forward sensitivities (aqf.kalman), window by
    window with explicit loops (eq. 15, 17, 20, 21); a component on a missing sample is
    dropped and N' = components present / s. Single output."""
    from aqf.kalman import kalman_predictor

    kr = kalman_predictor(S, z)
    W, dW = obs_matrix_single_output(S, s)
    N = z.shape[0]
    total, present = 0.0, 0
    grad = np.zeros(S.p)
    for t in range(N - s + 1):
        for k in range(s):
            if not np.isfinite(z[t + k, 0]):
                continue
            e = z[t + k, 0] - W[k] @ kr.g[t]
            total += e * e
            present += 1
            for i in range(S.p):
                grad[i] += e * -(dW[i, k] @ kr.g[t] + W[k] @ kr.dg[i, t])
    nw = present / s
    return total / (2 * nw), grad / nw


def _append_zero(a: np.ndarray) -> np.ndarray:
    """A derivative stack (p, ...) with one more, zero, parameter."""
    return np.concatenate([a, np.zeros((1,) + a.shape[1:])])


@dataclass(frozen=True)
class FreeNoise:
    """A single-output model family with the measurement-noise variance R appended to theta.

    theta = (theta_base..., R): R replaces ``base.R``, dR/dR = 1 and no other matrix
    depends on R. Written independently of the library's own noise parameter
    (``aqf.Drcm4(R="estimate")``), so the tests can compare the two. Only what the
    filters and :func:`aqf.prepare` use is provided.
    """

    base: object

    @property
    def param_names(self):
        return tuple(self.base.param_names) + ("R",)

    @property
    def observability_indices(self):
        return self.base.observability_indices

    noise_parameter = None  # no innovation condition: these tests look at the plain AQF

    def system(self, theta) -> LqgSystem:
        theta = np.asarray(theta, dtype=float)
        S = self.base.system(theta[:-1])
        dR = np.zeros((S.p + 1, 1, 1))
        dR[-1, 0, 0] = 1.0
        return LqgSystem(
            Phi=S.Phi, Gamma=S.Gamma, H=S.H, Q=S.Q, R=np.array([[theta[-1]]]), x0bar=S.x0bar, Pi0=S.Pi0,
            dPhi=_append_zero(S.dPhi), dGamma=_append_zero(S.dGamma), dH=_append_zero(S.dH),
            dQ=_append_zero(S.dQ), dR=dR, dx0bar=_append_zero(S.dx0bar), dPi0=_append_zero(S.dPi0),
        )  # fmt: skip

    def prior_for(self, purpose, z):
        return FreeNoise(self.base.prior_for(purpose, z))

    def default_bounds(self):
        return np.vstack([self.base.default_bounds(), [[1e-8, 1.0]]])

    def check_domain(self, theta, field="theta"):
        self.base.check_domain(np.asarray(theta)[:-1], field)
        if not theta[-1] > 0:
            raise ValueError(f"{field}: R must be > 0")

    def min_samples(self):
        return self.base.min_samples()


def free_noise_model(base) -> FreeNoise:
    """``base`` (e.g. an ``aqf.Drcm4``) with R as its last parameter."""
    return FreeNoise(base)
