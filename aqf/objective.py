"""The objective of :func:`aqf.identify` in u = log(theta), evaluated by counted filter passes.

One full pass of the adaptive UD filter (Algorithm 2) at theta gives the value, the
gradient and, for the AQF, the window residuals with their Jacobian (eq. 15, 21), or, for
the likelihood, the expected information. When theta includes the measurement noise R
(``model.noise_parameter``), the AQF's residual vector ends with one more entry, the
innovation-variance condition w log mean(r^2 / B) (:data:`aqf.functional.CONDITION_WEIGHT`):
the AQF fixes the filter's gain and this entry the scale (docs/method.md, section 10.1).

:class:`Objective` memoises the last full pass as an :class:`Evaluation` (the optimizers ask for value, gradient and curvature at the same
u in turn) and counts every pass it makes, value-only passes included, so that
``FitResult.n_evaluations`` is the true cost of a fit.

The chain rule dJ/du = theta * dJ/dtheta keeps the Algorithm-2 gradient exact in u.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

from . import _lockstep
from ._kernels import kernel_covers
from .backend import uses_reference
from .covariance import fisher_information
from .functional import (
    CONDITION_WEIGHT,
    AqfResiduals,
    InnovationCondition,
    Problem,
    innovation_condition,
    lane_system,
    loglikelihood,
    loglikelihood_from_run,
    residuals_from_run,
    run_filter,
)
from .observability import check_observable

__all__ = ["Evaluation", "Objective"]


class Evaluation(NamedTuple):
    """One full (value and sensitivities) pass of the objective at theta."""

    theta: np.ndarray
    """(p,) where the pass was made."""
    value: float
    """J(theta) (eq. 17) for "aqf"; minus the log-likelihood per measured sample for "mle"."""
    grad_theta: np.ndarray
    """(p,) dvalue/dtheta (eq. 20 for "aqf")."""
    residuals: AqfResiduals | None
    """"aqf": the window residuals eps and deps of the pass (eq. 15, 21); None for "mle"."""
    f: np.ndarray | None
    """"aqf": the stacked residual vector with 0.5 |f|^2 = J; None for "mle"."""
    jac_theta: np.ndarray | None
    """"aqf": df/dtheta, (len(f), p); None for "mle"."""
    info_theta: np.ndarray | None
    """"mle": the expected information per measured sample, (p, p); None for "aqf"."""
    n_obs: int
    """Measured scalar samples of the series."""
    condition: InnovationCondition | None
    """"aqf" with R estimated: the innovation-variance condition (the last entry of f)."""
    innovations: np.ndarray
    """(N, m) standardized innovations r / sqrt(B) (whitened: sqrt(D_B) b), NaN where missing."""


class Objective:
    """The AQF or the negative log-likelihood per sample at u = log(theta).

    Parameters
    ----------
    problem : the prepared model and series (:func:`aqf.prepare`).
    method : "aqf" or "mle".
    burn_in : AQF windows left out at the start.
    callback : called as callback(theta, value) after each full pass at a new theta.
    """

    def __init__(
        self,
        problem: Problem,
        method: str,
        burn_in: int,
        callback: Callable[[np.ndarray, float], None] | None = None,
    ):
        self.problem, self.method, self.burn_in = problem, method, burn_in
        self.callback = callback
        self.n_evaluations = 0
        """Filter passes of every kind."""
        self.n_value_evaluations = 0
        """Value-only passes among them (the search, the scale condition)."""
        self._key: bytes | None = None
        self._last: Evaluation | None = None
        self._last_run = None
        self._last_condition: InnovationCondition | None = None
        self._last_jac_u: np.ndarray | None = None

    # -- passes ------------------------------------------------------------------------
    @property
    def _with_condition(self) -> bool:
        return self.method == "aqf" and self.problem.model.noise_parameter is not None

    def value_only(self, u: np.ndarray) -> float:
        """Objective without sensitivities (for the search); inf outside the domain."""
        theta = np.exp(u)
        self._count_value_pass()
        try:
            system, run = run_filter(self.problem, theta, sensitivities=False)
            if self.method == "aqf":
                v = residuals_from_run(self.problem, system, run, burn_in=self.burn_in).value()
                if self._with_condition:
                    v += 0.5 * (CONDITION_WEIGHT * innovation_condition(run).value) ** 2
            else:
                ll = loglikelihood_from_run(run)
                v = -ll.value / ll.n_obs
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            return np.inf
        return float(v) if np.isfinite(v) else np.inf

    def values_only(self, U: np.ndarray) -> np.ndarray:
        """:meth:`value_only` at every row of U (k, p), in one compiled lockstep call.

        The lanes of :func:`aqf._lockstep.lockstep_values`: each row's filter pass is the
        one-by-one pass bit for bit and its value equals :meth:`value_only` to rounding
        (:data:`aqf._lockstep.VALUE_RTOL`); inf where :meth:`value_only` gives inf (outside
        the domain, a failed factorisation, for the AQF an unobservable theta, no window). Counts k value-only
        passes. Under the numpy reference (:mod:`aqf.backend`), or for a series the kernel
        does not cover, it is :meth:`value_only` row by row.
        """
        U = np.atleast_2d(np.asarray(U, dtype=float))
        z = self.problem.z
        if uses_reference() or not kernel_covers(z):
            return np.array([self.value_only(u) for u in U])
        self.n_evaluations += len(U)
        self.n_value_evaluations += len(U)
        values = np.full(len(U), np.inf)
        systems, lanes = [], []
        for i, u in enumerate(U):
            try:
                system = lane_system(self.problem, np.exp(u))
                if self.method == "aqf":  # the rule of residuals_from_run: W*'s rows independent
                    check_observable(system.Phi, system.H, self.problem.structure)
            except (np.linalg.LinAlgError, ValueError, FloatingPointError):
                continue
            systems.append(system)
            lanes.append(i)
        if systems:
            kind = "mle" if self.method == "mle" else ("aqf+condition" if self._with_condition else "aqf")
            v, _ = _lockstep.lockstep_values(
                systems, np.broadcast_to(z, (len(systems),) + z.shape), self.problem.structure.rows,
                objective=kind, burn_in=self.burn_in, weight=CONDITION_WEIGHT,
            )  # fmt: skip
            v[~np.isfinite(v)] = np.inf
            values[lanes] = v
        return values

    def evaluate(self, u: np.ndarray) -> Evaluation:
        """The full pass at u, memoised: repeated calls at the same u cost nothing."""
        key = np.asarray(u, dtype=float).tobytes()
        if key != self._key or self._last is None:
            theta = np.exp(u)
            self.n_evaluations += 1
            self._last, self._last_run = self._full_pass(theta)
            self._last_condition = self._last.condition
            self._last_jac_u = None
            self._key = key
            if self.callback is not None:
                self.callback(theta, self._last.value)
        return self._last

    def condition(self, u: np.ndarray) -> InnovationCondition:
        """The innovation-variance condition log mean(r^2 / B) with its gradient dc/dtheta,
        from the full pass at u (:meth:`evaluate`, memoised: no pass of its own when that
        pass is already made). The AQF scale fallback solves c = 0 for the scale."""
        self.evaluate(u)
        if self._last_condition is None:
            self._last_condition = innovation_condition(self._last_run)
        return self._last_condition

    def _full_pass(self, theta: np.ndarray):
        """The :class:`Evaluation` at theta and the filter run it came from."""
        system, run = run_filter(self.problem, theta, sensitivities=True)
        innovations = run.b * np.sqrt(run.d_B)
        if self.method == "aqf":
            res = residuals_from_run(self.problem, system, run, burn_in=self.burn_in)
            f, jac = res.least_squares()
            cond = None
            if self._with_condition:
                cond = innovation_condition(run)
                f = np.r_[f, CONDITION_WEIGHT * cond.value]
                jac = np.vstack([jac, CONDITION_WEIGHT * cond.gradient])
            n_obs = int(np.isfinite(run.b).sum())
            ev = Evaluation(theta, 0.5 * float(f @ f), jac.T @ f, res, f, jac, None, n_obs, cond, innovations)
            return ev, run
        ll = loglikelihood_from_run(run)
        n = ll.n_obs
        ev = Evaluation(
            theta, -ll.value / n, -ll.gradient / n, None, None, None, fisher_information(run) / n, n, None, innovations
        )
        return ev, run

    def loglikelihood_gradient(self, theta: np.ndarray) -> np.ndarray:
        """d log L / dtheta at theta exactly (not through u), one counted pass."""
        self.n_evaluations += 1
        return loglikelihood(self.problem, theta).gradient

    def innovation_variance(self, theta: np.ndarray) -> float:
        """mean of r^2 / B over the measured samples (1 under the model), one value-only pass."""
        self._count_value_pass()
        try:
            _, run = run_filter(self.problem, theta, sensitivities=False)
        except (np.linalg.LinAlgError, ValueError):
            return np.nan
        m = np.isfinite(run.b)
        return float(np.mean(run.b[m] ** 2 * run.d_B[m]))

    def _count_value_pass(self) -> None:
        self.n_evaluations += 1
        self.n_value_evaluations += 1

    # -- what the local optimizers ask for (all in u) ----------------------------------
    def value(self, u: np.ndarray) -> float:
        return self.evaluate(u).value

    def grad_u(self, u: np.ndarray) -> np.ndarray:
        ev = self.evaluate(u)
        return ev.grad_theta * ev.theta  # dJ/du = theta dJ/dtheta

    def value_and_grad_u(self, u: np.ndarray) -> tuple[float, np.ndarray]:
        return self.value(u), self.grad_u(u)

    def jac_u(self, u: np.ndarray) -> np.ndarray:
        """df/du of the pass at u (read-only; made once per pass: the optimizer, its secant
        term and the stationarity check all ask for it)."""
        ev = self.evaluate(u)
        if self._last_jac_u is None:
            self._last_jac_u = ev.jac_theta * ev.theta[None, :]
            self._last_jac_u.setflags(write=False)
        return self._last_jac_u

    def info_u(self, u: np.ndarray) -> np.ndarray:
        ev = self.evaluate(u)
        return ev.info_theta * np.outer(ev.theta, ev.theta)

    def curvature_u(self, u: np.ndarray) -> np.ndarray:
        """The scale-free model of the objective in u: Gauss-Newton (AQF) or Fisher (MLE)."""
        if self.method == "aqf":
            jac = self.jac_u(u)
            return jac.T @ jac
        return self.info_u(u)
