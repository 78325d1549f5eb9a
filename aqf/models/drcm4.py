"""The 4dDRCM model of daily body temperature (eq. 3-5, docs/method.md section 2).

State x = [x1, x2, x3, x4]: (x1, x2) a 24 h rotation pair whose sum x1 + x2 is the
circadian wave, x3 an AR(1) thermoregulation deviation with decay lambda (per minute)
and stationary standard deviation sigma (C), x4 the constant daily mean. One output
z = x1 + x2 + x3 + x4 + v with v ~ N(0, R). theta = [lambda, sigma].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from ..errors import InputError, ParameterDomainError, UnobservableError
from ..lqg import PURPOSES, LqgSystem, Purpose, Rhythm, StateReadout, check_theta
from ..ud import ud_factor
from .prior import LIKELIHOOD_INFLATION, auto_prior, search_candidates

__all__ = ["Drcm4", "PRIORS"]

PRIORS = ("auto", "diffuse", "paper", "explicit")
PriorName = Literal["auto", "diffuse", "paper", "explicit"]

#: Diffuse prior covariance in original coordinates: diag(1, 1, 1, 4).
_DIFFUSE_PI0 = np.diag([1.0, 1.0, 1.0, 4.0])
#: Length of the start used for the diffuse prior's robust level (minutes).
_LEVEL_WINDOW_MIN = 60.0


def _weights(*w: float) -> np.ndarray:
    arr = np.array(w)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Drcm4:
    """4dDRCM: the parametrised LQG model of eq. 3-5.

    Parameters
    ----------
    tau : float
        Sampling interval in minutes (5 in the paper).
    period : float
        Circadian period T_n in minutes (1440).
    R : float
        Measurement noise variance (C^2), 0.125^2 in the paper.
    Q : float
        Variance of the driving noise w (1 in the paper; sigma carries the scale).
    u_star : float, optional
        The true daily mean of eq. 5 (36.0 C in the paper). Only a simulation knows it.
    prior : {"auto", "diffuse", "paper", "explicit"}, optional
        Initial condition of the filter. ``None`` means "paper" when ``u_star`` is given
        and "auto" otherwise; ``x0bar``/``Pi0`` arrays mean "explicit".

        * "paper": x0bar = x0 of eq. 5, Pi0 = diag(0.5, 0.5, sigma^2, 1) (knows the truth).
        * "diffuse": x0bar = [0, 0, 0, median of the first hour], Pi0 = diag(1, 1, 1, 4).
        * "auto": derived from the data alone: a least-squares cosinor of z gives x0bar
          and an inflated cosinor covariance gives Pi0
          (:func:`aqf.models.prior.auto_prior`); the likelihood and the estimate use
          wider versions (:meth:`prior_for`).
    x0bar : (4,) array_like, optional
        Explicit prior mean (original coordinates).
    Pi0 : (4, 4) array_like, optional
        Explicit prior covariance (original coordinates).
    stationary_deviation : bool, optional
        Replace Pi0[2, 2] by sigma^2, the stationary variance of x3, so that Pi0 follows
        theta. Default: True for "paper" and "auto", False otherwise.
    """

    tau: float = 5.0
    period: float = 1440.0
    R: float = 0.125**2
    Q: float = 1.0
    u_star: float | None = None
    prior: PriorName | None = None
    x0bar: np.ndarray | None = field(default=None, repr=False)
    Pi0: np.ndarray | None = field(default=None, repr=False)
    stationary_deviation: bool | None = None

    param_names = ("lambda", "sigma")
    observability_indices = (4,)
    #: theta index of the process-noise scale (for identify's AQF scale fallback)
    scale_parameter = 1
    #: daily mean x4, circadian wave x1 + x2, deviation x3
    readout = StateReadout(
        daily_mean=_weights(0.0, 0.0, 0.0, 1.0),
        circadian=_weights(1.0, 1.0, 0.0, 0.0),
        deviation=_weights(0.0, 0.0, 1.0, 0.0),
    )

    def __post_init__(self) -> None:
        for name in ("tau", "period", "R", "Q"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError(f"{name} must be a positive finite number, got {value!r}", field=name)
        if abs(math.sin(2 * math.pi * self.tau / self.period)) < 1e-9:
            raise UnobservableError(
                f"tau = {self.tau} is a multiple of period/2 = {self.period / 2}: the circadian "
                "rotation is degenerate and det W = 0 (eq. 6-7)",
                field="period",
            )
        if self.u_star is not None and not math.isfinite(self.u_star):
            raise InputError("u_star must be finite", field="u_star")
        prior = self.prior
        if prior is None:
            if self.x0bar is not None or self.Pi0 is not None:
                prior = "explicit"
            else:
                prior = "paper" if self.u_star is not None else "auto"
            object.__setattr__(self, "prior", prior)
        if prior not in PRIORS:
            raise InputError(f"prior must be one of {PRIORS}, got {prior!r}", field="prior")
        if prior == "paper" and self.u_star is None:
            raise InputError('prior "paper" needs u_star (the true daily mean of eq. 5)', field="prior")
        if prior == "explicit":
            if self.x0bar is None or self.Pi0 is None:
                raise InputError('prior "explicit" needs both x0bar and Pi0', field="prior")
            x0bar = np.asarray(self.x0bar, dtype=float)
            Pi0 = np.asarray(self.Pi0, dtype=float)
            if x0bar.shape != (4,) or not np.all(np.isfinite(x0bar)):
                raise InputError(f"x0bar must be 4 finite numbers, got shape {x0bar.shape}", field="x0bar")
            if Pi0.shape != (4, 4) or not np.all(np.isfinite(Pi0)) or not np.allclose(Pi0, Pi0.T):
                raise InputError("Pi0 must be a finite symmetric 4x4 matrix", field="Pi0")
            ud_factor(Pi0, name="Pi0")  # raises NotPositiveDefiniteError
            x0bar.setflags(write=False)
            Pi0.setflags(write=False)
            object.__setattr__(self, "x0bar", x0bar)
            object.__setattr__(self, "Pi0", Pi0)
        if self.stationary_deviation is None:
            object.__setattr__(self, "stationary_deviation", prior in ("paper", "auto"))

    # -- parameter domain ---------------------------------------------------------------
    def default_bounds(self) -> np.ndarray:
        """lambda in [1e-6, 1] per minute, sigma in [1e-6, 10] C."""
        return np.array([[1e-6, 1.0], [1e-6, 10.0]])

    def check_domain(self, theta: np.ndarray, field: str = "theta") -> None:
        theta = check_theta(theta, 2, field)
        if theta[0] <= 0:
            raise ParameterDomainError(
                f"{field}: lambda must be > 0 (lambda = 0 makes the model unobservable, "
                f"det W = 0), got {theta[0]!r}",
                field=field,
            )
        if theta[1] <= 0:
            raise ParameterDomainError(f"{field}: sigma must be > 0, got {theta[1]!r}", field=field)

    # -- prior ------------------------------------------------------------------------
    @property
    def omega(self) -> float:
        return 2.0 * math.pi / self.period

    def true_initial_state(self) -> np.ndarray:
        """x0 of eq. 5: [1/2, -1/2, 0, u*] (needs u_star)."""
        if self.u_star is None:
            raise InputError("the initial state of eq. 5 needs u_star", field="u_star")
        return np.array([0.5, -0.5, 0.0, float(self.u_star)])

    def with_initial_state(self, x0: np.ndarray) -> "Drcm4":
        """This model started at the known state x0 (x0bar = x0; Pi0 = I, unused by a simulation)."""
        x0 = np.asarray(x0, dtype=float)
        return replace(self, prior="explicit", x0bar=x0, Pi0=np.eye(x0.shape[0]))

    def prior_for(self, purpose: Purpose, z: np.ndarray) -> "Drcm4":
        """This model with x0bar and Pi0 fixed as arrays for the series ``z`` and the purpose.

        * "aqf": the prior as named ("auto": the cosinor prior of
          :func:`aqf.models.prior.auto_prior`).
        * "likelihood" (method "mle"): for "auto", the cosinor prior with its covariance
          inflated by :data:`aqf.models.prior.LIKELIHOOD_INFLATION` (the likelihood must
          not count the data twice); any other prior as for "aqf".
        * "estimate" (:func:`aqf.estimate`): for "auto", the cosinor mean with the diffuse
          covariance diag(1, 1, sigma^2, 4); any other prior as for "aqf". The tight
          cosinor covariance helps the AQF, but it comes from the same data and makes the
          reported daily-mean std overconfident (95 % intervals covered u* in 77 % of 100
          simulated two-day series at the true theta, std 0.048 C against an RMS error of
          0.081 C); with the diffuse covariance the coverage is 94 % (std 0.077 C, RMS
          error 0.079 C). See docs/accuracy.md.

        A model whose prior is already explicit is returned unchanged.
        """
        if purpose not in PURPOSES:
            raise InputError(f"purpose must be one of {PURPOSES}, got {purpose!r}", field="purpose")
        if self.prior == "explicit":
            return self
        z = np.asarray(z, dtype=float).reshape(-1)
        if self.prior == "auto" and purpose == "likelihood":
            x0bar, Pi0 = auto_prior(z, tau=self.tau, period=self.period, R=self.R, inflation=LIKELIHOOD_INFLATION)
            return replace(self, prior="explicit", x0bar=x0bar, Pi0=Pi0)
        if self.prior == "paper":
            x0bar = self.true_initial_state()
            Pi0 = np.diag([0.5, 0.5, 1.0, 1.0])  # Pi0[2, 2] follows sigma^2
        elif self.prior == "diffuse":
            n_level = max(1, int(round(_LEVEL_WINDOW_MIN / self.tau)))
            head = z[np.isfinite(z)][:n_level]
            x0bar = np.array([0.0, 0.0, 0.0, float(np.median(head))])
            Pi0 = _DIFFUSE_PI0.copy()
        else:
            x0bar, Pi0 = auto_prior(z, tau=self.tau, period=self.period, R=self.R)
        resolved = replace(self, prior="explicit", x0bar=x0bar, Pi0=Pi0)
        if self.prior == "auto" and purpose == "estimate":
            return replace(resolved, Pi0=_DIFFUSE_PI0.copy(), stationary_deviation=True)
        return resolved

    # -- the system of eq. 3-5 ----------------------------------------------------------
    def system(self, theta: np.ndarray) -> LqgSystem:
        """S(theta) and its derivatives with respect to theta = [lambda, sigma].

        d = exp(-lambda tau), dd/dlambda = -tau d;
        Gamma_3 = sigma sqrt(1 - d^2): dGamma_3/dlambda = sigma tau d^2 / sqrt(1 - d^2),
        dGamma_3/dsigma = sqrt(1 - d^2).
        """
        if self.prior != "explicit":
            raise InputError(
                f'prior "{self.prior}" depends on the data: call prior_for(purpose, z) first', field="prior"
            )
        lam, sig = theta[0], theta[1]
        if not (lam > 0 and sig > 0):
            self.check_domain(theta)
        c, s = math.cos(self.omega * self.tau), math.sin(self.omega * self.tau)
        d = math.exp(-lam * self.tau)
        root = math.sqrt(-math.expm1(-2.0 * lam * self.tau))  # sqrt(1 - d^2), accurate for small lambda
        Phi = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, d, 0], [0, 0, 0, 1.0]])
        Gamma = np.array([[0.0], [0.0], [sig * root], [0.0]])
        H = np.ones((1, 4))
        dPhi = np.zeros((2, 4, 4))
        dPhi[0, 2, 2] = -self.tau * d
        dGamma = np.zeros((2, 4, 1))
        dGamma[0, 2, 0] = sig * self.tau * d * d / root
        dGamma[1, 2, 0] = root
        Pi0 = np.array(self.Pi0, dtype=float)
        dPi0 = np.zeros((2, 4, 4))
        if self.stationary_deviation:
            Pi0[2, 2] = sig * sig
            dPi0[1, 2, 2] = 2.0 * sig
        return LqgSystem(
            Phi=Phi,
            Gamma=Gamma,
            H=H,
            Q=np.array([[float(self.Q)]]),
            R=np.array([[float(self.R)]]),
            x0bar=np.array(self.x0bar, dtype=float),
            Pi0=Pi0,
            dPhi=dPhi,
            dGamma=dGamma,
            dH=np.zeros((2, 1, 4)),
            dQ=np.zeros((2, 1, 1)),
            dR=np.zeros((2, 1, 1)),
            dx0bar=np.zeros((2, 4)),
            dPi0=dPi0,
        )

    def search_candidates(self, z: np.ndarray) -> np.ndarray:
        """Starting candidates for :func:`aqf.identify`'s search, from the data alone.

        See :func:`aqf.models.prior.search_candidates` (a cosinor-residual moment estimate
        and a 4 x 3 log-grid scaled by the residual spread). Independent of the prior.
        """
        z = np.asarray(z, dtype=float)
        z1 = z[:, 0] if z.ndim == 2 else z
        cand = search_candidates(z1, tau=self.tau, period=self.period, R=self.R)
        b = self.default_bounds()
        return np.clip(cand, b[:, 0], b[:, 1])

    def default_theta0(self) -> np.ndarray:
        """The paper's start (1e-4, 1e-4) of Algorithm 3."""
        return np.array([1e-4, 1e-4])

    def min_samples(self) -> int:
        """The fewest measured samples a series needs: one AQF window (s = 4) per state plus a window."""
        return 2 * 4

    # -- what the estimate reads off the state ------------------------------------------
    def rhythm(self, x: np.ndarray, index: int) -> Rhythm:
        """Amplitude sqrt(2 (x1^2 + x2^2)) and the peak time of x1 + x2 from the state at ``index``.

        x1 + x2 = amplitude cos(phi_t - pi/4), phi advancing by omega per minute: the next
        peak after sample ``index`` comes ((pi/4 - phi) mod 2 pi) / omega minutes later.
        """
        x1, x2 = x[0], x[1]
        amplitude = math.sqrt(2.0 * (x1 * x1 + x2 * x2))
        phi = math.atan2(x2, x1)
        delay = ((math.pi / 4.0 - phi) % (2.0 * math.pi)) / self.omega
        return Rhythm(amplitude, (index * self.tau + delay) % self.period, self.period)
