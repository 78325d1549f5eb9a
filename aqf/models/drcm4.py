"""The 4dDRCM model of daily body temperature (eq. 3-5, docs/method.md section 2).

State x = [x1, x2, x3, x4]: (x1, x2) a 24 h rotation pair whose sum x1 + x2 is the
circadian wave, x3 an AR(1) thermoregulation deviation with decay lambda (per minute)
and stationary standard deviation sigma (C), x4 the constant daily mean. One output
z = x1 + x2 + x3 + x4 + v with v ~ N(0, R). theta = [lambda, sigma], or
[lambda, sigma, R] when the measurement noise is estimated (``R="estimate"``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from ..errors import InputError, ParameterDomainError, UnobservableError
from ..lqg import PURPOSES, LqgSystem, Purpose, Rhythm, SearchPlan, StateReadout, check_theta
from ..quantisation import R_MIN, noise_floor
from ..ud import is_symmetric, ud_factor
from .prior import LIKELIHOOD_INFLATION, auto_prior, grid_plan, moment_noise, search_candidates

__all__ = ["Drcm4", "PRIORS"]

PRIORS = ("auto", "diffuse", "paper", "explicit")
PriorName = Literal["auto", "diffuse", "paper", "explicit"]

#: Diffuse prior covariance in original coordinates: diag(1, 1, 1, 4).
_DIFFUSE_PI0 = np.diag([1.0, 1.0, 1.0, 4.0])
#: Length of the start used for the diffuse prior's robust level (minutes).
_LEVEL_WINDOW_MIN = 60.0
#: The paper's measurement noise variance (C^2): the default R, and the start of R when
#: it is estimated.
R_PAPER = 0.125**2
#: Upper bound of an estimated R (C^2): a noise std of 1 C is no thermometer's.
_R_MAX = 1.0
#: Factors applied to the data's moment estimate of R in the search candidates.
_R_CANDIDATE_FACTORS = (0.25, 4.0)


#: |sin(omega tau)| below which the rotation per sample counts as degenerate (det W = 0).
_DEGENERATE_SIN = 1e-9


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
    R : float or "estimate"
        Measurement noise variance (C^2), 0.125^2 in the paper; "estimate" makes it the
        third parameter, theta = [lambda, sigma, R]. Then the AQF identifies the gain and
        the innovation-variance condition the scale (docs/method.md, section 10.1), and R
        is bounded below by the resolution of the data (:func:`aqf.quantisation.noise_floor`).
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
    R_floor : float, optional
        Lower bound of an estimated R (C^2). :meth:`prior_for` sets it from the series
        (q^2 / 12 on a grid of step q); default :data:`aqf.quantisation.R_MIN`.
    """

    tau: float = 5.0
    period: float = 1440.0
    R: float | Literal["estimate"] = R_PAPER
    Q: float = 1.0
    u_star: float | None = None
    prior: PriorName | None = None
    x0bar: np.ndarray | None = field(default=None, repr=False)
    Pi0: np.ndarray | None = field(default=None, repr=False)
    stationary_deviation: bool | None = None
    R_floor: float | None = None

    observability_indices = (4,)
    #: daily mean x4, circadian wave x1 + x2, deviation x3
    readout = StateReadout(
        daily_mean=_weights(0.0, 0.0, 0.0, 1.0),
        circadian=_weights(1.0, 1.0, 0.0, 0.0),
        deviation=_weights(0.0, 0.0, 1.0, 0.0),
    )

    def __post_init__(self) -> None:
        if isinstance(self.R, str) and self.R != "estimate":
            raise InputError(f'R must be a positive number or "estimate", got {self.R!r}', field="R")
        if self.R_floor is not None and not (
            isinstance(self.R_floor, (int, float)) and math.isfinite(self.R_floor) and self.R_floor > 0
        ):
            raise InputError(f"R_floor must be a positive finite number, got {self.R_floor!r}", field="R_floor")
        for name in ("tau", "period", "Q") + (() if self.estimates_noise else ("R",)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError(f"{name} must be a positive finite number, got {value!r}", field=name)
        self._check_rotation_finite()
        if abs(math.sin(self.omega * self.tau)) < _DEGENERATE_SIN:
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
            if Pi0.shape != (4, 4) or not np.all(np.isfinite(Pi0)) or not is_symmetric(Pi0):
                raise InputError("Pi0 must be a finite symmetric 4x4 matrix", field="Pi0")
            ud_factor(Pi0, name="Pi0")  # raises NotPositiveDefiniteError
            x0bar.setflags(write=False)
            Pi0.setflags(write=False)
            object.__setattr__(self, "x0bar", x0bar)
            object.__setattr__(self, "Pi0", Pi0)
        if self.stationary_deviation is None:
            object.__setattr__(self, "stationary_deviation", prior in ("paper", "auto"))

    def _check_rotation_finite(self) -> None:
        """The rotation of eq. 6 needs omega = 2 pi / period finite and the angle per sample
        omega tau known to better than the degeneracy tolerance :data:`_DEGENERATE_SIN`
        (its float spacing math.ulp below it, i.e. tau / period below about 7e5): a
        subnormal period or a huge tau gives an overflow or an angle that is rounding noise."""
        if not math.isfinite(self.omega):
            raise InputError(f"period = {self.period!r} is too small: 2 pi / period overflows", field="period")
        angle = self.omega * self.tau
        if not (math.isfinite(angle) and math.ulp(angle) < _DEGENERATE_SIN):
            raise InputError(f"tau = {self.tau!r} is too large for period = {self.period!r}: the rotation per "
                             "sample 2 pi tau / period is not a number known to 1e-9 rad", field="tau")

    # -- parameters ---------------------------------------------------------------------
    @property
    def estimates_noise(self) -> bool:
        """R is the third parameter (``R="estimate"``)."""
        return isinstance(self.R, str)

    @property
    def param_names(self) -> tuple[str, ...]:
        return ("lambda", "sigma", "R") if self.estimates_noise else ("lambda", "sigma")

    @property
    def scale_parameter(self) -> int | None:
        """sigma, for identify's AQF scale fallback; None when R is estimated, because the
        AQF's objective then carries the innovation-variance condition itself."""
        return None if self.estimates_noise else 1

    @property
    def noise_parameter(self) -> int | None:
        return 2 if self.estimates_noise else None

    @property
    def constant_mean(self) -> bool:
        return True  # x4 has no process noise

    @property
    def _prior_R(self) -> float:
        """The R given to the "auto" prior (which does not depend on it): the paper's when estimated."""
        return R_PAPER if self.estimates_noise else float(self.R)

    @property
    def noise_floor(self) -> float:
        """The lower bound of an estimated R."""
        return R_MIN if self.R_floor is None else float(self.R_floor)

    def default_bounds(self) -> np.ndarray:
        """lambda in [1e-6, 1] per minute, sigma in [1e-6, 10] C; an estimated R in
        [:attr:`noise_floor`, 1] C^2."""
        b = [[1e-6, 1.0], [1e-6, 10.0]]
        if self.estimates_noise:
            b.append([self.noise_floor, max(_R_MAX, 2.0 * self.noise_floor)])
        return np.array(b)

    def check_domain(self, theta: np.ndarray, field: str = "theta") -> None:
        if type(theta) is np.ndarray and theta.dtype == np.float64 and theta.shape == (len(self.param_names),):
            values = theta.tolist()  # the checks below in floats; any failure takes the general path
            if all(math.isfinite(v) and v > 0 for v in values):
                return
        theta = check_theta(theta, len(self.param_names), field)
        if self.estimates_noise and not theta[2] > 0:
            raise ParameterDomainError(f"{field}: R must be > 0, got {theta[2]!r}", field=field)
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

        With ``R="estimate"`` the floor of R is set from the resolution of ``z`` (unless
        ``R_floor`` is given). A model whose prior is already explicit is otherwise
        returned unchanged.
        """
        if purpose not in PURPOSES:
            raise InputError(f"purpose must be one of {PURPOSES}, got {purpose!r}", field="purpose")
        z = np.asarray(z, dtype=float).reshape(-1)
        if self.estimates_noise and self.R_floor is None:
            return self._unchecked(R_floor=noise_floor(z)).prior_for(purpose, z)  # positive and finite
        if self.prior == "explicit":
            return self
        if self.prior == "auto" and purpose == "likelihood":
            x0bar, Pi0 = auto_prior(z, tau=self.tau, period=self.period, R=self._prior_R, inflation=LIKELIHOOD_INFLATION)
            return self._explicit(x0bar, Pi0)
        if self.prior == "paper":
            x0bar = self.true_initial_state()
            Pi0 = np.diag([0.5, 0.5, 1.0, 1.0])  # Pi0[2, 2] follows sigma^2
        elif self.prior == "diffuse":
            n_level = max(1, int(round(_LEVEL_WINDOW_MIN / self.tau)))
            head = z[np.isfinite(z)][:n_level]
            x0bar = np.array([0.0, 0.0, 0.0, float(np.median(head))])
            Pi0 = _DIFFUSE_PI0.copy()
        else:
            x0bar, Pi0 = auto_prior(z, tau=self.tau, period=self.period, R=self._prior_R)
        if self.prior == "auto" and purpose == "estimate":  # the cosinor mean, the diffuse covariance
            return self._explicit(x0bar, _DIFFUSE_PI0.copy(), stationary_deviation=True)
        return self._explicit(x0bar, Pi0)

    def _explicit(self, x0bar: np.ndarray, Pi0: np.ndarray, **changes) -> "Drcm4":
        """``replace(self, prior="explicit", x0bar=x0bar, Pi0=Pi0, **changes)`` for the
        diagonal priors that :meth:`prior_for` builds, without checking again what this
        model's own checks passed: x0bar finite and the diagonal of Pi0 positive (a
        diagonal matrix is positive definite exactly then) are all there is to check. A
        prior that fails goes through ``replace``, whose checks raise the error naming it.
        """
        if not (all(math.isfinite(v) for v in x0bar.tolist()) and all(v > 0 for v in np.diag(Pi0).tolist())):
            return replace(self, prior="explicit", x0bar=x0bar, Pi0=Pi0, **changes)
        x0bar, Pi0 = np.asarray(x0bar, dtype=float), np.asarray(Pi0, dtype=float)
        x0bar.setflags(write=False)
        Pi0.setflags(write=False)
        return self._unchecked(prior="explicit", x0bar=x0bar, Pi0=Pi0, **changes)

    def _unchecked(self, **changes) -> "Drcm4":
        """This model with ``changes`` to fields that the caller has checked, built
        without ``__post_init__`` (what it derives from the other fields, such as the
        system's templates, carries over)."""
        changed = object.__new__(Drcm4)
        changed.__dict__.update(self.__dict__, **changes)
        return changed

    # -- the system of eq. 3-5 ----------------------------------------------------------
    def system(self, theta: np.ndarray) -> LqgSystem:
        """S(theta) and its derivatives with respect to theta = [lambda, sigma(, R)].

        d = exp(-lambda tau), dd/dlambda = -tau d;
        Gamma_3 = sigma sqrt(1 - d^2): dGamma_3/dlambda = sigma tau d^2 / sqrt(1 - d^2),
        dGamma_3/dsigma = sqrt(1 - d^2); an estimated R enters only R itself, dR/dR = 1
        (docs/method.md, section 5.4).
        """
        if self.prior != "explicit":
            raise InputError(
                f'prior "{self.prior}" depends on the data: call prior_for(purpose, z) first', field="prior"
            )
        estimates_noise = isinstance(self.R, str)
        lam, sig = float(theta[0]), float(theta[1])
        R = float(theta[2]) if estimates_noise else float(self.R)
        if not (lam > 0 and sig > 0 and R > 0):
            self.check_domain(theta)
        tau = self.tau
        d = math.exp(-lam * tau)
        root = math.sqrt(-math.expm1(-2.0 * lam * tau))  # sqrt(1 - d^2), accurate for small lambda
        t = self._templates()
        Phi = t.Phi.copy()
        Phi[2, 2] = d
        Gamma = t.Gamma.copy()
        Gamma[2, 0] = sig * root
        dPhi = t.dPhi.copy()
        dPhi[0, 2, 2] = -tau * d
        dGamma = t.dGamma.copy()
        dGamma[0, 2, 0] = sig * tau * d * d / root
        dGamma[1, 2, 0] = root
        Pi0 = self.Pi0.copy()
        dPi0 = t.dPi0.copy()
        if self.stationary_deviation:
            Pi0[2, 2] = sig * sig
            dPi0[1, 2, 2] = 2.0 * sig
        Rm = t.R.copy()
        Rm[0, 0] = R
        return LqgSystem(
            Phi, Gamma, t.H.copy(), t.Q.copy(), Rm, self.x0bar.copy(), Pi0, dPhi, dGamma, t.dH.copy(), t.dQ.copy(),
            t.dR.copy(), t.dx0bar.copy(), dPi0,
        )  # fmt: skip

    def _templates(self) -> LqgSystem:
        """The arrays of :meth:`system` that do not depend on theta (the rotation of Phi, H, Q,
        dR, the zeros), built once per model; ``system`` fills copies of them (a copy costs
        a tenth of building the array)."""
        t = self.__dict__.get("_system_templates")
        if t is None:
            p = len(self.param_names)
            c, s = math.cos(self.omega * self.tau), math.sin(self.omega * self.tau)
            dR = np.zeros((p, 1, 1))
            if self.estimates_noise:
                dR[2, 0, 0] = 1.0
            t = LqgSystem(
                Phi=np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]), Gamma=np.zeros((4, 1)),
                H=np.ones((1, 4)), Q=np.array([[float(self.Q)]]), R=np.zeros((1, 1)), x0bar=np.zeros(4),
                Pi0=np.zeros((4, 4)), dPhi=np.zeros((p, 4, 4)), dGamma=np.zeros((p, 4, 1)), dH=np.zeros((p, 1, 4)),
                dQ=np.zeros((p, 1, 1)), dR=dR, dx0bar=np.zeros((p, 4)), dPi0=np.zeros((p, 4, 4)),
            )  # fmt: skip
            object.__setattr__(self, "_system_templates", t)
        return t

    def search_candidates(self, z: np.ndarray) -> np.ndarray:
        """Starting candidates for :func:`aqf.identify`'s search, from the data alone.

        See :func:`aqf.models.prior.search_candidates` (a cosinor-residual moment estimate
        and a 4 x 3 log-grid scaled by the residual spread). Independent of the prior.
        With R estimated, every candidate carries the data's moment estimate R0 of R
        (:func:`aqf.models.prior.moment_noise`), and the moment candidate also R0 / 4
        and 4 R0 (the last two rows).
        """
        return self.search_plan(z).candidates

    def search_plan(self, z: np.ndarray) -> SearchPlan:
        """:meth:`search_candidates` with the order of their evaluation
        (:func:`aqf.models.prior.grid_plan`: the moment estimate, the rows of R0 / 4 and 4 R0
        and four grid cells first, then a descent on the grid)."""
        z = np.asarray(z, dtype=float)
        z1 = z[:, 0] if z.ndim == 2 else z
        b = self.default_bounds()
        if not self.estimates_noise:
            cand = search_candidates(z1, tau=self.tau, period=self.period, R=self.R)
            return grid_plan(np.clip(cand, b[:, 0], b[:, 1]))
        R0 = float(np.clip(moment_noise(z1, tau=self.tau, period=self.period), b[2, 0], b[2, 1]))
        cand = search_candidates(z1, tau=self.tau, period=self.period, R=R0)
        rows = [np.r_[c, R0] for c in cand] + [np.r_[cand[0], R0 * f] for f in _R_CANDIDATE_FACTORS]
        return grid_plan(np.clip(np.array(rows), b[:, 0], b[:, 1]))

    def default_theta0(self) -> np.ndarray:
        """The paper's start (1e-4, 1e-4) of Algorithm 3; with R estimated, R starts at the
        paper's 0.125^2 (or at 4 times the floor of R if that is higher)."""
        if self.estimates_noise:
            return np.array([1e-4, 1e-4, max(R_PAPER, 4.0 * self.noise_floor)])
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
