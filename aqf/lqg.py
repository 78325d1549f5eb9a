"""The parametrised discrete LQG system S(theta) of eq. 1 with its theta-derivatives.

A model family (``aqf.models.drcm4`` is one) is anything that satisfies
:class:`ParametrisedModel`: it turns theta into an :class:`LqgSystem`, the matrices of
eq. 1 at theta together with their partial derivatives, which is all that the filters
(Algorithms 1-2), the AQF and the identification need, and it says which parts of the
state :func:`aqf.estimate` reports. Another family is a new module implementing the
protocol (``tests/reference/ar1_level.py`` is a second, small one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple, Protocol, Sequence, runtime_checkable

import numpy as np

from .errors import InputError, ParameterDomainError

__all__ = [
    "LqgSystem",
    "ParametrisedModel",
    "Purpose",
    "PURPOSES",
    "StateReadout",
    "Rhythm",
    "SearchPlan",
    "check_theta",
    "check_series",
]


@dataclass(frozen=True)
class LqgSystem:
    """x[t+1] = Phi x[t] + Gamma w[t], z[t] = H x[t] + v[t] (eq. 1, docs/method.md section 1).

    w ~ N(0, Q), v ~ N(0, R), x[0] ~ N(x0bar, Pi0). Each ``d*`` array holds the partial
    derivatives with respect to theta_1..theta_p along its leading axis.

    Shapes: Phi (n, n), Gamma (n, q), H (m, n), Q (q, q), R (m, m), x0bar (n,), Pi0 (n, n);
    dPhi (p, n, n), dGamma (p, n, q), dH (p, m, n), dQ (p, q, q), dR (p, m, m),
    dx0bar (p, n), dPi0 (p, n, n).
    """

    Phi: np.ndarray
    Gamma: np.ndarray
    H: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    x0bar: np.ndarray
    Pi0: np.ndarray
    dPhi: np.ndarray
    dGamma: np.ndarray
    dH: np.ndarray
    dQ: np.ndarray
    dR: np.ndarray
    dx0bar: np.ndarray
    dPi0: np.ndarray

    @property
    def n(self) -> int:
        return self.Phi.shape[0]

    @property
    def m(self) -> int:
        return self.H.shape[0]

    @property
    def q(self) -> int:
        return self.Gamma.shape[1]

    @property
    def p(self) -> int:
        return self.dPhi.shape[0]


#: What a prior is resolved for: the AQF (and the filter passes of the identification),
#: the likelihood of method "mle", and the state estimate of :func:`aqf.estimate`. A model
#: may give each purpose its own data-derived prior (the 4dDRCM "auto" prior does).
Purpose = Literal["aqf", "likelihood", "estimate"]
PURPOSES: tuple[Purpose, ...] = ("aqf", "likelihood", "estimate")


class StateReadout(NamedTuple):
    """Which linear functionals of the state :func:`aqf.estimate` reports, as (n,) weights.

    The quantity is ``weights @ x`` and its variance ``weights @ P @ weights``; a model
    without such a component gives None, and the matching fields of the estimate are None.
    """

    daily_mean: np.ndarray
    """The daily mean (MESOR) of the temperature."""
    circadian: np.ndarray | None
    """The circadian wave."""
    deviation: np.ndarray | None
    """The thermoregulation deviation (the stochastic part of the signal)."""


class Rhythm(NamedTuple):
    """The circadian wave read off one filtered state."""

    amplitude: float
    """Half the peak-to-trough range of the wave (C)."""
    peak_minutes: float
    """Time of a peak of the wave in minutes after the first sample, in [0, period)."""
    period: float
    """Its period in minutes."""


class SearchPlan(NamedTuple):
    """The starting candidates of :func:`aqf.identify`'s search and the order of their evaluation.

    The search evaluates theta0 and the candidates ``first`` (values only), then, as long
    as the best value so far belongs to a candidate with neighbours not yet evaluated,
    those neighbours: a descent over the graph ``neighbours`` that ends at a candidate no
    neighbour of which is better. The local optimizer starts from the best value found.
    With every candidate in ``first`` (and no neighbours) the start is the best of all.
    """

    candidates: np.ndarray
    """(c, p) the candidates, rows of theta inside ``default_bounds()``."""
    first: tuple[int, ...]
    """The candidates evaluated in the first round, with theta0."""
    neighbours: tuple[tuple[int, ...], ...]
    """Per candidate, those evaluated next when it holds the best value so far."""

    @classmethod
    def every(cls, candidates) -> "SearchPlan":
        """The plan that evaluates every candidate in the first round (the best of all)."""
        candidates = np.asarray(candidates, dtype=float)
        return cls(candidates, tuple(range(len(candidates))), ((),) * len(candidates))


@runtime_checkable
class ParametrisedModel(Protocol):
    """What a model family provides to the filters, the identification and the estimate.

    Generic code (:mod:`aqf.functional`, :mod:`aqf.identify`, :mod:`aqf.estimate`,
    :mod:`aqf.batch`, :mod:`aqf.simulate`) uses these members and nothing else. theta may
    hold any parameters of the system, including the measurement noise R (``system``
    then fills ``dR``); its length p is ``len(param_names)``.

    A model is an immutable value (a frozen dataclass, as the 4dDRCM is): ``system``
    gives the same matrices for the same theta every time, and :mod:`aqf.functional`
    remembers what it derived from a model object (its prepared problem, S(theta), W*)
    for the next call with the same object.
    """

    param_names: tuple[str, ...]
    """Names of theta's components, in order."""

    tau: float
    """Sampling interval of the series in minutes."""

    period: float | None
    """Period of the model's rhythm in minutes (the circadian period), or None for a model
    without one (a series shorter than it gets the ``shorter_than_one_period`` warning)."""

    scale_parameter: int | None
    """Index in theta of the process-noise scale that the AQF may leave unidentified
    (``identify``'s scale fallback fixes it by mean(r^2 / B) = 1), or None."""

    constant_mean: bool
    """Whether the daily mean is constant over the series (no process noise on it), so that
    the per-day means of :func:`aqf.scan_steps` differ only by the steps it finds."""

    noise_parameter: int | None
    """Index in theta of the measurement-noise variance R when theta includes it, or None.
    The AQF does not see the absolute scale of the noise (docs/method.md, section 10.1), so
    :mod:`aqf.objective` adds the innovation-variance condition to its residuals then."""

    @property
    def observability_indices(self) -> tuple[int, ...] | None:
        """Known partial observability indices p_j (eq. 6), one per output, or None to
        compute them from the system (then the model has one output)."""

    def system(self, theta: np.ndarray) -> LqgSystem:
        """The LQG system S(theta) with its derivatives; the prior must be resolved
        (a model returned by :meth:`prior_for` or :meth:`with_initial_state`)."""

    def prior_for(self, purpose: Purpose, z: np.ndarray) -> "ParametrisedModel":
        """The same model with its initial condition (x0bar, Pi0) fixed for the series
        ``z`` ((N, m), NaN where missing) and the purpose; a model whose prior is already
        fixed returns itself."""

    def with_initial_state(self, x0: np.ndarray) -> "ParametrisedModel":
        """The same model started at the known state x0, so that ``system`` needs no
        series (:func:`aqf.simulate` uses its dynamics)."""

    def true_initial_state(self) -> np.ndarray:
        """The initial state of a simulation when none is given (eq. 5 for the 4dDRCM);
        an InputError naming the missing field when the model does not know it."""

    def default_theta0(self) -> np.ndarray:
        """(p,) the start of the identification when the caller gives none."""

    def default_bounds(self) -> np.ndarray:
        """(p, 2) array of [low, high] per parameter, 0 < low < high, inside the domain."""

    def check_domain(self, theta: np.ndarray, field: str = "theta") -> None:
        """Raise ParameterDomainError (``.field`` = ``field``) when theta is outside the
        parameter domain."""

    def min_samples(self) -> int:
        """The fewest measured samples that a series needs for the identification."""

    def search_plan(self, z: np.ndarray) -> SearchPlan:
        """The starting candidates of the identification's search, derived from the series
        ``z`` ((N, m)) alone, inside ``default_bounds()``, with the order of their evaluation
        (:class:`SearchPlan`; ``SearchPlan.every(candidates)`` evaluates all of them)."""

    @property
    def readout(self) -> StateReadout:
        """The components of the state that :func:`aqf.estimate` reports."""

    def rhythm(self, x: np.ndarray, index: int) -> Rhythm | None:
        """The circadian wave of the state x filtered at sample ``index``, or None for a
        model without one."""


def check_theta(theta: Sequence[float] | np.ndarray, p: int, field: str = "theta") -> np.ndarray:
    """theta as a finite float array of shape (p,), or an InputError naming ``field``.

    A float64 vector of that shape is returned as it is once its values are seen finite
    (the first check of the general path, in floats).
    """
    if type(theta) is np.ndarray and theta.dtype == np.float64 and theta.shape == (p,):
        if all(math.isfinite(v) for v in theta.tolist()):
            return theta
    try:
        arr = np.asarray(theta, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{field} must be {p} numbers: {exc}", field=field) from None
    if arr.shape != (p,):
        raise InputError(f"{field} must have shape ({p},), got {arr.shape}", field=field)
    if not np.isfinite(arr).all():
        raise ParameterDomainError(f"{field} must be finite, got {arr.tolist()}", field=field)
    return arr


def check_series(z: Sequence[float] | np.ndarray, m: int, min_samples: int, field: str = "z") -> np.ndarray:
    """The measurements as a float array (N, m); NaN marks a missing sample.

    Raises InputError for a wrong shape or infinite values and SeriesTooShortError when
    fewer than ``min_samples`` samples are present.
    """
    from .errors import SeriesTooShortError

    try:
        arr = np.array(z, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{field} must be numbers (NaN for a missing sample): {exc}", field=field) from None
    if arr.ndim == 1 and m == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[1] != m:
        raise InputError(
            f"{field} must have shape (N,) or (N, {m}), got {np.shape(z)}", field=field
        )
    if np.any(np.isinf(arr)):
        raise InputError(f"{field} has infinite values (use NaN for a missing sample)", field=field)
    present = int(np.sum(np.all(np.isfinite(arr), axis=1)))
    if present == 0:
        raise SeriesTooShortError(f"{field} has no measurement (all missing)", field=field)
    if present < min_samples:
        raise SeriesTooShortError(
            f"{field} has {present} measured samples; at least {min_samples} are needed",
            field=field,
        )
    return arr
