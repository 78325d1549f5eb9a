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

For the 4dDRCM sizes a full pass is one compiled call (:func:`aqf._lockstep.lockstep_full`:
the filter with its sensitivities, W* and its test, the windows, f and df/dtheta, the
sums), one lane for :meth:`Objective.evaluate` and many for :func:`evaluate_many` (the full
passes of many subjects at once); a lane's results are the same bits alone and in a batch.
Other models and the numpy reference (:mod:`aqf.backend`) take the one-by-one pass.

Under the lockstep driver of :func:`aqf.identify_many` (:mod:`aqf._lockstep_driver`: each
subject of a chunk runs :func:`aqf.identify` in a greenlet of its own), an objective hands
the passes it needs to the driver instead of making them at once: a full pass
(:meth:`Objective.evaluate` when not memoised), which the driver makes for many subjects
by :func:`evaluate_many`, and the compiled lanes of :meth:`Objective.values_only`, which it
runs with other subjects' lanes in one :func:`aqf._lockstep.lockstep_values` call. The
counts, the memo and the callback are what the objective's own passes give.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Sequence

import greenlet
import numpy as np

from . import _lockstep
from ._kernels import kernel_covers
from .backend import uses_reference
from .covariance import fisher_information
from .functional import (
    CONDITION_WEIGHT,
    _system_at,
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
from .observability import _RANK_RTOL, check_observable
from .udfilter import UDFilterRun

__all__ = ["Evaluation", "Objective", "evaluate_many"]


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
        self._prepared: tuple[bytes, tuple | None] | None = None
        """(theta's bytes, its pass) that :func:`evaluate_many` made for the next :meth:`evaluate`."""
        self._driver = getattr(greenlet.getcurrent(), "lockstep_driver", None)
        """The lockstep driver of the subject this objective belongs to (made in its greenlet), or None."""

    # -- passes ------------------------------------------------------------------------
    @property
    def _with_condition(self) -> bool:
        return self.method == "aqf" and self.problem.model.noise_parameter is not None

    @property
    def _lane_objective(self) -> str:
        """What a compiled lane computes for this objective (:data:`aqf._lockstep.OBJECTIVES`)."""
        return "mle" if self.method == "mle" else ("aqf+condition" if self._with_condition else "aqf")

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
            v, _ = self._lockstep_values(
                systems, np.broadcast_to(z, (len(systems),) + z.shape), self.problem.structure.rows,
                objective=self._lane_objective, burn_in=self.burn_in, weight=CONDITION_WEIGHT,
            )  # fmt: skip
            v[~np.isfinite(v)] = np.inf
            values[lanes] = v
        return values

    def _lockstep_values(self, systems, z_lanes, rows, **kwargs):
        """:func:`aqf._lockstep.lockstep_values`, run by the lockstep driver with other subjects'
        lanes when there is one."""
        if self._driver is not None:
            out = self._driver.values(systems, z_lanes, rows, **kwargs)
            if out is not None:
                return out
        return _lockstep.lockstep_values(systems, z_lanes, rows, **kwargs)

    def evaluate(self, u: np.ndarray) -> Evaluation:
        """The full pass at u, memoised: repeated calls at the same u cost nothing."""
        key = np.asarray(u, dtype=float).tobytes()
        if key != self._key or self._last is None:
            handed = None if self._driver is None else self._driver.full_pass(self, u)
            if handed is not None:  # the driver made it by evaluate_many: counted, memoised
                return handed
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
        """The :class:`Evaluation` at theta and the filter run it came from: the pass that
        :func:`evaluate_many` prepared for this theta, else one lane of the compiled full
        pass (:func:`aqf._lockstep.lockstep_full`), else (other sizes, the numpy reference,
        a failed lane, which raises its error here) :meth:`_full_pass_one_by_one`."""
        prepared, self._prepared = self._prepared, None
        if prepared is not None and prepared[0] == theta.tobytes():
            lane = prepared[1]
        else:
            lane = _lane_passes([self], [theta])[0]
        return self._full_pass_one_by_one(theta) if lane is None else lane

    def _full_pass_one_by_one(self, theta: np.ndarray):
        """:meth:`_full_pass` by the filter kernel, the window kernel and numpy around them."""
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

    def _lane_kind(self, packed: np.ndarray | None) -> tuple | None:
        """What groups this objective's full pass with others in one compiled call (the
        series length, p, the objective of :data:`aqf._lockstep.OBJECTIVES`, the rows of W*,
        the burn-in), or None when the compiled full pass does not cover it."""
        if packed is None or uses_reference() or self.method not in ("aqf", "mle"):
            return None
        return (self.problem.z.shape, packed.shape[0], self._lane_objective, self.problem.structure.rows,
                self.burn_in)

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


def evaluate_many(objectives: Sequence[Objective], U: Sequence[np.ndarray]) -> list[Evaluation]:
    """``[objectives[i].evaluate(U[i]) for i ...]``, the full passes in compiled lanes.

    Each objective ends in the state its own :meth:`Objective.evaluate` leaves (the pass
    counted, the memo, the callback, the run that :meth:`Objective.condition` reads), and
    each Evaluation is the one of that call bit for bit: the passes of the objectives the
    compiled full pass covers (:meth:`Objective._lane_kind`) run as lanes of one call of
    :func:`aqf._lockstep.lockstep_full` per kind, and ``evaluate`` of one objective runs
    the same code with one lane; a lane's results never depend on the other lanes. The
    others, and a lane that fails (which raises its error in the order of the loop),
    take the one-by-one pass.

    The lockstep driver (:mod:`aqf._lockstep_driver`) sends it the full passes of one round
    that share the series' shape, the rows of W*, the number of parameters, the method, the
    burn-in and the noise parameter; when one raises, the driver reads from the counts
    which subject the exception belongs to (the last one counted, as in the loop).
    """
    if len({id(o) for o in objectives}) < len(objectives):  # one objective twice: the loop's order matters
        return [o.evaluate(u) for o, u in zip(objectives, U)]
    keys = [np.asarray(u, dtype=float).tobytes() for u in U]
    todo = [i for i, o in enumerate(objectives) if o._last is None or o._key != keys[i]]  # the memo's misses
    thetas = [np.exp(U[i]) for i in todo]
    try:
        for i, theta, lane in zip(todo, thetas, _lane_passes([objectives[i] for i in todo], thetas)):
            objectives[i]._prepared = (theta.tobytes(), lane)
        return [o.evaluate(u) for o, u in zip(objectives, U)]
    finally:
        for o in objectives:
            o._prepared = None


def _lane_passes(objectives: Sequence[Objective], thetas: Sequence[np.ndarray]) -> list[tuple | None]:
    """Per objective, ``(Evaluation, run)`` of its full pass at theta from the compiled lanes,
    or None where the one-by-one pass must run (not covered, outside the domain, a failed lane)."""
    out: list[tuple | None] = [None] * len(objectives)
    groups: dict[tuple, list[tuple[int, np.ndarray]]] = {}
    for i, (o, theta) in enumerate(zip(objectives, thetas)):
        try:
            packed = _system_at(o.problem, theta).packed
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            continue  # the one-by-one pass raises the error
        kind = o._lane_kind(packed)
        if kind is not None:
            groups.setdefault(kind, []).append((i, packed))
    for (_, _, kind, rows, burn_in), members in groups.items():
        lanes = _lockstep.lockstep_full(
            np.stack([packed for _, packed in members]),
            np.stack([objectives[i].problem.z for i, _ in members]),
            rows, objective=kind, burn_in=burn_in, weight=CONDITION_WEIGHT, rtol=_RANK_RTOL,
        )  # fmt: skip
        for l, (i, _) in enumerate(members):
            if lanes.status[l] == 0:
                out[i] = _lane_evaluation(objectives[i], thetas[i], lanes, l)
    return out


def _lane_evaluation(objective: Objective, theta: np.ndarray, lanes: "_lockstep.FullLanes", l: int) -> tuple:
    """(Evaluation, run) of lane l of a compiled full pass."""
    run = UDFilterRun(lanes.g[l], None, None, lanes.b[l], lanes.D_B[l], None, lanes.dg[l], lanes.db[l], lanes.dD_B[l])
    n_obs = int(lanes.n_obs[l])
    if objective.method == "mle":
        ev = Evaluation(theta, float(lanes.value[l]), lanes.grad[l], None, None, None, lanes.info[l], n_obs, None,
                        lanes.innovations[l])  # fmt: skip
        return ev, run
    res = AqfResiduals(lanes.eps[l], lanes.deps[l], float(lanes.n_windows[l]))
    k = int(lanes.n_f[l])
    cond = None
    if objective._with_condition:
        cond = InnovationCondition(float(lanes.condition[l]), lanes.condition_grad[l], lanes.condition_terms[l])
    ev = Evaluation(theta, float(lanes.value[l]), lanes.grad[l], res, lanes.f[l, :k], lanes.jac[l, :k], None, n_obs,
                    cond, lanes.innovations[l])  # fmt: skip
    return ev, run
