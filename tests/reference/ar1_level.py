"""A second model family: an AR(1) deviation around a constant level, observed with noise.

State x = [x1, x2]: x1 an AR(1) with decay lambda (per minute) and stationary standard
deviation sigma, x2 the constant level. z = x1 + x2 + v, v ~ N(0, R). theta = [lambda,
sigma]. It is the 4dDRCM without its circadian pair (n = 2, one output, observability
index 2, AQF window s = 2), written only against :class:`aqf.lqg.ParametrisedModel`, so
that the tests show ``aqf.identify`` and ``aqf.estimate`` run on another family unchanged.

Prior: x1 ~ N(0, sigma^2) (stationary, Pi0 follows theta), x2 ~ N(level0, level_var)
with level0 the median of the first hour when not given, for every purpose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from aqf.errors import InputError, ParameterDomainError
from aqf.lqg import LqgSystem, Purpose, Rhythm, SearchPlan, StateReadout, check_theta

_LEVEL_WINDOW_MIN = 60.0


@dataclass(frozen=True)
class Ar1Level:
    """AR(1) + level, theta = [lambda, sigma].

    Parameters
    ----------
    tau : sampling interval (minutes).
    R : measurement noise variance.
    level0 : prior mean of the level; None: taken from the series by ``prior_for``.
    level_var : prior variance of the level.
    u_star : the true level (simulation only).
    x0 : a known initial state [x1, x2] (simulation only, see ``with_initial_state``).
    """

    tau: float = 5.0
    R: float = 0.125**2
    level0: float | None = None
    level_var: float = 4.0
    u_star: float | None = None
    x0: tuple[float, float] | None = None

    param_names = ("lambda", "sigma")
    period = None
    observability_indices = (2,)
    scale_parameter = 1
    noise_parameter = None
    constant_mean = True
    readout = StateReadout(daily_mean=np.array([0.0, 1.0]), circadian=None, deviation=np.array([1.0, 0.0]))

    def prior_for(self, purpose: Purpose, z: np.ndarray) -> "Ar1Level":
        if self.level0 is not None:
            return self
        z = np.asarray(z, dtype=float).reshape(-1)
        head = z[np.isfinite(z)][: max(1, int(round(_LEVEL_WINDOW_MIN / self.tau)))]
        return replace(self, level0=float(np.median(head)))

    def with_initial_state(self, x0: np.ndarray) -> "Ar1Level":
        x0 = np.asarray(x0, dtype=float)
        return replace(self, level0=float(x0[1]), x0=(float(x0[0]), float(x0[1])))

    def true_initial_state(self) -> np.ndarray:
        if self.u_star is None:
            raise InputError("the initial state needs u_star", field="u_star")
        return np.array([0.0, float(self.u_star)])

    def default_theta0(self) -> np.ndarray:
        return np.array([1e-3, 0.1])

    def default_bounds(self) -> np.ndarray:
        return np.array([[1e-6, 1.0], [1e-6, 10.0]])

    def check_domain(self, theta: np.ndarray, field: str = "theta") -> None:
        theta = check_theta(theta, 2, field)
        if not (theta[0] > 0 and theta[1] > 0):
            raise ParameterDomainError(f"{field}: lambda and sigma must be > 0, got {theta.tolist()}", field=field)

    def min_samples(self) -> int:
        return 2 * 2

    def search_plan(self, z: np.ndarray) -> SearchPlan:
        """A 3 x 3 log-grid, every cell evaluated: lambda tau in {0.015, 0.15, 1.5}, sigma = s0 x {1/3, 1, 3}."""
        z = np.asarray(z, dtype=float).reshape(-1)
        s0 = math.sqrt(max(float(np.nanvar(z)) - self.R, self.R))
        return SearchPlan.every([[lt / self.tau, s0 * f] for lt in (0.015, 0.15, 1.5) for f in (1.0 / 3.0, 1.0, 3.0)])

    def rhythm(self, x: np.ndarray, index: int) -> Rhythm | None:
        return None  # no circadian wave

    def system(self, theta: np.ndarray) -> LqgSystem:
        """d = exp(-lambda tau), Gamma_1 = sigma sqrt(1 - d^2), Pi0 = diag(sigma^2, level_var)."""
        if self.level0 is None:
            raise InputError("the level prior depends on the data: call prior_for(purpose, z) first", field="prior")
        lam, sig = float(theta[0]), float(theta[1])
        if not (lam > 0 and sig > 0):
            self.check_domain(theta)
        d = math.exp(-lam * self.tau)
        root = math.sqrt(-math.expm1(-2.0 * lam * self.tau))
        dPhi = np.zeros((2, 2, 2))
        dPhi[0, 0, 0] = -self.tau * d
        dGamma = np.zeros((2, 2, 1))
        dGamma[0, 0, 0] = sig * self.tau * d * d / root
        dGamma[1, 0, 0] = root
        dPi0 = np.zeros((2, 2, 2))
        dPi0[1, 0, 0] = 2.0 * sig
        x0bar = np.array(self.x0 if self.x0 is not None else (0.0, self.level0))
        return LqgSystem(
            Phi=np.array([[d, 0.0], [0.0, 1.0]]),
            Gamma=np.array([[sig * root], [0.0]]),
            H=np.ones((1, 2)),
            Q=np.eye(1),
            R=np.array([[float(self.R)]]),
            x0bar=x0bar,
            Pi0=np.diag([sig * sig, self.level_var]),
            dPhi=dPhi,
            dGamma=dGamma,
            dH=np.zeros((2, 1, 2)),
            dQ=np.zeros((2, 1, 1)),
            dR=np.zeros((2, 1, 1)),
            dx0bar=np.zeros((2, 2)),
            dPi0=dPi0,
        )
