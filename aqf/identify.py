"""Parameter identification (Algorithm 3): minimise the AQF, or maximise the likelihood.

The search runs in u = log(theta): the parameters are positive scales spanning orders of
magnitude (the paper starts from theta0 = (1e-4, 1e-4) for a truth near (0.01, 0.3)), and
the chain rule dJ/du = theta * dJ/dtheta keeps the Algorithm-2 gradient exact.

Globalisation (``search="grid"``, the default)
----------------------------------------------
Both objectives are flat and multimodal far from the truth: the AQF has a long valley
toward large sigma with shallow local minima in it, and sigma -> 0 is a critical point of
the likelihood (it is even in sigma, so its log-gradient is O(sigma^2) at the paper's
theta0 and a gradient method stops there at once). Before the local search, the
objective is therefore evaluated (values only, about a third of a full pass each) at
theta0 and at deterministic candidates that the model derives from the data
(``model.search_plan``; for the 4dDRCM a moment estimate from the cosinor
residuals and a 4 x 3 log-grid scaled by them); the local optimizer starts from the best
value found. Not every candidate need be evaluated: the model's plan
(:class:`aqf.lqg.SearchPlan`; ``SearchPlan.every`` evaluates all of them) names a first
round, evaluated with theta0 as the lanes of one compiled call
(:meth:`aqf.objective.Objective.values_only`, :mod:`aqf._lockstep`: each lane is the
one-by-one pass bit for bit, its value the same to 1e-12), and the neighbours of each
candidate, evaluated a round at a time while the best so far has some not yet evaluated
(for the 4dDRCM: the moment estimate and four middle grid cells first, then a descent on
the grid; 7-8 passes instead of 14, docs/accuracy.md). theta0 is always evaluated, so the
result is never worse (in the objective) than a plain local search started at theta0
would be at its start. ``search=None``
gives the plain local search from theta0 (the paper's Algorithm 3 verbatim).

Steps
-----
:func:`identify` validates the options (:func:`aqf.options.check_fit_options`), prepares
the series with the method's prior, picks the start (:func:`_search_start`), runs the
local optimizer, checks that its stop is stationary (:func:`_check_stationary`), computes
the covariance (:func:`aqf.covariance.estimate_covariance`), applies the AQF scale
fallback when the scale is not identified (:func:`_scale_fallback`) and assembles the
:class:`FitResult`. :class:`aqf.objective.Objective` makes and counts every filter pass.

Optimizers
----------
Chosen by name from :data:`aqf.optimizers.LOCAL_OPTIMIZERS` (the names each method allows
are :data:`aqf.options.OPTIMIZERS`): "least_squares" (AQF default, bounded Gauss-Newton with
Levenberg-Marquardt damping on the window residuals), "scoring" (MLE default, Fisher scoring: the expected information is
invariant to the parameter scale and so escapes sigma ~ 0 in one step; with the secant term
of "least_squares"), "lbfgsb" (the
analogue of the paper's fmincon), "gradient" (eq. 19 with G = I). A stop counts as
converged only if the scale-free model of the objective (Gauss-Newton or Fisher)
predicts no further decrease (:data:`aqf.optimizers.DECREMENT_TOL`).

Standard errors
---------------
"mle": the inverse observed information at theta_hat (central differences of the
analytic gradient; the expected information as fallback). "aqf": the M-estimator
sandwich A^-1 Omega A^-1 / T with the Gauss-Newton matrix A and a Newey-West long-run
variance Omega of the per-window scores. Both are asymptotic; docs/accuracy.md compares
them with the Monte-Carlo spread.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Literal, NamedTuple

import numpy as np
from scipy.optimize import brentq, minimize_scalar

from .covariance import estimate_covariance, fisher_information
from .estimate import ljung_box
from .fitwarnings import (
    FitWarning,
    bound_warning,
    collect,
    convergence_warning,
    observed_warning,
    scale_warning,
    span_warning,
    whiteness_warning,
)
from .functional import Problem, prepare
from .lqg import ParametrisedModel, Purpose, SearchPlan
from .quantisation import R_MIN, data_resolution
from .timestamps import on_model_grid
from .objective import Objective
from .optimizers import DECREMENT_TOL, LOCAL_OPTIMIZERS, LocalOutcome, newton_decrement
from .options import METHODS, OPTIMIZERS, FitOptions, check_fit_options

__all__ = ["FitResult", "identify", "METHODS", "OPTIMIZERS", "PRIOR_PURPOSE", "fisher_information"]


#: Distance in log(theta) under which an estimate counts as "on a bound" (0.1 %).
_ON_BOUND_LOG_TOL = 1e-3
#: The AQF scale fallback triggers when the scale ends on its upper bound or is not
#: significantly non-zero at the 5 % level by the AQF's own SE (1.96 SE >= scale).
_SCALE_SE_RATIO = 1.0 / 1.96
#: The scale fallback's Newton steps stop when none exceeds this in log(theta): a tenth of
#: the tolerance (1e-4) of the bracketing search they stand in for.
_FALLBACK_STEP_TOL = 1e-5
#: Newton steps (one full pass each) before the fallback brackets instead; on the benchmark
#: days they converge in 5-10.
_FALLBACK_MAX_PASSES = 10
#: Longest Newton step in log(theta) (a factor e), against overshoot far from the root.
_FALLBACK_MAX_STEP = 1.0
#: The prior each method's filter passes use (:meth:`ParametrisedModel.prior_for`): a caller
#: that resolves the model on the series itself (to read the defaults the series sets, such as
#: the floor of R) resolves it for this purpose and hands identify the resolved model.
PRIOR_PURPOSE: dict[str, Purpose] = {"aqf": "aqf", "mle": "likelihood"}


@dataclass(frozen=True)
class FitResult:
    """The outcome of :func:`identify`.

    Attributes
    ----------
    theta : (p,) estimate, in the order of ``model.param_names`` ([lambda per minute,
        sigma in C] for the 4dDRCM).
    std_errors : (p,) standard errors (NaN where the information matrix is singular).
    covariance : (p, p) their covariance matrix.
    objective : J(theta) for "aqf", minus the log-likelihood per sample for "mle".
    gradient_norm : |dJ/dtheta| at theta (Euclidean, in theta units).
    n_evaluations : filter passes of every kind (value-only passes of the search included).
    n_iterations : optimizer iterations.
    converged : the local optimizer met its tolerance (not a budget stop).
    message : the optimizer's reason.
    on_bound : per parameter, whether theta ends on a bound.
    method, optimizer : what was used.
    start : (p,) where the local search started (theta0, or the best search candidate).
    theta0 : (p,) the user's start.
    search : the globalisation used ("grid" or None).
    n_search_evaluations : value-only filter passes spent by the search.
    scale_calibrated : (AQF) the noise scale was not identified by the AQF and was fixed by
        the innovation-variance condition instead (see :func:`identify`, ``scale_fallback``).
    warnings : what a user must know about this fit (:mod:`aqf.fitwarnings`: not white,
        sigma not identified, on a bound, not converged, shorter than one period, few
        observed); a fit with warnings is still a result.
    """

    theta: np.ndarray
    std_errors: np.ndarray
    covariance: np.ndarray
    objective: float
    gradient_norm: float
    n_evaluations: int
    n_iterations: int
    converged: bool
    message: str
    on_bound: tuple[bool, ...]
    method: str
    optimizer: str
    start: np.ndarray | None = None
    theta0: np.ndarray | None = None
    search: str | None = None
    n_search_evaluations: int = 0
    scale_calibrated: bool = False
    warnings: tuple[FitWarning, ...] = ()


def identify(
    model: ParametrisedModel,
    z,
    theta0=None,
    *,
    method: Literal["aqf", "mle"] = "aqf",
    optimizer: str | None = None,
    bounds=None,
    search: str | None = "grid",
    burn_in: int = 0,
    max_evaluations: int = 200,
    tol: float = 1e-10,
    callback: Callable[[np.ndarray, float], None] | None = None,
    scale_fallback: bool = True,
    tz=None,
) -> FitResult:
    """Identify theta from the series z (Algorithm 3).

    Parameters
    ----------
    model : ParametrisedModel, e.g. :class:`aqf.Drcm4`; its prior is resolved on ``z``.
    z : (N,) array_like, NaN for missing samples; or a pandas Series with a DatetimeIndex,
        put on the model's grid by :func:`aqf.timestamps.on_model_grid` (missing slots NaN,
        the index's interval must equal ``model.tau``).
    theta0 : (p,) start, inside ``bounds``; default ``model.default_theta0()`` (the
        paper's (1e-4, 1e-4) for the 4dDRCM).
    method : "aqf" (minimise eq. 17) or "mle" (maximise the prediction-error likelihood).
    optimizer : see the module docstring; default "least_squares" for "aqf", "scoring" for "mle".
    bounds : (p, 2) [low, high] per parameter, low > 0; default ``model.default_bounds()``.
    search : "grid" (default): start the local search from the best of theta0 and the
        model's data-derived candidates (module docstring); None: from theta0 itself.
    burn_in : AQF windows left out at the start (the filter's transient).
    max_evaluations : budget of filter passes (search included).
    tol : relative tolerance on the objective / step.
    callback : called as callback(theta, objective) after each full evaluation at a new theta.
    scale_fallback : (AQF, models with a ``scale_parameter``, e.g. sigma of the 4dDRCM) the
        AQF compares predicted means only, so it identifies the filter gain, and when
        sigma^2 >> R the gain saturates and J is flat in sigma (the fit runs to the bound).
        If a converged fit's scale ends on its upper bound or is not significantly non-zero
        (1.96 SE >= estimate, the AQF's sandwich SE), fix it by the
        innovation-variance condition mean(r^2 / B) = 1 and re-minimise the AQF over the
        other parameters (``FitResult.scale_calibrated``; message says so).
    tz : zone of naive timestamps of a timestamped ``z`` (an IANA name or a tzinfo).

    With R estimated (``aqf.Drcm4(R="estimate")``), the default bounds and theta0 come
    from the model resolved on ``z``: the lower bound of R is the floor that the data's
    resolution sets (:func:`aqf.quantisation.noise_floor`).

    Returns
    -------
    FitResult

    Raises
    ------
    InputError, SeriesTooShortError, ParameterDomainError, UnobservableError
    """

    def options(m: ParametrisedModel) -> FitOptions:
        return check_fit_options(
            m, theta0=m.default_theta0() if theta0 is None else theta0, method=method, optimizer=optimizer,
            bounds=bounds, search=search, burn_in=burn_in, max_evaluations=max_evaluations,
        )  # fmt: skip

    opts = options(model)
    z, _ = on_model_grid(model, z, tz=tz)
    problem = prepare(model, z, purpose=PRIOR_PURPOSE[opts.method])
    if _defaults_differ(model, problem.model, bounds is None, theta0 is None):  # the series narrows them (R's floor)
        opts = options(problem.model)
    obj = Objective(problem, opts.method, opts.burn_in, callback)
    lo, hi = np.log(opts.bounds[:, 0]), np.log(opts.bounds[:, 1])
    start = _search_start(obj, opts)
    local = LOCAL_OPTIMIZERS[opts.optimizer](
        obj, start.u, lo, hi, budget=max(opts.max_evaluations - start.n_search, 1),
        max_evaluations=opts.max_evaluations, tol=tol,
    )  # fmt: skip
    local = _check_stationary(obj, local, lo, hi)
    cov = estimate_covariance(obj, obj.evaluate(local.u))
    calibrated = scale_fallback and _scale_not_identified(obj, local, cov, hi)
    if calibrated:
        fallback = _scale_fallback(obj, local.u, lo, hi)
        calibrated = fallback is not None
        if calibrated:
            local, cov = _calibrated_fit(obj, local, fallback)
    return _result(obj, opts, start, local, cov, lo, hi, calibrated)


def _defaults_differ(model: ParametrisedModel, resolved: ParametrisedModel, bounds: bool, theta0: bool) -> bool:
    """Whether the resolved model changes a default the fit takes (``bounds``, ``theta0``: it
    takes that default), so that the options must be checked again for it."""
    if resolved is model:
        return False
    if bounds and not np.array_equal(resolved.default_bounds(), model.default_bounds()):
        return True
    return theta0 and not np.array_equal(resolved.default_theta0(), model.default_theta0())


class _Start(NamedTuple):
    u: np.ndarray
    """Where the local search starts, in log(theta)."""
    theta: np.ndarray
    """The same in theta (``FitResult.start``)."""
    n_search: int
    """Value-only passes the search spent."""


def _search_start(obj: Objective, opts: FitOptions) -> _Start:
    """theta0, or the best value the search over the model's plan finds when ``opts.search == "grid"``."""
    u0 = np.log(opts.theta0)
    if opts.search == "grid":
        plan = _plan(obj.problem, opts.bounds)
        cands = np.log(plan.candidates)
        best = _descend(obj, plan._replace(candidates=cands), u0)
        if best is not None:
            return _Start(cands[best], np.exp(cands[best]), obj.n_value_evaluations)
    return _Start(u0, opts.theta0.copy(), obj.n_value_evaluations)


def _descend(obj: Objective, plan: SearchPlan, u0: np.ndarray) -> int | None:
    """The index of the best candidate the descent over ``plan`` (candidates in log(theta))
    finds, or None when theta0 is at least as good.

    The plan's first candidates are evaluated with theta0 as the lanes of one call, then
    the neighbours of the best so far, a round at a time (:class:`aqf.lqg.SearchPlan`),
    until the best is theta0 or has no neighbour left to evaluate; ties go to theta0, then
    to the lower candidate index, as an argmin over all the values would.
    """
    cands = plan.candidates
    values = np.full(len(cands), np.inf)
    evaluated = np.zeros(len(cands), dtype=bool)
    first = list(plan.first)
    v = obj.values_only(np.vstack([u0[None, :], cands[first]]))  # theta0 and the first round as lanes of one call
    v0, values[first], evaluated[first] = v[0], v[1:], True
    while True:
        best = int(np.argmin(values))
        if not (np.isfinite(values[best]) and values[best] < v0):
            return None
        new = [k for k in plan.neighbours[best] if not evaluated[k]]
        if not new:
            return best
        values[new], evaluated[new] = obj.values_only(cands[new]), True


def _plan(problem: Problem, b: np.ndarray) -> SearchPlan:
    """The model's search plan, the candidates (rows of theta) clipped to the bounds."""
    plan = problem.model.search_plan(problem.z)
    cand = np.asarray(plan.candidates, dtype=float).reshape(-1, b.shape[0])
    return plan._replace(candidates=np.clip(cand, b[:, 0], b[:, 1]))


def _check_stationary(obj: Objective, local: LocalOutcome, lo: np.ndarray, hi: np.ndarray) -> LocalOutcome:
    """The optimizer's outcome, not converged if the objective is not finite at its last
    iterate or the scale-free model of the objective predicts a further decrease there."""
    ev = obj.evaluate(local.u)
    if not (np.isfinite(ev.value) and np.all(np.isfinite(ev.grad_theta))):
        return local._replace(converged=False, message="the objective is not finite at the last iterate")
    if local.converged:
        dec = _predicted_decrease(obj, local.u, lo, hi)
        if not dec <= DECREMENT_TOL * (1.0 + abs(ev.value)):
            kind = "Gauss-Newton" if obj.method == "aqf" else "Fisher"
            return local._replace(
                converged=False,
                message=f"{local.message}; but not stationary: the {kind} model predicts a further decrease "
                f"of {dec:.3g} (the gradient is tiny only in theta units)",
            )
    return local


def _predicted_decrease(obj: Objective, u: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """g^T A^+ g / 2 over the free variables (A = Gauss-Newton / Fisher matrix in log(theta))."""
    ev = obj.evaluate(u)
    g = obj.grad_u(u)
    A = obj.curvature_u(u)
    free = [not ((x <= a + 1e-9 and d > 0) or (x >= b - 1e-9 and d < 0))
            for x, d, a, b in zip(u.tolist(), g.tolist(), lo.tolist(), hi.tolist())]  # fmt: skip
    if not any(free):
        return 0.0  # every parameter on a bound with the gradient pointing out: KKT point
    if not np.all(np.isfinite(A)) or not np.isfinite(ev.value):
        return float("nan")
    return newton_decrement(A if all(free) else A[np.ix_(free, free)], g[free], rcond=1e-12)


def _scale_not_identified(obj: Objective, local: LocalOutcome, cov: np.ndarray, hi: np.ndarray) -> bool:
    """(AQF) A converged fit whose scale parameter ends on its upper bound or has 1.96 SE >= estimate."""
    k = obj.problem.model.scale_parameter
    if obj.method != "aqf" or k is None or not local.converged:
        return False
    ev = obj.evaluate(local.u)
    if not np.isfinite(ev.value):
        return False
    se_k = np.sqrt(cov[k, k]) if np.isfinite(cov[k, k]) and cov[k, k] >= 0 else np.inf
    return bool(local.u[k] >= hi[k] - _ON_BOUND_LOG_TOL or not se_k < _SCALE_SE_RATIO * ev.theta[k])


class _ScaleFallback(NamedTuple):
    u: np.ndarray
    """The refitted iterate in log(theta)."""
    se: float
    """SE of the scale parameter from the moment condition."""


def _scale_fallback(obj: Objective, u: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> _ScaleFallback | None:
    """Fix the scale parameter k by mean(r^2 / B) = 1 and re-minimise the AQF over the others.

    Newton steps from the fit's iterate (:func:`_scale_root_newton`), bracketing the
    condition over the whole box only when they do not converge
    (:func:`_scale_root_bracketed`). None when the condition has no root inside the bounds.
    """
    k = obj.problem.model.scale_parameter
    root = _scale_root_newton(obj, u, lo, hi, k)
    if root is None:
        root = _scale_root_bracketed(obj, u, lo, hi, k)
        if root is None:
            return None
    # SE of the scale from the moment condition: var(mean r^2/B) ~ 2/N under the model
    theta = obj.evaluate(root).theta
    slope = obj.condition(root).gradient[k] * theta[k]  # d log(mean) / d log(theta_k)
    n = max(int(np.isfinite(obj.problem.z).sum()), 1)
    se_k = float(theta[k] * np.sqrt(2.0 / n) / abs(slope)) if np.isfinite(slope) and slope != 0 else np.nan
    return _ScaleFallback(root, se_k)


def _scale_root_newton(obj: Objective, u: np.ndarray, lo: np.ndarray, hi: np.ndarray, k: int) -> np.ndarray | None:
    """The root of F(u) = (c(u) at k, dJ/du elsewhere), c = log mean(r^2 / B), by Newton steps
    from the fit's iterate: the fixed point the alternation of :func:`_scale_root_bracketed`
    tends to.

    Each step is one full pass: row k of dF/du is the condition's exact gradient
    (:meth:`Objective.condition`), the other rows start as the Gauss-Newton matrix and take
    Broyden's secant update after each step. Others on a bound with the gradient pointing
    out stay there. None when it does not converge in :data:`_FALLBACK_MAX_PASSES` steps, or
    a step pushes the scale out through the bound it sits on (the bracketing decides then).
    """
    u = np.clip(u, lo, hi)
    rows = prev_u = prev_F = None
    for _ in range(_FALLBACK_MAX_PASSES):
        cond = obj.condition(u)
        ev = obj.evaluate(u)
        F = ev.grad_theta * ev.theta
        F[k] = cond.value
        if not (np.all(np.isfinite(F)) and np.all(np.isfinite(cond.gradient))):
            return None
        if rows is None:
            rows = obj.curvature_u(u)
        else:
            s, y = u - prev_u, F - prev_F
            rows += np.outer(y - rows @ s, s) / (s @ s)
        M = rows.copy()
        M[k] = cond.gradient * ev.theta
        free = ~(((u <= lo + 1e-12) & (F > 0)) | ((u >= hi - 1e-12) & (F < 0)))
        free[k] = True
        step = np.zeros_like(u)
        try:
            step[free] = -np.linalg.solve(M[np.ix_(free, free)], F[free])
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(step)):
            return None
        if np.max(np.abs(step)) < _FALLBACK_STEP_TOL:
            return u
        step *= min(1.0, _FALLBACK_MAX_STEP / np.max(np.abs(step)))
        new = np.clip(u + step, lo, hi)
        if new[k] != u[k] + step[k] and new[k] == u[k]:
            return None
        prev_u, prev_F, u = u, F, new
    return None


def _scale_root_bracketed(obj: Objective, u: np.ndarray, lo: np.ndarray, hi: np.ndarray, k: int) -> np.ndarray | None:
    """The scale's condition solved over its whole bounds (Brent), then each other parameter
    re-minimised by a bounded scalar search, twice, all by value-only passes. None when the
    condition does not change sign between the bounds."""
    u = u.copy()
    others = [i for i in range(u.size) if i != k]

    def cond(uk, base):
        v = base.copy()
        v[k] = uk
        val = obj.innovation_variance(np.exp(v))
        return np.log(val) if np.isfinite(val) and val > 0 else np.nan

    for _ in range(2):
        f_lo, f_hi = cond(lo[k], u), cond(hi[k], u)
        if not (np.isfinite(f_lo) and np.isfinite(f_hi)) or f_lo * f_hi > 0:
            return None
        u[k] = brentq(lambda x: cond(x, u), lo[k], hi[k], xtol=1e-4)
        for i in others:  # re-minimise the AQF over the other parameters at the fixed scale
            def J(x, i=i):
                v = u.copy()
                v[i] = x
                return obj.value_only(v)

            u[i] = minimize_scalar(J, bounds=(lo[i], hi[i]), method="bounded", options={"xatol": 1e-4}).x
    return u


def _calibrated_fit(obj: Objective, local: LocalOutcome, fallback: _ScaleFallback) -> tuple[LocalOutcome, np.ndarray]:
    """The outcome at the refitted iterate and its covariance, the scale's row from the condition."""
    k = obj.problem.model.scale_parameter
    cov = estimate_covariance(obj, obj.evaluate(fallback.u))
    cov[k, :] = cov[:, k] = 0.0
    cov[k, k] = fallback.se**2
    message = (
        f"{local.message}; {obj.problem.model.param_names[k]} is not identified by the AQF here (flat J: "
        f"on its bound or 1.96 SE >= estimate), fixed by the innovation-variance condition "
        f"mean(r^2/B) = 1, the other parameters re-minimised"
    )
    return local._replace(u=fallback.u, message=message), cov


def _result(
    obj: Objective, opts: FitOptions, start: _Start, local: LocalOutcome, cov: np.ndarray,
    lo: np.ndarray, hi: np.ndarray, calibrated: bool,
) -> FitResult:  # fmt: skip
    ev = obj.evaluate(local.u)
    u = local.u
    on_bound = tuple(bool(min(abs(u[i] - lo[i]), abs(u[i] - hi[i])) < _ON_BOUND_LOG_TOL) for i in range(u.size))
    warnings = _warnings(obj.problem, ev, local, on_bound, calibrated)
    return FitResult(
        theta=ev.theta,
        std_errors=np.sqrt(np.where(np.diag(cov) >= 0, np.diag(cov), np.nan)),
        covariance=cov,
        objective=ev.value,
        gradient_norm=float(np.linalg.norm(ev.grad_theta)),
        n_evaluations=obj.n_evaluations,
        n_iterations=local.n_iterations,
        converged=local.converged,
        message=local.message,
        on_bound=on_bound,
        method=opts.method,
        optimizer=opts.optimizer,
        start=start.theta,
        theta0=opts.theta0,
        search=opts.search,
        n_search_evaluations=start.n_search,
        scale_calibrated=calibrated,
        warnings=warnings,
    )


def _warnings(problem: Problem, ev, local: LocalOutcome, on_bound: tuple[bool, ...], calibrated: bool):
    """The warnings of :mod:`aqf.fitwarnings` for this fit, from its last full pass."""
    model = problem.model
    names = model.param_names
    white = ljung_box(ev.innovations[:, 0])
    measured = np.flatnonzero(np.isfinite(problem.z).any(axis=1))
    span = (measured[-1] - measured[0] + 1) * model.tau
    return collect(
        convergence_warning(local.converged, local.message),
        whiteness_warning(white.p_value, white.lags),
        scale_warning(calibrated, names[model.scale_parameter]) if calibrated else None,
        bound_warning(on_bound, names, ev.theta, _floor_reasons(problem)),
        None if model.period is None else span_warning(span, model.period),
        observed_warning(int(measured.size)),
    )


def _floor_reasons(problem: Problem) -> dict[str, str]:
    """Why an estimated R has the lower bound it has (for the ``on_bound`` message)."""
    k = problem.model.noise_parameter
    if k is None:
        return {}
    q = data_resolution(problem.z)
    if q is None:
        return {problem.model.param_names[k]: f"the lower bound {R_MIN:g}: no noise beyond that is seen"}
    return {
        problem.model.param_names[k]: f"the floor q^2/12 of values recorded with resolution q = {q:.3g}: "
        "no noise beyond the rounding is seen"
    }
