"""The K-harmonic daily-rhythm model: the 4dDRCM with a richer wave and an optional drifting mean.

State x = [x1, x2, x3, x4, x5, x6, ..., x_{2K+2}]: (x1, x2) the 24 h rotation pair of the
4dDRCM, x3 the AR(1) thermoregulation deviation (decay lambda, stationary std sigma), x4
the daily mean, and for k = 2..K the rotation pair (x_{2k+1}, x_{2k+2}) at period/k, so
n = 2K + 2 and the system is block diagonal::

    Phi = diag(Rot(omega tau), d, 1, Rot(2 omega tau), ..., Rot(K omega tau)),  d = exp(-lambda tau)
    z = x1 + x2 + x3 + x4 + sum_{k>=2} (pair k) + v,   v ~ N(0, R)

The first block (x1..x4) is :class:`aqf.models.drcm4.Drcm4` itself: its system, its
derivatives, its parameters and its priors are taken from a ``Drcm4`` and embedded, so
K = 1 gives today's 4dDRCM exactly (same arrays, same fits), and whatever the 4dDRCM
estimates (theta = param_names of the ``Drcm4``) this model estimates too.

With ``drift=True`` the daily mean follows a random walk, x4[t+1] = x4[t] + eta[t] with
Var(eta) = drift^2 tau / 1440 (``drift``: the standard deviation of the daily mean's change
over one day, C), a further parameter appended to theta; drift = 0 is the constant
daily mean (the same filter, with a zero noise column).

Each harmonic is observable with one output when k omega tau is not a multiple of pi and
no two harmonics alias (k omega tau != +-j omega tau mod 2 pi); the observability indices
are (n,), W* = [H; H Phi; ...; H Phi^{n-1}] and the AQF follows from the general code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from scipy.optimize import minimize_scalar

from ..errors import InputError, ParameterDomainError, UnobservableError
from ..lqg import PURPOSES, LqgSystem, Purpose, Rhythm, SearchPlan, StateReadout
from ..ud import is_symmetric, ud_factor
from .drcm4 import _DEGENERATE_SIN, Drcm4
from .prior import FILTER_INFLATION, LIKELIHOOD_INFLATION, auto_prior, grid_plan, moment_noise, search_candidates

__all__ = ["Drcm", "DAY_MINUTES"]

#: Minutes per day: the drift parameter is the daily mean's standard deviation of change per day.
DAY_MINUTES = 1440.0
#: Variance of each extra rotation pair's prior: the "paper" pair variance 0.5 (it knows only
#: the first harmonic of eq. 5) and the "diffuse" one 1.
_EXTRA_PAIR_VAR = {"paper": 0.5, "diffuse": 1.0}
#: Bounds and start of the drift parameter (C per day); 1e-4 is "zero" for any recording.
_DRIFT_BOUNDS = (1e-4, 2.0)
_DRIFT_START = 1e-2
#: Grid points per period for the numerical peak and trough of a K-harmonic wave.
_WAVE_GRID = 2880
#: The drift values (C per day) every search candidate is tried with.
_DRIFT_CANDIDATES = (1e-3, 0.1)


def _with_drift_layers(plan: SearchPlan) -> SearchPlan:
    """``plan`` once per value of :data:`_DRIFT_CANDIDATES` (the drift appended to each
    candidate, layer after layer), each candidate's neighbours those of its own layer and
    its twins in the other layers."""
    c, L = len(plan.candidates), len(_DRIFT_CANDIDATES)
    cand = np.vstack([np.column_stack([plan.candidates, np.full(c, v)]) for v in _DRIFT_CANDIDATES])
    first = tuple(layer * c + k for layer in range(L) for k in plan.first)
    neighbours = tuple(
        tuple(layer * c + k for k in plan.neighbours[i]) + tuple(other * c + i for other in range(L) if other != layer)
        for layer in range(L) for i in range(c)
    )  # fmt: skip
    return SearchPlan(cand, first, neighbours)


@dataclass(frozen=True)
class Drcm:
    """The 4dDRCM with K harmonics (K = 1: :class:`aqf.Drcm4` exactly) and an optional drifting mean.

    Parameters
    ----------
    harmonics : int
        K >= 1 rotation pairs at period / k, k = 1..K.
    drift : bool
        The daily mean follows a random walk whose standard deviation of change per day is
        a further parameter ``"drift"`` (appended to theta).
    tau, period, R, Q, u_star, prior, stationary_deviation :
        As for :class:`aqf.Drcm4` (they configure the first block). The "auto" prior uses a
        K-harmonic cosinor (:func:`aqf.models.prior.auto_prior`); "paper" and "diffuse"
        give the extra pairs mean 0 and variances 0.5 and 1.
    x0bar : (n,) array_like, optional
    Pi0 : (n, n) array_like, optional
        An explicit prior, n = 2K + 2, in the state order of the module docstring.
    """

    harmonics: int = 1
    drift: bool = False
    tau: float = 5.0
    period: float = 1440.0
    R: float = 0.125**2
    Q: float = 1.0
    u_star: float | None = None
    prior: Literal["auto", "diffuse", "paper", "explicit"] | None = None
    x0bar: np.ndarray | None = field(default=None, repr=False)
    Pi0: np.ndarray | None = field(default=None, repr=False)
    stationary_deviation: bool | None = None
    base: Drcm4 = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        K = self.harmonics
        if not (isinstance(K, (int, np.integer)) and not isinstance(K, bool) and 1 <= K <= 12):
            raise InputError(f"harmonics must be an integer from 1 to 12, got {K!r}", field="harmonics")
        if not isinstance(self.drift, (bool, np.bool_)):
            raise InputError(f"drift must be true or false, got {self.drift!r}", field="drift")
        n = 2 * K + 2
        explicit = self.prior == "explicit" or (self.prior is None and (self.x0bar is not None or self.Pi0 is not None))
        base_kw = dict(tau=self.tau, period=self.period, R=self.R, Q=self.Q, u_star=self.u_star)
        if explicit:
            if self.x0bar is None or self.Pi0 is None:
                raise InputError('prior "explicit" needs both x0bar and Pi0', field="prior")
            x0bar = np.asarray(self.x0bar, dtype=float)
            Pi0 = np.asarray(self.Pi0, dtype=float)
            if x0bar.shape != (n,) or not np.all(np.isfinite(x0bar)):
                raise InputError(f"x0bar must be {n} finite numbers, got shape {x0bar.shape}", field="x0bar")
            if Pi0.shape != (n, n) or not np.all(np.isfinite(Pi0)) or not is_symmetric(Pi0):
                raise InputError(f"Pi0 must be a finite symmetric {n}x{n} matrix", field="Pi0")
            ud_factor(Pi0, name="Pi0")  # raises NotPositiveDefiniteError
            x0bar.setflags(write=False)
            Pi0.setflags(write=False)
            object.__setattr__(self, "x0bar", x0bar)
            object.__setattr__(self, "Pi0", Pi0)
            object.__setattr__(self, "prior", "explicit")
            base = Drcm4(**base_kw, x0bar=x0bar[:4], Pi0=Pi0[:4, :4], stationary_deviation=self.stationary_deviation)
        else:
            base = Drcm4(**base_kw, prior=self.prior, stationary_deviation=self.stationary_deviation)
            object.__setattr__(self, "prior", base.prior)
        object.__setattr__(self, "stationary_deviation", base.stationary_deviation)
        object.__setattr__(self, "base", base)
        self._check_harmonics_observable()

    def _check_harmonics_observable(self) -> None:
        angles = [k * self.base.omega * self.tau for k in range(1, self.harmonics + 1)]
        if not math.ulp(angles[-1]) < _DEGENERATE_SIN:  # the test below needs the angle known to that
            raise InputError(f"tau = {self.tau!r} is too large for period = {self.period!r}: the rotation of "
                             f"harmonic {self.harmonics} per sample is not a number known to 1e-9 rad", field="tau")
        for k, a in enumerate(angles, start=1):
            if abs(math.sin(a)) < _DEGENERATE_SIN:
                raise UnobservableError(
                    f"harmonic {k}: tau = {self.tau} is a multiple of period/(2 {k}); the rotation at "
                    f"period/{k} is degenerate (det W = 0)",
                    field="harmonics",
                )
            for j, b in enumerate(angles[: k - 1], start=1):
                if abs(math.cos(a) - math.cos(b)) < 1e-9:
                    raise UnobservableError(
                        f"harmonics {j} and {k} alias at tau = {self.tau} (the same rotation per sample)",
                        field="harmonics",
                    )

    # -- sizes, names, what the estimate reads -------------------------------------------
    @property
    def n(self) -> int:
        return 2 * self.harmonics + 2

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(self.base.param_names) + (("drift",) if self.drift else ())

    @property
    def scale_parameter(self) -> int | None:
        return self.base.scale_parameter

    @property
    def noise_parameter(self) -> int | None:
        """R's index when the base 4dDRCM estimates it (before a drift parameter)."""
        return self.base.noise_parameter

    @property
    def constant_mean(self) -> bool:
        return not self.drift

    @property
    def observability_indices(self) -> tuple[int, ...]:
        return (self.n,)

    def pair_indices(self, k: int) -> tuple[int, int]:
        """State indices of the rotation pair of harmonic k (1-based)."""
        return (0, 1) if k == 1 else (2 * k, 2 * k + 1)

    @property
    def readout(self) -> StateReadout:
        circadian = np.zeros(self.n)
        for k in range(1, self.harmonics + 1):
            circadian[list(self.pair_indices(k))] = 1.0
        mean, deviation = np.zeros(self.n), np.zeros(self.n)
        mean[3], deviation[2] = 1.0, 1.0
        for arr in (mean, circadian, deviation):
            arr.setflags(write=False)
        return StateReadout(daily_mean=mean, circadian=circadian, deviation=deviation)

    # -- parameter domain -------------------------------------------------------------
    @property
    def _p_base(self) -> int:
        return len(self.base.param_names)

    def default_bounds(self) -> np.ndarray:
        b = self.base.default_bounds()
        return np.vstack([b, [_DRIFT_BOUNDS]]) if self.drift else b

    def default_theta0(self) -> np.ndarray:
        t0 = self.base.default_theta0()
        return np.append(t0, _DRIFT_START) if self.drift else t0

    def check_domain(self, theta: np.ndarray, field: str = "theta") -> None:
        from ..lqg import check_theta

        if not self.drift:  # the base's parameters only: its checks are all of them
            self.base.check_domain(theta, field)
            return
        theta = check_theta(theta, len(self.param_names), field)
        self.base.check_domain(theta[: self._p_base], field)
        if self.drift and not theta[-1] >= 0:
            raise ParameterDomainError(f"{field}: drift must be >= 0, got {theta[-1]!r}", field=field)

    def min_samples(self) -> int:
        """One AQF window (s = n) per state plus a window."""
        return 2 * self.n

    # -- priors ---------------------------------------------------------------------------
    def true_initial_state(self) -> np.ndarray:
        """x0 of eq. 5 for the first block and zero extra harmonics (needs u_star)."""
        return np.concatenate([self.base.true_initial_state(), np.zeros(self.n - 4)])

    def with_initial_state(self, x0: np.ndarray) -> "Drcm":
        x0 = np.asarray(x0, dtype=float)
        return replace(self, prior="explicit", x0bar=x0, Pi0=np.eye(x0.shape[0]))

    def prior_for(self, purpose: Purpose, z: np.ndarray) -> "Drcm":
        """This model with x0bar and Pi0 fixed for the series ``z`` and the purpose.

        K = 1 (and any prior but "auto"): the first block's prior is the 4dDRCM's own
        (:meth:`aqf.Drcm4.prior_for`), the extra pairs get mean 0 and the variance of
        :data:`_EXTRA_PAIR_VAR`. "auto" with K > 1: the K-harmonic cosinor prior with the
        4dDRCM's rule per purpose (the filter inflation for "aqf", the likelihood inflation
        for "likelihood", the cosinor mean with the diffuse covariance for "estimate").
        """
        if purpose not in PURPOSES:
            raise InputError(f"purpose must be one of {PURPOSES}, got {purpose!r}", field="purpose")
        if self.prior == "explicit":
            return self
        if self.prior == "auto" and self.harmonics > 1:
            z1 = np.asarray(z, dtype=float).reshape(-1)
            inflation = LIKELIHOOD_INFLATION if purpose == "likelihood" else FILTER_INFLATION
            x0bar, Pi0 = auto_prior(
                z1, tau=self.tau, period=self.period, R=self.base.R, inflation=inflation, harmonics=self.harmonics
            )
            if purpose == "estimate":
                Pi0 = np.diag(np.r_[1.0, 1.0, 1.0, 4.0, np.ones(self.n - 4)])
            return replace(self, prior="explicit", x0bar=x0bar, Pi0=Pi0, stationary_deviation=True)
        first = self.base.prior_for(purpose, z)
        var = _EXTRA_PAIR_VAR.get(self.prior, 1.0)
        n = self.n
        x0bar = np.concatenate([first.x0bar, np.zeros(n - 4)])
        Pi0 = np.zeros((n, n))
        Pi0[:4, :4] = first.Pi0
        Pi0[4:, 4:] = var * np.eye(n - 4)
        return replace(
            self, prior="explicit", x0bar=x0bar, Pi0=Pi0, stationary_deviation=first.stationary_deviation
        )

    # -- the system -------------------------------------------------------------------------
    def system(self, theta: np.ndarray) -> LqgSystem:
        """The 4dDRCM block at theta[:p] embedded with the rotations at period/k and the drift."""
        if self.prior != "explicit":
            raise InputError(
                f'prior "{self.prior}" depends on the data: call prior_for(purpose, z) first', field="prior"
            )
        theta = np.asarray(theta, dtype=float)
        S4 = self.base.system(theta[: self._p_base])
        if self.harmonics == 1 and not self.drift:
            return S4
        n, p = self.n, len(self.param_names)
        q4 = S4.q
        q = q4 + (1 if self.drift else 0)
        Phi = np.zeros((n, n))
        Phi[:4, :4] = S4.Phi
        for k in range(2, self.harmonics + 1):
            a = k * self.base.omega * self.tau
            i, j = self.pair_indices(k)
            Phi[i, i], Phi[i, j], Phi[j, i], Phi[j, j] = math.cos(a), -math.sin(a), math.sin(a), math.cos(a)
        Gamma = np.zeros((n, q))
        Gamma[:4, :q4] = S4.Gamma
        Q = np.zeros((q, q))
        Q[:q4, :q4] = S4.Q
        Pi0 = np.array(self.Pi0, dtype=float)
        Pi0[:4, :4] = S4.Pi0

        def pad(d4, shape):
            out = np.zeros((p,) + shape)
            out[(slice(0, self._p_base),) + tuple(slice(0, s) for s in d4.shape[1:])] = d4
            return out

        dGamma = pad(S4.dGamma, (n, q))
        if self.drift:
            root = math.sqrt(self.tau / DAY_MINUTES)
            Q[q4, q4] = 1.0
            Gamma[3, q4] = theta[-1] * root
            dGamma[-1, 3, q4] = root
        return LqgSystem(
            Phi=Phi, Gamma=Gamma, H=np.ones((1, n)), Q=Q, R=S4.R,
            x0bar=np.array(self.x0bar, dtype=float), Pi0=Pi0,
            dPhi=pad(S4.dPhi, (n, n)), dGamma=dGamma, dH=np.zeros((p, 1, n)), dQ=pad(S4.dQ, (q, q)),
            dR=pad(S4.dR, (1, 1)), dx0bar=pad(S4.dx0bar, (n,)), dPi0=pad(S4.dPi0, (n, n)),
        )  # fmt: skip

    def search_candidates(self, z: np.ndarray) -> np.ndarray:
        """The 4dDRCM's candidates (K = 1) or the same rule on a K-harmonic cosinor's residuals;
        with ``drift`` each candidate once with drift 1e-3 and once with 0.1 C per day."""
        return self.search_plan(z).candidates

    def search_plan(self, z: np.ndarray) -> SearchPlan:
        """:meth:`search_candidates` with the order of their evaluation: the 4dDRCM's plan
        (K = 1) or :func:`aqf.models.prior.grid_plan` of the K-harmonic candidates; with
        ``drift`` the plan once per drift value, each candidate's neighbours also its twin
        at the other drift value."""
        if self.harmonics == 1:
            plan = self.base.search_plan(z)
        else:
            z = np.asarray(z, dtype=float)
            z1 = z[:, 0] if z.ndim == 2 else z
            b = self.base.default_bounds()
            if self.base.estimates_noise:  # every candidate at the data's moment estimate of R
                R0 = float(np.clip(moment_noise(z1, tau=self.tau, period=self.period), b[2, 0], b[2, 1]))
                cand = search_candidates(z1, tau=self.tau, period=self.period, R=R0, harmonics=self.harmonics)
                cand = np.column_stack([cand, np.full(len(cand), R0)])
            else:
                cand = search_candidates(z1, tau=self.tau, period=self.period, R=self.base.R, harmonics=self.harmonics)
            plan = grid_plan(np.clip(cand, b[:, 0], b[:, 1]))
        return _with_drift_layers(plan) if self.drift else plan

    # -- the wave -----------------------------------------------------------------------
    def wave_coefficients(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(A_k, B_k), k = 1..K, of the wave sum_k A_k cos(k omega u) + B_k sin(k omega u)
        u minutes after the sample of the state x: A_k = x_i + x_j, B_k = x_i - x_j for
        the pair (i, j) of harmonic k (the rotation of eq. 3 maps x_i + x_j that way)."""
        idx = [self.pair_indices(k) for k in range(1, self.harmonics + 1)]
        A = np.array([x[i] + x[j] for i, j in idx])
        B = np.array([x[i] - x[j] for i, j in idx])
        return A, B

    def rhythm(self, x: np.ndarray, index: int) -> Rhythm:
        """Amplitude (peak-to-trough / 2) and peak time of the whole wave from the state at ``index``.

        K = 1: the 4dDRCM's closed form. K > 1: the wave over one period on a grid of
        2880 points, its maximum and minimum each refined by a bounded scalar search within
        one grid step.
        """
        if self.harmonics == 1:
            return self.base.rhythm(x[:4], index)
        A, B = self.wave_coefficients(x)
        k = np.arange(1, self.harmonics + 1)
        w = self.base.omega

        def wave(u):
            return float(A @ np.cos(k * w * u) + B @ np.sin(k * w * u))

        u = np.linspace(0.0, self.period, _WAVE_GRID, endpoint=False)
        values = np.cos(np.outer(u, k) * w) @ A + np.sin(np.outer(u, k) * w) @ B
        step = self.period / _WAVE_GRID

        def refine(i0, sign):
            res = minimize_scalar(
                lambda v: -sign * wave(v), bounds=(u[i0] - step, u[i0] + step), method="bounded",
                options={"xatol": 1e-6},
            )  # fmt: skip
            return res.x, sign * -res.fun

        u_max, v_max = refine(int(np.argmax(values)), 1.0)
        _, v_min = refine(int(np.argmin(values)), -1.0)
        return Rhythm(0.5 * (v_max - v_min), (index * self.tau + u_max) % self.period, self.period)
