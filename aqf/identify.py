"""Parameter identification (Algorithm 3): minimise the AQF, or maximise the likelihood.

The search runs in u = log(theta): both parameters are positive scales spanning orders of
magnitude (the paper starts from theta0 = (1e-4, 1e-4) for a truth near (0.01, 0.3)), and
the chain rule dJ/du = theta * dJ/dtheta keeps the Algorithm-2 gradient exact.

Globalisation (``search="grid"``, the default)
----------------------------------------------
Both objectives are flat and multimodal far from the truth: the AQF has a long valley
toward large sigma with shallow local minima in it, and sigma -> 0 is a critical point of
the likelihood (it is even in sigma, so its log-gradient is O(sigma^2) at the paper's
theta0 and a gradient method stops there at once). Before the local search, the
objective is therefore evaluated (values only, about a third of a full pass each) at
theta0 and at a small deterministic set of candidates that the model derives from the
data (:meth:`aqf.Drcm4.search_candidates`: a moment estimate from the cosinor residuals
and a 4 x 4 log-grid scaled by them); the local optimizer starts from the best of these.
theta0 is always among the candidates, so the result is never worse (in the objective)
than a plain local search started at theta0 would be at its start. ``search=None``
gives the plain local search from theta0 (the paper's Algorithm 3 verbatim).

Optimizers
----------
"least_squares" (AQF default)
    Bounded trust-region least squares (scipy ``least_squares``, "trf") on the stacked
    window residuals eps with the Algorithm-2 Jacobian deps (eq. 21): a Gauss-Newton
    method, the Newton-type case of eq. 19.
"scoring" (MLE default)
    Fisher scoring, the Gauss-Newton method of the likelihood: the expected information
    I_ij = sum_t [dD_i dD_j / (2 D^2) + dr_i dr_j / D] (D = D_B, r = D_B b the innovation,
    dr = dD b + D db) comes from the same Algorithm-2 sensitivities as the gradient, is
    invariant to the parameter scale and so escapes sigma ~ 0 in one step. Bounded
    Levenberg-Marquardt steps in log(theta) with a trust radius.
"lbfgsb"
    L-BFGS-B on the value and gradient, the analogue of the paper's fmincon.
"gradient"
    The plain gradient method of eq. 19 (G = I) with an Armijo backtracking step rule.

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
from typing import Callable, Literal

import numpy as np
from scipy.optimize import least_squares, minimize

from .covariance import estimate_covariance, fisher_information
from .functional import (
    Problem,
    aqf_residuals,
    loglikelihood,
    loglikelihood_from_run,
    prepare,
    residuals_from_run,
    run_filter,
)
from .optimizers import DECREMENT_TOL, fisher_scoring, gradient_descent
from .options import METHODS, OPTIMIZERS, check_fit_options

__all__ = ["FitResult", "identify", "METHODS", "OPTIMIZERS", "fisher_information"]


#: Distance in log(theta) under which an estimate counts as "on a bound" (0.1 %).
_ON_BOUND_LOG_TOL = 1e-3


@dataclass(frozen=True)
class FitResult:
    """The outcome of :func:`identify`.

    Attributes
    ----------
    theta : (p,) estimate [lambda per minute, sigma in C] for the 4dDRCM.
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


class _Objective:
    """Memoised filter passes at u = log(theta): value, gradient and residuals share one pass."""

    def __init__(self, problem: Problem, method: str, burn_in: int, callback=None):
        self.problem, self.method, self.burn_in = problem, method, burn_in
        self.callback = callback
        self.n_evaluations = 0
        self.n_value_evaluations = 0
        self._key: bytes | None = None
        self._cache: dict = {}

    def value_only(self, u: np.ndarray) -> float:
        """Objective without sensitivities (for the search); inf outside the domain."""
        theta = np.exp(u)
        self.n_evaluations += 1
        self.n_value_evaluations += 1
        try:
            if self.method == "aqf":
                v = aqf_residuals(self.problem, theta, jacobian=False, burn_in=self.burn_in).value()
            else:
                ll = loglikelihood(self.problem, theta, gradient=False)
                v = -ll.value / ll.n_obs
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            return np.inf
        return float(v) if np.isfinite(v) else np.inf

    def _eval(self, u: np.ndarray) -> dict:
        key = np.asarray(u, dtype=float).tobytes()
        if key != self._key:
            theta = np.exp(u)
            self.n_evaluations += 1
            system, run = run_filter(self.problem, theta, sensitivities=True)
            if self.method == "aqf":
                res = residuals_from_run(self.problem, system, run, burn_in=self.burn_in)
                f, jac = res.least_squares()
                value, grad = 0.5 * float(f @ f), jac.T @ f
                self._cache = {"f": f, "jac_theta": jac, "value": value, "grad_theta": grad, "res": res}
            else:
                ll = loglikelihood_from_run(run)
                n = ll.n_obs
                self._cache = {
                    "value": -ll.value / n,
                    "grad_theta": -ll.gradient / n,
                    "info_theta": fisher_information(run) / n,
                    "n_obs": n,
                }
            self._cache["theta"] = theta
            self._key = key
            if self.callback is not None:
                self.callback(theta, self._cache["value"])
        return self._cache

    def value(self, u):
        return self._eval(u)["value"]

    def grad_u(self, u):
        c = self._eval(u)
        return c["grad_theta"] * c["theta"]  # dJ/du = theta dJ/dtheta

    def value_and_grad_u(self, u):
        return self.value(u), self.grad_u(u)

    def residuals(self, u):
        return self._eval(u)["f"]

    def jac_u(self, u):
        c = self._eval(u)
        return c["jac_theta"] * c["theta"][None, :]

    def info_u(self, u):
        c = self._eval(u)
        th = c["theta"]
        return c["info_theta"] * np.outer(th, th)


#: The AQF scale fallback triggers when the scale ends on its upper bound or is not
#: significantly non-zero at the 5 % level by the AQF's own SE (1.96 SE >= scale).
_SCALE_SE_RATIO = 1.0 / 1.96


def _predicted_decrease(obj: _Objective, u: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """g^T A^+ g / 2 over the free variables (A = Gauss-Newton / Fisher matrix in log(theta))."""
    c = obj._eval(u)
    g = obj.grad_u(u)
    A = obj.jac_u(u).T @ obj.jac_u(u) if obj.method == "aqf" else obj.info_u(u)
    free = ~(((u <= lo + 1e-9) & (g > 0)) | ((u >= hi - 1e-9) & (g < 0)))
    if not free.any():
        return 0.0  # every parameter on a bound with the gradient pointing out: KKT point
    if not np.all(np.isfinite(A)) or not np.isfinite(c["value"]):
        return float("nan")
    step = np.linalg.lstsq(A[np.ix_(free, free)], g[free], rcond=1e-12)[0]
    return 0.5 * float(g[free] @ step)


def _std_innovation_var(obj: _Objective, theta: np.ndarray) -> float:
    """mean of r^2 / B over the measured samples (1 under the model), one value-only pass."""
    obj.n_evaluations += 1
    obj.n_value_evaluations += 1
    try:
        _, run = run_filter(obj.problem, theta, sensitivities=False)
    except (np.linalg.LinAlgError, ValueError):
        return np.nan
    m = np.isfinite(run.b)
    return float(np.mean(run.b[m] ** 2 * run.d_B[m]))


def _scale_fallback(obj: _Objective, u: np.ndarray, lo: np.ndarray, hi: np.ndarray, k: int):
    """Fix the scale parameter k by mean(r^2 / B) = 1 and re-minimise the AQF over the others.

    Returns (u, se_k) or None when the condition has no root inside the bounds.
    """
    from scipy.optimize import brentq, minimize_scalar

    u = u.copy()
    others = [i for i in range(u.size) if i != k]

    def cond(uk, base):
        v = base.copy()
        v[k] = uk
        val = _std_innovation_var(obj, np.exp(v))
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
    # SE of the scale from the moment condition: var(mean r^2/B) ~ 2/N under the model
    h = 1e-3
    slope = (cond(u[k] + h, u) - cond(u[k] - h, u)) / (2 * h)  # d log(mean) / d log(theta_k)
    n = max(int(np.isfinite(obj.problem.z).sum()), 1)
    se_k = float(np.exp(u[k]) * np.sqrt(2.0 / n) / abs(slope)) if np.isfinite(slope) and slope != 0 else np.nan
    return u, se_k


def _candidates(problem: Problem, b: np.ndarray) -> np.ndarray:
    """Search candidates (rows of theta) from the model, else a 4 x 4 log-grid over the bounds."""
    fn = getattr(problem.model, "search_candidates", None)
    if fn is not None:
        cand = np.asarray(fn(problem.z), dtype=float).reshape(-1, b.shape[0])
    else:
        axes = [np.exp(np.linspace(np.log(lo), np.log(hi), 6)[1:-1]) for lo, hi in b]
        cand = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, b.shape[0])
    return np.clip(cand, b[:, 0], b[:, 1])


def identify(
    model,
    z,
    theta0=(1e-4, 1e-4),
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
) -> FitResult:
    """Identify theta from the series z (Algorithm 3).

    Parameters
    ----------
    model : ParametrisedModel, e.g. :class:`aqf.Drcm4`; its prior is resolved on ``z``.
    z : (N,) array_like, NaN for missing samples.
    theta0 : (p,) start, inside ``bounds`` (the paper's (1e-4, 1e-4) by default).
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

    Returns
    -------
    FitResult

    Raises
    ------
    InputError, SeriesTooShortError, ParameterDomainError, UnobservableError
    """
    opts = check_fit_options(
        model, theta0=theta0, method=method, optimizer=optimizer, bounds=bounds, search=search,
        burn_in=burn_in, max_evaluations=max_evaluations,
    )
    theta0, b, optimizer, burn_in, max_evaluations = (
        opts.theta0, opts.bounds, opts.optimizer, opts.burn_in, opts.max_evaluations
    )
    p = len(model.param_names)
    problem = prepare(model, z)
    if method == "mle" and hasattr(problem.model, "likelihood_prior") and hasattr(model, "likelihood_prior"):
        # e.g. Drcm4 with prior "auto": a less informative data-derived prior for the likelihood
        problem = prepare(model.likelihood_prior(problem.z[:, 0] if problem.z.shape[1] == 1 else problem.z), problem.z)
    obj = _Objective(problem, method, int(burn_in), callback)
    lo, hi = np.log(b[:, 0]), np.log(b[:, 1])
    u0 = np.log(theta0)

    u_start = u0
    if search == "grid":
        cands = np.log(_candidates(problem, b))
        values = [obj.value_only(u0)] + [obj.value_only(c) for c in cands]
        best = int(np.argmin(values))
        if best > 0 and np.isfinite(values[best]):
            u_start = cands[best - 1]
    n_search = obj.n_value_evaluations
    budget = max(max_evaluations - n_search, 1)

    if optimizer == "least_squares":
        out = least_squares(
            obj.residuals, u_start, jac=obj.jac_u, bounds=(lo, hi), method="trf",
            ftol=tol, xtol=tol, gtol=tol, max_nfev=budget, x_scale=1.0,
        )
        u, n_iter, converged, message = out.x, int(out.nfev), bool(out.status > 0), str(out.message)
    elif optimizer == "scoring":
        u, n_iter, converged, message = fisher_scoring(obj, u_start, lo, hi, max_evaluations, tol)
    elif optimizer == "lbfgsb":
        out = minimize(
            obj.value_and_grad_u, u_start, jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)),
            options={"maxfun": budget, "ftol": tol, "gtol": 1e-8, "maxls": 40},
        )
        u, n_iter, converged = out.x, int(out.nit), bool(out.success)
        message = str(out.message)
    else:
        u, n_iter, converged, message = gradient_descent(obj, u_start, lo, hi, budget, gtol=1e-8, ftol=tol)

    cache = obj._eval(u)
    theta = np.exp(u)
    value = float(cache["value"])
    grad = cache["grad_theta"]
    if not (np.isfinite(value) and np.all(np.isfinite(grad))):
        converged, message = False, "the objective is not finite at the last iterate"
    elif converged:
        dec = _predicted_decrease(obj, u, lo, hi)
        if not dec <= DECREMENT_TOL * (1.0 + abs(value)):
            converged = False
            message = (
                f"{message}; but not stationary: the {'Gauss-Newton' if method == 'aqf' else 'Fisher'} "
                f"model predicts a further decrease of {dec:.3g} (the gradient is tiny only in theta units)"
            )
    cov = estimate_covariance(obj, method, theta, cache)
    scale_calibrated = False
    k = getattr(problem.model, "scale_parameter", None)
    if method == "aqf" and scale_fallback and converged and k is not None and np.isfinite(value):
        se_k = np.sqrt(cov[k, k]) if np.isfinite(cov[k, k]) and cov[k, k] >= 0 else np.inf
        if u[k] >= hi[k] - _ON_BOUND_LOG_TOL or not se_k < _SCALE_SE_RATIO * theta[k]:
            out_fb = _scale_fallback(obj, u, lo, hi, k)
            if out_fb is not None:
                u, se_scale = out_fb
                cache = obj._eval(u)
                theta = np.exp(u)
                value = float(cache["value"])
                grad = cache["grad_theta"]
                cov = estimate_covariance(obj, method, theta, cache)
                cov[k, :] = cov[:, k] = 0.0
                cov[k, k] = se_scale**2
                scale_calibrated = True
                message = (
                    f"{message}; {problem.model.param_names[k]} is not identified by the AQF here (flat J: "
                    f"on its bound or 1.96 SE >= estimate), fixed by the innovation-variance condition "
                    f"mean(r^2/B) = 1, the other parameters re-minimised"
                )
    on_bound = tuple(bool(min(abs(u[i] - lo[i]), abs(u[i] - hi[i])) < _ON_BOUND_LOG_TOL) for i in range(p))
    return FitResult(
        theta=theta,
        std_errors=np.sqrt(np.where(np.diag(cov) >= 0, np.diag(cov), np.nan)),
        covariance=cov,
        objective=value,
        gradient_norm=float(np.linalg.norm(grad)),
        n_evaluations=obj.n_evaluations,
        n_iterations=n_iter,
        converged=converged,
        message=message,
        on_bound=on_bound,
        method=method,
        optimizer=optimizer,
        start=theta0.copy() if u_start is u0 else np.exp(u_start),
        theta0=theta0,
        search=search,
        n_search_evaluations=n_search,
        scale_calibrated=scale_calibrated,
    )
