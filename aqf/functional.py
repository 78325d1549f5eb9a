"""The auxiliary quality functional (AQF, eq. 14-21) and the prediction-error likelihood.

For window t the AQF residual compares the stacked next s measurements with the filter's
predicted state in standard observable coordinates (eq. 15, 18):

    eps[t] = S(Z_t^{t+s-1}) - W* g[t],     J = 1/(2 N') sum_t eps[t]^T eps[t]    (eq. 17)
    deps[t]/dtheta_i = -(dW*_i g[t] + W* dg_i[t])                                   (eq. 21)
    dJ/dtheta_i = 1/N' sum_t eps[t]^T deps[t]/dtheta_i                               (eq. 20)

g[t] and dg[t] come from the adaptive UD filter (Algorithm 2) run in the original
coordinates; W* g is the exact similarity map to the 4dDSOM (docs/method.md section 3.4), so no
filter step ever sees the ill-conditioned W*. Windows are t = 0..N-s (N' = N - s + 1,
the factor 1/(2(N-3)) for s = 4). A window component whose sample is missing is dropped
and N' counts the components present divided by n, so the full-data case is unchanged.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from . import _kernels
from .backend import uses_reference
from .errors import SeriesTooShortError
from .lqg import LqgSystem, ParametrisedModel, Purpose, check_series, check_theta
from .memo import RecentCache
from .observability import (
    ObservabilityStructure,
    check_observable,
    observability_indices,
    observability_matrix,
    observability_matrix_derivative,
    observability_structure,
)
from .udfilter import UDFilterRun, ud_filter

__all__ = [
    "Problem",
    "prepare",
    "AqfResiduals",
    "aqf_residuals",
    "aqf_value",
    "aqf_value_and_gradient",
    "LogLikelihood",
    "loglikelihood",
    "InnovationCondition",
    "innovation_condition",
    "min_samples",
]

_LOG_2PI = float(np.log(2.0 * np.pi))


class Problem(NamedTuple):
    """A model with its prior resolved for one series, and the series as (N, m)."""

    model: ParametrisedModel
    z: np.ndarray
    structure: ObservabilityStructure


def min_samples(model: ParametrisedModel) -> int:
    """The fewest measured samples that :func:`aqf.identify` accepts for ``model``."""
    return int(model.min_samples())


def prepare(
    model: ParametrisedModel, z: Sequence[float] | np.ndarray, *, purpose: Purpose = "aqf", field: str = "z"
) -> Problem:
    """Validate the series, resolve the model's prior on it for ``purpose`` and fix the AQF structure.

    ``purpose`` is what the filter passes serve: "aqf" (the functional and the filter),
    "likelihood" (method "mle") or "estimate" (see :meth:`ParametrisedModel.prior_for`).
    """
    m = 1 if model.observability_indices is None else len(model.observability_indices)
    z2 = check_series(z, m, min_samples(model), field=field)
    resolved = model.prior_for(purpose, z2)
    indices = resolved.observability_indices
    if indices is None:
        theta_mid = np.sqrt(np.prod(resolved.default_bounds(), axis=1))
        sysm = resolved.system(theta_mid)
        indices = observability_indices(sysm.Phi, sysm.H)
    structure = observability_structure(tuple(indices))
    if z2.shape[0] < structure.s:
        raise SeriesTooShortError(
            f"{field} has {z2.shape[0]} samples, fewer than the AQF window s = {structure.s}", field=field
        )
    return Problem(resolved, z2, structure)


# ---------------------------------------------------------------------------------------
# What the public calls remember between calls. A caller's own optimizer passes the same
# model and series at every step and often the same theta twice (value, then gradient);
# resolving the prior on z (a cosinor fit for "auto"), validating z, building S(theta)
# and W* cost as much as a fifth of a filter pass for one day. Models are immutable
# values (aqf.lqg.ParametrisedModel), so an entry is found by the identity of the model
# it holds (holding it keeps the identity from being reused) and then checked against
# the purpose, the shape and bytes of z, or the bytes of theta. Anything that differs, a
# z mutated in place included, is a miss: nothing stale is served.
# ---------------------------------------------------------------------------------------
#: Series longer than this (bytes) are prepared on every call rather than remembered.
_MAX_CACHED_SERIES_BYTES = 1 << 22
#: Series remembered per (model, purpose, shape).
_SERIES_PER_MODEL = 4

_PROBLEMS = RecentCache(8)
_SYSTEMS = RecentCache(8)


class _Prepared(NamedTuple):
    """The problems prepared for one model, purpose and shape of z, newest first."""

    model: ParametrisedModel
    series: tuple[tuple[bytes, Problem], ...]


class _SystemAt(NamedTuple):
    """S(theta) of one resolved model, its arrays as the kernels take them, and, once
    asked for, W* of a structure with (compiled) dW*/dtheta."""

    model: ParametrisedModel
    theta: bytes
    system: LqgSystem
    inputs: tuple
    packed: np.ndarray | None
    """The inputs as one flat array for the one-call public passes (None: not a 4dDRCM size)."""
    structure: ObservabilityStructure | None = None
    W: np.ndarray | None = None
    dW: np.ndarray | None = None
    observed: np.ndarray | None = None
    """W and dW as one flat array for the one-call AQF pass (with ``packed``)."""


def clear_caches() -> None:
    """Forget every remembered problem and system."""
    _PROBLEMS.clear()
    _SYSTEMS.clear()


def _system_at(problem: Problem, theta) -> _SystemAt:
    model = problem.model
    hit = _SYSTEMS.get(id(model))
    if hit is not None and hit.model is model and type(theta) is np.ndarray and theta.ndim == 1 and theta.dtype == np.float64:
        if theta.tobytes() == hit.theta:  # the bytes of a theta that passed the checks below
            return hit
    theta = check_theta(theta, len(model.param_names))
    key = theta.tobytes()
    if hit is not None and hit.model is model and hit.theta == key:
        return hit
    model.check_domain(theta)
    system = model.system(theta)
    inputs = _kernels.kernel_inputs(system)
    hit = _SystemAt(model, key, system, inputs, _kernels.pack_system(inputs))
    _SYSTEMS.put(id(model), hit)
    return hit


def lane_system(problem: Problem, theta) -> LqgSystem:
    """S(theta) after the checks of :func:`system_at`, neither remembered nor turned into the
    kernels' arrays: what a value-only lane of :mod:`aqf._lockstep` takes."""
    model = problem.model
    theta = check_theta(theta, len(model.param_names))
    model.check_domain(theta)
    return model.system(theta)


def system_at(problem: Problem, theta) -> LqgSystem:
    """S(theta) of the problem's model after the checks of theta (length, domain),
    remembered for the last theta of the model."""
    return _system_at(problem, theta).system


def _checked_observability_matrix(problem: Problem, system: LqgSystem) -> np.ndarray:
    """W* of ``system`` for the problem's structure (eq. 7), its rows checked independent."""
    W = observability_matrix(system.Phi, system.H, problem.structure)
    check_observable(system.Phi, system.H, problem.structure)  # W* is multiplied, never inverted: its rows must be independent
    return W


def _observed(problem: Problem, at: _SystemAt) -> _SystemAt:
    """``at`` with W* of the problem's structure and its compiled derivative, remembered."""
    structure = problem.structure
    if at.structure == structure:
        return at
    W = _checked_observability_matrix(problem, at.system)
    dW = _kernels.observability_derivative(at.system, structure, W)
    observed = None if at.packed is None else _kernels.pack_observability(W, dW)
    at = at._replace(structure=structure, W=W, dW=dW, observed=observed)
    _SYSTEMS.put(id(problem.model), at)
    return at


def _observability(problem: Problem, system: LqgSystem) -> tuple[np.ndarray, np.ndarray | None]:
    """W* of ``system`` (eq. 7), its rows checked independent, and its compiled derivative when the
    system is the remembered one (else None: the window assembly computes it)."""
    hit = _SYSTEMS.get(id(problem.model))
    if hit is None or hit.system is not system:
        return _checked_observability_matrix(problem, system), None
    hit = _observed(problem, hit)
    return hit.W, hit.dW


def _as_problem(model_or_problem, z, purpose: Purpose = "aqf") -> Problem:
    if isinstance(model_or_problem, Problem):
        return model_or_problem
    model = model_or_problem
    try:
        arr = np.asarray(z, dtype=float)
    except (TypeError, ValueError):  # prepare names the field
        return prepare(model, z, purpose=purpose)
    key = (id(model), purpose, arr.shape)
    data = arr.tobytes()
    hit = _PROBLEMS.get(key)
    if hit is not None and hit.model is model:
        for seen, problem in hit.series:
            if seen == data:
                return problem
    problem = prepare(model, arr, purpose=purpose)
    if arr.nbytes <= _MAX_CACHED_SERIES_BYTES:
        older = hit.series[: _SERIES_PER_MODEL - 1] if hit is not None and hit.model is model else ()
        _PROBLEMS.put(key, _Prepared(model, ((data, problem),) + older))
    return problem


def run_filter(problem: Problem, theta, *, sensitivities: bool = True) -> tuple[LqgSystem, UDFilterRun]:
    """The adaptive UD filter (Algorithm 2) at theta over the problem's series.

    The one place a filter pass chooses its implementation (:mod:`aqf.backend`): the
    compiled :func:`aqf._kernels.ud_filter_fast`, or the numpy reference
    :func:`aqf.udfilter.ud_filter` under :func:`aqf.backend.use_reference`.
    """
    at = _system_at(problem, theta)
    if uses_reference():
        return at.system, ud_filter(at.system, problem.z, sensitivities=sensitivities)
    return at.system, _kernels.ud_filter_fast(at.system, problem.z, sensitivities=sensitivities, inputs=at.inputs)


class AqfResiduals(NamedTuple):
    eps: np.ndarray
    """(T, n) window residuals eps[t] (eq. 15); NaN where a component is dropped."""
    deps: np.ndarray | None
    """(p, T, n) their derivatives (eq. 21)."""
    n_windows: float
    """N': the number of windows (components present / n)."""

    @property
    def mask(self) -> np.ndarray:
        return np.isfinite(self.eps)

    @property
    def complete(self) -> bool:
        """Every component present (no missing sample, no burn-in), so the masks select all.

        n_windows is the count of present components divided by n, exact in float.
        """
        return self.n_windows * self.eps.shape[1] == self.eps.size

    def _present(self) -> tuple[np.ndarray, list[np.ndarray]]:
        """The present components of eps, (K,), and of each deps_i, (K,) contiguous.

        Without missing components these are views of eps and deps in the (C) order of the
        masked copies, so every dot product below is the same sum either way.
        """
        deps = () if self.deps is None else self.deps
        if self.complete:
            return self.eps.reshape(-1), [d.reshape(-1) for d in deps]
        mask = self.mask
        return self.eps[mask], [d[mask] for d in deps]

    def value(self) -> float:
        """J = 1/(2 N') sum eps^T eps (eq. 17)."""
        e, _ = self._present()
        return float(e @ e) / (2.0 * self.n_windows)

    def gradient(self) -> np.ndarray:
        """dJ/dtheta_i = 1/N' sum eps^T deps_i (eq. 20)."""
        return self.value_and_gradient()[1]

    def value_and_gradient(self) -> tuple[float, np.ndarray]:
        """:meth:`value` and :meth:`gradient` from one selection of the present components."""
        e, de = self._present()
        return float(e @ e) / (2.0 * self.n_windows), np.array([e @ d for d in de]) / self.n_windows

    def least_squares(self) -> tuple[np.ndarray, np.ndarray | None]:
        """Residual vector f and Jacobian (len(f), p) with 0.5 |f|^2 = J."""
        scale = 1.0 / np.sqrt(self.n_windows)
        if self.complete:
            f = self.eps.reshape(-1) * scale
            jac = None if self.deps is None else np.ascontiguousarray(self.deps.reshape(self.deps.shape[0], -1).T) * scale
            return f, jac
        mask = self.mask
        f = self.eps[mask] * scale
        jac = None if self.deps is None else self.deps[:, mask].T * scale
        return f, jac


def aqf_residuals(
    model: ParametrisedModel | Problem,
    theta,
    z=None,
    *,
    jacobian: bool = True,
    burn_in: int = 0,
) -> AqfResiduals:
    """AQF window residuals eps[t] (eq. 15, 18) and, with ``jacobian``, deps/dtheta (eq. 21).

    Parameters
    ----------
    model : ParametrisedModel or Problem
        The model (its prior is resolved on ``z``) or a prepared problem.
    theta : (p,) array_like
    z : (N,) or (N, m) array_like, NaN for a missing sample (ignored for a Problem).
    jacobian : bool
        Also compute the derivatives (Algorithm 2).
    burn_in : int
        Leave the first ``burn_in`` windows (the filter's transient) out of the sum.
    """
    problem = _as_problem(model, z)
    system, run = run_filter(problem, theta, sensitivities=jacobian)
    return residuals_from_run(problem, system, run, burn_in=burn_in)


def window_residuals_reference(z, structure, g, dg, W, burn_in=0, *, system=None):
    """The AQF window residuals by numpy (eq. 15, 18, 21): ``(eps, deps, present)``.

    ``eps[t, r] = z[t + k_r, j_r] - (W* g[t])_r`` and
    ``deps[i, t] = -(dW*_i g[t] + W* dg_i[t])`` for the windows t = 0..T-1,
    T = N - s + 1; NaN where the component's sample is missing or t < ``burn_in``.

    Parameters
    ----------
    z : (N, m) array
        Measurements, NaN for a missing one.
    structure : ObservabilityStructure
        The rows (j, k) of W* and the window length s.
    g : (>= T, n) array
        The filter's predictions g[t] (``UDFilterRun.g``).
    dg : (p, >= T, n) array or None
        Their derivatives (``UDFilterRun.dg``); None: no ``deps``.
    W : (n, n) array
        W* of ``system`` (:func:`aqf.observability.observability_matrix`).
    burn_in : int
        The first ``burn_in`` windows are left out (NaN).
    system : LqgSystem
        S(theta); with ``dg`` its Phi, H, dPhi, dH give dW*/dtheta (product rule).

    Returns
    -------
    eps : (T, n) array
    deps : (p, T, n) array or None
    present : int
        The number of finite components of ``eps``.

    Notes
    -----
    The compiled :func:`aqf._kernels.window_residuals` has the same contract and the same
    formulas; :func:`residuals_from_run` chooses between them (:mod:`aqf.backend`).
    """
    T = z.shape[0] - structure.s + 1
    # S(Z_t^{t+s-1}): component r of window t is z[t + k_r, j_r] (eq. 18)
    zwin = np.stack([z[k : k + T, j] for (j, k) in structure.rows], axis=1)
    g = g[:T]
    eps = zwin - g @ W.T  # eps = S(Z) - W* g, eq. 15
    deps = None
    if dg is not None:
        dW = observability_matrix_derivative(system.Phi, system.H, system.dPhi, system.dH, structure)
        deps = -(np.einsum("tn,prn->ptr", g, dW) + dg[:, :T] @ W.T)  # eq. 21
        deps[:, ~np.isfinite(eps)] = np.nan
    if burn_in:
        eps[:burn_in] = np.nan
        if deps is not None:
            deps[:, :burn_in] = np.nan
    return eps, deps, int(np.isfinite(eps).sum())


def residuals_from_run(problem: Problem, system: LqgSystem, run: UDFilterRun, *, burn_in: int = 0) -> AqfResiduals:
    """The AQF residuals given a filter pass (shared by the AQF and :func:`aqf.estimate`).

    The one place the window assembly chooses its implementation (:mod:`aqf.backend`):
    the compiled :func:`aqf._kernels.window_residuals`, or
    :func:`window_residuals_reference` under :func:`aqf.backend.use_reference`.
    """
    structure = problem.structure
    z = problem.z
    W, dW = _observability(problem, system)
    if uses_reference():
        eps, deps, present = window_residuals_reference(z, structure, run.g, run.dg, W, burn_in, system=system)
    else:
        eps, deps, present = _kernels.window_residuals(z, structure, run.g, run.dg, W, burn_in, system=system, dW=dW)
    if present == 0:
        if burn_in and np.isfinite(z).any():  # every sample lies in some window
            T = eps.shape[0]
            raise SeriesTooShortError(
                f"burn_in = {burn_in} leaves none of the {T} AQF windows of z", field="burn_in"
            )
        raise SeriesTooShortError("z: no AQF window has a measured sample", field="z")
    return AqfResiduals(eps, deps, present / len(structure.rows))


def _one_call_aqf(problem: Problem, theta, burn_in: int, gradient: bool) -> tuple[float, np.ndarray | None] | None:
    """J and dJ of a 4dDRCM-size problem by :func:`aqf._kernels.public_aqf_pass`, or None
    where :func:`aqf_residuals` must run (the reference backend, other sizes; the errors)."""
    at = _system_at(problem, theta)
    if at.packed is None or uses_reference():
        return None
    at = _observed(problem, at)
    return _kernels.public_aqf_pass(at.packed, at.observed, problem.z, problem.structure.rows, burn_in, gradient)


def aqf_value(model, theta, z=None, *, burn_in: int = 0) -> float:
    """J(theta) of eq. 17.

    For the 4dDRCM sizes one compiled call (the filter, the windows and the sum, summed
    sequentially over the present components), else :meth:`AqfResiduals.value`; the two
    agree to rounding of the sums (tests/test_kernels.py).
    """
    problem = _as_problem(model, z)
    fast = _one_call_aqf(problem, theta, burn_in, False)
    if fast is not None:
        return fast[0]
    return aqf_residuals(problem, theta, jacobian=False, burn_in=burn_in).value()


def aqf_value_and_gradient(model, theta, z=None, *, burn_in: int = 0) -> tuple[float, np.ndarray]:
    """J(theta) (eq. 17) and its gradient (eq. 20-21) from the adaptive UD filter (one
    compiled call for the 4dDRCM sizes, as :func:`aqf_value`)."""
    problem = _as_problem(model, z)
    fast = _one_call_aqf(problem, theta, burn_in, True)
    if fast is not None:
        return fast
    return aqf_residuals(problem, theta, jacobian=True, burn_in=burn_in).value_and_gradient()


class LogLikelihood(NamedTuple):
    value: float
    """log L = -1/2 sum_t [m_t log 2 pi + log det B[t] + r^T B^-1 r]."""
    gradient: np.ndarray | None
    """(p,) d log L / dtheta."""
    n_obs: int
    """Number of measured scalar samples."""


def loglikelihood_from_run(run: UDFilterRun) -> LogLikelihood:
    """Prediction-error log-likelihood from the UD filter's whitened innovations.

    With b = (U_B D_B)^-1 r: r^T B^-1 r = sum D_B b^2 and log det B = sum log D_B, and
    the derivatives come from Algorithm 2's db and dD_B:
    d(log L) = -1/2 sum [dD_B / D_B + 2 D_B b db + b^2 dD_B].
    """
    mask = np.isfinite(run.b)
    n_obs = int(mask.sum())
    if n_obs == mask.size:  # nothing missing: views in the order of the masked copies
        def present(a: np.ndarray) -> np.ndarray:
            return a.reshape(-1)
    else:
        def present(a: np.ndarray) -> np.ndarray:
            return a[mask]
    b, D_B = present(run.b), present(run.d_B)
    value = -0.5 * float(np.sum(_LOG_2PI + np.log(D_B) + D_B * b * b))
    grad = None
    if run.db is not None:
        p = run.db.shape[0]
        grad = np.empty(p)
        for i in range(p):
            db, dD_B = present(run.db[i]), present(run.dd_B[i])
            grad[i] = -0.5 * float(np.sum(dD_B / D_B + 2.0 * D_B * b * db + b * b * dD_B))
    return LogLikelihood(value, grad, n_obs)


def loglikelihood(model, theta, z=None, *, gradient: bool = True) -> LogLikelihood:
    """Prediction-error (Gaussian) log-likelihood of the series and its gradient (method "mle").

    A model's prior is resolved on ``z`` for the purpose "likelihood", as in :func:`aqf.identify`.
    """
    problem = _as_problem(model, z, purpose="likelihood")
    at = _system_at(problem, theta)
    if at.packed is not None and not uses_reference():
        fast = _kernels.public_loglikelihood_pass(at.packed, problem.z, gradient)
        if fast is not None:  # one compiled call, the terms of loglikelihood_from_run summed sequentially
            return LogLikelihood(*fast)
    _, run = run_filter(problem, theta, sensitivities=gradient)
    return loglikelihood_from_run(run)


#: Weight w of the innovation-variance condition among the AQF residuals when R is
#: estimated (:mod:`aqf.objective`). The AQF is flat along the scale, so the condition
#: acts as a constraint and the result does not depend on w (docs/accuracy.md: the same
#: medians for w = 1 ... 100, more passes for larger w).
CONDITION_WEIGHT = 1.0


class InnovationCondition(NamedTuple):
    """The innovation-variance condition c = log mean(r^2 / B) (0 under the model) at theta."""

    value: float
    """c = log m, m = mean over the measured samples of r^2 / B = D_B b^2."""
    gradient: np.ndarray | None
    """(p,) dc/dtheta = mean(dD_B b^2 + 2 D_B b db) / m (Algorithm 2), or None."""
    terms: np.ndarray
    """(N,) r^2 / (B m) - 1 per sample (mean 0; NaN where missing), for the sandwich."""


def innovation_condition(run: UDFilterRun) -> InnovationCondition:
    """log mean(r^2 / B) and its gradient from one filter pass (docs/method.md, section 10.1).

    With b = (U_B D_B)^-1 r the whitened innovation components are independent with
    variances D_B, so r^T B^-1 r = sum D_B b^2 and the mean is over the measured
    components; the derivative of D_B b^2 is dD_B b^2 + 2 D_B b db, from the same
    Algorithm-2 sensitivities as the likelihood.
    """
    ratio = run.d_B * run.b**2  # (N, m)
    mask = np.isfinite(ratio)
    m = float(np.mean(ratio[mask]))
    grad = None
    if run.db is not None:
        b, D = run.b[mask], run.d_B[mask]
        grad = np.array(
            [float(np.mean(run.dd_B[i][mask] * b * b + 2.0 * D * b * run.db[i][mask])) for i in range(run.db.shape[0])]
        ) / m
    with np.errstate(invalid="ignore"):
        per_sample = np.where(mask.any(axis=1), np.nansum(np.where(mask, ratio, 0.0), axis=1) / np.maximum(mask.sum(axis=1), 1), np.nan)
    return InnovationCondition(float(np.log(m)), grad, per_sample / m - 1.0)
