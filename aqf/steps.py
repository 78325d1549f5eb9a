"""Steps of the daily mean at local midnights: the change-point scan of a multi-day series.

The model is the constant-mean model (:class:`aqf.Drcm4`, or :class:`aqf.Drcm` without
drift) whose daily mean rises by delta_k from the first sample of local day D_k on:

    z[t] = H x[t] + sum_k delta_k X_k[t] + v[t],   X_k[t] = 1 if day(t) >= D_k else 0,

the candidate midnights being those of the series' local calendar days (:mod:`aqf.days`:
its own UTC offsets or an IANA zone, so a day across a daylight-saving change has 23 or
25 hours).

The step given theta (generalised least squares, exact)
-------------------------------------------------------
For fixed theta the UD filter is linear in the series and in the prior mean, and its
gains and innovation variances B[t] do not depend on either. The prior is the one of
:func:`aqf.estimate` (purpose "estimate"): its mean is linear in the series (the cosinor
mean for "auto"; "paper" and "explicit" do not depend on it), its covariance is fixed. So
the innovations of the corrected series z - X delta, filtered from its own prior mean,
are r_z[t] - sum_k delta_k r_k[t], where r_k are the innovations of X_k filtered from
x0bar(X_k) = x0bar(z) - x0bar(z - X_k), and

    I = sum_t r_X r_X^T / B,   s = sum_t r_X r_z / B,
    delta_hat = I^-1 s,   Cov(delta_hat) = I^-1,   log L(delta_hat) = log L(0) + s^T I^-1 s / 2,

the sums over the measured samples (r_z and B from the same pass as the likelihood of
:func:`aqf.functional.loglikelihood_from_run`).

The scan
--------
theta_0 is the MLE of the model without a step (:func:`aqf.identify`, method "mle"; from
``theta_start`` without the start search when the caller has a fit). Each candidate
midnight d has its score statistic t_d^2 = s_d^2 / I_dd at theta_0 (the Rao score test of
delta_d = 0 at the null fit; the Gaussian information is block-diagonal between the
mean's delta and the covariance's theta). At each of the two midnights d of the largest
t_d^2: delta at theta_0, theta_d refitted by the MLE on z - X_d delta (started at
theta_0), delta profiled again at theta_d, and the likelihood-ratio statistic
LR_d = 2 (log L(theta_d, delta) - log L_0(theta_0)); the larger LR_d is a step when it
exceeds the threshold c. With ``max_steps`` > 1 further midnights are added (theta kept)
while the best one's LR against the current model exceeds c (forward selection). The two
refits keep the decisions of refits at every midnight (``refit="all"`` of
:func:`scan_fits`, the former route; docs/accuracy.md, "Per-day answers") at two MLE fits
instead of one per midnight.

The threshold
-------------
With no step, at fixed theta the statistics are t_d^2 with t_d = s_d / sqrt(I_dd) jointly
normal, E t = 0 and Corr(t_d, t_e) = I_de / sqrt(I_dd I_ee) (known from the filter's
innovations of the regressors). c is the (1 - ``false_step_rate``) quantile of
max_d t_d^2 under that distribution at theta_0: a family-wise false-step rate per series
for any number of candidate midnights, gaps and day lengths included (one midnight: the
chi-square(1) quantile 3.84; six independent ones: 7.0). The quantile is taken over
:data:`NULL_DRAWS` seeded draws (its standard error about 0.02 at the 95 % point). The
theta refit makes LR a little larger than t^2, so the realised false-step rate is a
little above the nominal one: docs/accuracy.md ("Per-day answers") has the measurement.

Per-day rows
------------
The rows of the chosen model are :func:`aqf.days.day_rows` of the corrected series
z - X delta_hat at its theta (:func:`aqf.estimate` with ``smooth=True``), with the steps
in force added: day D's mean is m_D + g_D^T delta_hat (g_D[k] = 1 if D >= D_k) and its
variance P44 + (g_D - b)^T Cov (g_D - b), where P44 = the corrected day's variance and b
the filtered daily mean of the X_k at the last sample (the filter's error given delta is
orthogonal to the innovations that estimate delta). A day-to-day change is the model's:
the step of that midnight with the variance e^T Cov e, e = g_D - g_{D-1}, and exactly
0 +- 0 at a midnight without a step (the corrected series' smoothed daily mean is one
constant, its days differ by rounding only). Without a step the rows are those of the
constant-mean model at theta_0, their changes 0 +- 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from datetime import date, datetime, tzinfo
from typing import NamedTuple

import numpy as np
from scipy.special import ndtri

from .days import DayRow, local_dates, resolve_zone
from .errors import InputError, ParameterDomainError
from .estimate import estimate
from .functional import Problem, loglikelihood_from_run, prepare, run_filter
from .identify import FitResult, identify
from .lqg import ParametrisedModel

__all__ = [
    "FALSE_STEP_RATE", "NULL_DRAWS", "REFITS", "FittedSteps", "ScanFits", "Step", "StepScan", "decide",
    "fitted_steps", "scan_fits", "scan_steps",
    "step_threshold",
]  # fmt: skip

#: The family-wise false-step rate per series that the default threshold is set to.
FALSE_STEP_RATE = 0.05
#: Seeded draws of the statistics' joint null distribution behind the threshold.
NULL_DRAWS = 100_000
#: Seed of those draws (a fixed series gives a fixed threshold).
NULL_SEED = 20261214
#: Draws per block (memory: block x candidates doubles).
_NULL_BLOCK = 10_000
#: The refit routes of :func:`scan_fits`.
REFITS = ("best", "two best", "all")
#: The normal 97.5 % point: a step's 95 % interval is size +- Z95 std.
Z95 = float(ndtri(0.975))


@dataclass(frozen=True)
class Step:
    """A step of the daily mean at the local midnight before ``date``."""

    date: date
    """The first local day at the new level."""
    size: float
    """delta_hat (C): the new level minus the previous one."""
    std: float
    """Its standard error, sqrt(Cov(delta_hat)_kk) at the chosen theta."""
    statistic: float
    """The likelihood-ratio statistic that admitted it (against the model without it)."""

    @property
    def interval(self) -> tuple[float, float]:
        """The 95 % interval size +- 1.96 std."""
        return (self.size - Z95 * self.std, self.size + Z95 * self.std)


@dataclass(frozen=True)
class StepScan:
    """The outcome of :func:`scan_steps`.

    Attributes
    ----------
    steps : the steps admitted, in date order (empty: the daily mean is constant).
    days : one :class:`aqf.days.DayRow` per local day of the chosen model.
    theta : theta of the chosen model (theta_0 without a step).
    theta_constant : theta_0, the MLE without a step.
    candidates : the first local day after each candidate midnight.
    scores : (M,) t_d^2 of each candidate at theta_0 (the score statistics).
    statistics : (M,) LR_d of the refitted candidate(s) (theta refitted), NaN at the others.
    threshold : c, the statistic a step must exceed.
    false_step_rate : the nominal family-wise rate c was set to.
    """

    steps: tuple[Step, ...]
    days: tuple[DayRow, ...]
    theta: np.ndarray
    theta_constant: np.ndarray
    candidates: tuple[date, ...]
    scores: np.ndarray
    statistics: np.ndarray
    threshold: float
    false_step_rate: float


class _Gls(NamedTuple):
    """The GLS of some steps at one theta."""

    delta: np.ndarray
    cov: np.ndarray
    loglike: float
    """log L at delta_hat."""


class _Pass(NamedTuple):
    """One theta's filter innovations of z and of the regressors (measured samples only)."""

    r_z: np.ndarray
    B: np.ndarray
    r_X: np.ndarray
    """(M, n_obs) innovations of each regressor."""
    level_X: np.ndarray
    """(M,) the filtered daily mean of each regressor at the last sample (b)."""
    loglike: float
    """log L of z with no step."""

    def gls(self, subset: list[int]) -> _Gls:
        """delta_hat, Cov and log L(delta_hat) of the steps ``subset`` (module docstring)."""
        V = self.r_X[subset]
        info = (V / self.B) @ V.T
        score = (V / self.B) @ self.r_z
        cov = np.linalg.inv(info)
        delta = cov @ score
        return _Gls(delta, cov, self.loglike + 0.5 * float(score @ delta))

    def scores(self) -> np.ndarray:
        """(M,) t_d^2 = s_d^2 / I_dd: each midnight's 2 (log L(delta_hat_d) - log L(0)) at this theta."""
        score = (self.r_X / self.B) @ self.r_z
        return score**2 / np.sum(self.r_X**2 / self.B, axis=1)


def _regressors(day_index: np.ndarray, first_days: list[int]) -> np.ndarray:
    """(M, N) X_k[t] = 1 where the local day index of t >= first_days[k]."""
    return (day_index[None, :] >= np.asarray(first_days)[:, None]).astype(float)


def _filter_pass(problem: Problem, models_X: list[ParametrisedModel], X: np.ndarray, theta: np.ndarray) -> _Pass:
    """Innovations of z and of every regressor at theta (the regressors NaN where z is missing)."""
    _, run = run_filter(problem, theta, sensitivities=False)
    observed = np.isfinite(run.b[:, 0])
    B = run.d_B[observed, 0]
    r_z = run.b[observed, 0] * B  # b = r / B for one output
    c = np.asarray(problem.model.readout.daily_mean, dtype=float)
    r_X, level_X = [], []
    for model_X, x in zip(models_X, X):
        _, run_x = run_filter(Problem(model_X, x[:, None], problem.structure), theta, sensitivities=False)
        r_X.append(run_x.b[observed, 0] * B)
        level_X.append(float(run_x.g[-1] @ c))  # the daily mean is constant: its prediction is its filtered value
    r_X = np.array(r_X).reshape(len(models_X), -1)
    return _Pass(r_z, B, r_X, np.array(level_X), loglikelihood_from_run(run).value)


def step_threshold(corr: np.ndarray, false_step_rate: float = FALSE_STEP_RATE) -> float:
    """The (1 - rate) quantile of max_d t_d^2 for t ~ N(0, corr) (module docstring, "The threshold").

    Parameters
    ----------
    corr : (M, M) correlation matrix of the statistics t_d, M >= 1.
    false_step_rate : in (0, 1).
    """
    corr = np.asarray(corr, dtype=float)
    w, V = np.linalg.eigh(corr)
    root = V * np.sqrt(np.clip(w, 0.0, None))  # corr = root root^T
    rng = np.random.default_rng(NULL_SEED)
    maxima = []
    for lo in range(0, NULL_DRAWS, _NULL_BLOCK):
        t = rng.standard_normal((min(_NULL_BLOCK, NULL_DRAWS - lo), corr.shape[0])) @ root.T
        maxima.append(np.max(t * t, axis=1))
    return float(np.quantile(np.concatenate(maxima), 1.0 - false_step_rate))


def _check_options(false_step_rate, max_steps) -> None:
    if isinstance(false_step_rate, bool) or not (isinstance(false_step_rate, (int, float)) and 0.0 < false_step_rate < 1.0):
        raise InputError(f"false_step_rate must be a number in (0, 1), got {false_step_rate!r}",
                         field="false_step_rate")  # fmt: skip
    if not (isinstance(max_steps, (int, np.integer)) and not isinstance(max_steps, bool) and max_steps >= 1):
        raise InputError(f"max_steps must be an integer >= 1, got {max_steps!r}", field="max_steps")


def _candidates(day_index: np.ndarray, observed: np.ndarray, n_days: int) -> list[int]:
    """The local days D = 1..n_days-1 whose midnight splits the measured samples in two
    non-empty parts, the first of several midnights with no measured sample between them."""
    out, previous = [], None
    for D in range(1, n_days):
        before = int(np.sum(observed & (day_index < D)))
        if before == 0 or before == int(observed.sum()) or before == previous:
            continue
        out.append(D)
        previous = before
    return out


def scan_steps(
    model: ParametrisedModel, z, *, start: datetime, tau: float | None = None, tz: str | tzinfo | None = None,
    false_step_rate: float = FALSE_STEP_RATE, max_steps: int = 1, theta_start=None,
) -> StepScan:  # fmt: skip
    """Scan the local midnights of ``z`` for steps of the daily mean (module docstring).

    Parameters
    ----------
    model : a constant-mean model, e.g. :class:`aqf.Drcm4` or ``aqf.Drcm(harmonics=K)``.
    z : (N,) measurements, NaN where missing.
    start : time of z[0]; an aware datetime places the samples on the local calendar.
    tau : sampling interval in minutes; default ``model.tau``.
    tz : IANA zone (or tzinfo) of the local days; default the offset of ``start``.
    false_step_rate : the family-wise false-step rate per series of the threshold.
    max_steps : the most steps admitted (forward selection beyond the first).
    theta_start : a start of the MLE without a step, e.g. the caller's own fit of ``z``:
        Fisher scoring runs from it without the start search (a start outside the MLE's
        bounds is ignored).

    Returns
    -------
    StepScan
        No candidate (a series within one local day, or measured on one side only of
        every midnight): no step, the rows of the constant-mean model.

    Raises
    ------
    InputError
        A drifting mean (field "model"), a rate outside (0, 1), ``max_steps`` < 1, a
        ``start`` that is not a datetime (or naive with ``tz``), a bad ``tau`` or ``tz``;
        and whatever :func:`aqf.identify` raises for the series (too short, unobservable).
    """
    _check_options(false_step_rate, max_steps)
    return decide(scan_fits(model, z, start=start, tau=tau, tz=tz, theta_start=theta_start), false_step_rate, max_steps)


class ScanFits(NamedTuple):
    """The fits of :func:`scan_fits`: everything the decision of :func:`decide` needs."""

    model: ParametrisedModel
    z: np.ndarray
    start: datetime
    tau: float
    tz: str | tzinfo | None
    day_list: list[date]
    first_days: list[int]
    """The candidates as 0-based indices into ``day_list``."""
    X: np.ndarray
    """(M, N) the step regressors, NaN where z is missing."""
    theta_0: np.ndarray
    at_0: _Pass | None
    scores: np.ndarray
    """(M,) t_d^2 at theta_0, the score statistic of each candidate."""
    statistics: np.ndarray
    """(M,) LR_d of the refitted candidates, NaN at the others."""
    refits: dict[int, tuple[FitResult, _Pass]]
    """The MLE refit (its theta_d) and its filter pass per refitted candidate."""


class _Design(NamedTuple):
    """A series on its local calendar with the step regressors of its candidate midnights."""

    problem: Problem
    """The model with the prior of :func:`aqf.estimate` resolved on the series."""
    z: np.ndarray
    day_list: list[date]
    first_days: list[int]
    X: np.ndarray
    """(M, N) the step regressors, NaN where z is missing."""
    models_X: list[ParametrisedModel]
    """The model with each regressor's prior mean x0bar(X_k) (module docstring)."""

    def filter_pass(self, theta) -> _Pass:
        """The innovations of z and of every regressor at theta."""
        return _filter_pass(self.problem, self.models_X, self.X, np.asarray(theta, dtype=float))


def design(model: ParametrisedModel, z, *, start: datetime, tau: float | None = None,
           tz: str | tzinfo | None = None) -> _Design:  # fmt: skip
    """The candidate midnights of ``z`` and their step regressors; the arguments are those of
    :func:`scan_steps`."""
    if not model.constant_mean:
        raise InputError("the step scan needs a constant daily mean: a model without drift", field="model")
    if not isinstance(start, datetime):
        raise InputError(f"start must be a datetime, got {type(start).__name__}", field="start")
    tau = float(model.tau if tau is None else tau)
    if not (math.isfinite(tau) and tau > 0):
        raise InputError(f"tau must be a positive number of minutes, got {tau!r}", field="tau")
    problem = prepare(model, z, purpose="estimate")
    zz = problem.z[:, 0]
    dates = local_dates(start, tau, zz.shape[0], resolve_zone(start, tz))
    day_list = sorted(set(dates))
    position = {d: i for i, d in enumerate(day_list)}
    day_index = np.array([position[d] for d in dates])
    observed = np.isfinite(zz)
    first_days = _candidates(day_index, observed, len(day_list))
    X = _regressors(day_index, first_days)
    X[:, ~observed] = np.nan
    x0bar_z = problem.model.x0bar
    models_X = [replace(problem.model, x0bar=x0bar_z - prepare(model, zz - x, purpose="estimate").model.x0bar)
                for x in X]  # fmt: skip
    return _Design(problem, zz, day_list, first_days, X, models_X)


def scan_fits(model: ParametrisedModel, z, *, start: datetime, tau: float | None = None,
              tz: str | tzinfo | None = None, theta_start=None, refit: str = "two best") -> ScanFits:  # fmt: skip
    """The MLE fit without a step, every candidate's score statistic and the refits of
    ``refit`` (module docstring, "The scan"); the other arguments are those of
    :func:`scan_steps`.

    refit : "two best": theta refitted at the midnights of the two largest score
        statistics (what :func:`scan_steps` does); "best": at that of the largest only;
        "all": at every candidate midnight (the scan's former route); the last two for the
        Monte Carlo that compares the routes.
    """
    if refit not in REFITS:
        raise InputError(f"refit must be one of {REFITS}, got {refit!r}", field="refit")
    d = design(model, z, start=start, tau=tau, tz=tz)
    zz, X, first_days = d.z, d.X, d.first_days
    tau = float(model.tau if tau is None else tau)
    theta_0 = _constant_mle(model, zz, theta_start)
    if not first_days:
        return ScanFits(model, zz, start, tau, tz, d.day_list, [], X, theta_0, None, np.zeros(0), np.zeros(0), {})
    at_0 = d.filter_pass(theta_0)
    scores = at_0.scores()
    statistics, refits = np.full(len(first_days), np.nan), {}
    n_refits = {"best": 1, "two best": 2}.get(refit, len(first_days))
    for k in np.argsort(-scores, kind="stable")[:n_refits].tolist():
        delta_0 = at_0.gls([k]).delta
        fit_k = identify(model, zz - delta_0[0] * np.nan_to_num(X[k]), theta_0, method="mle")
        at_k = d.filter_pass(fit_k.theta)
        statistics[k] = 2.0 * (at_k.gls([k]).loglike - at_0.loglike)
        refits[k] = (fit_k, at_k)
    return ScanFits(model, zz, start, tau, tz, d.day_list, first_days, X, theta_0, at_0, scores, statistics, refits)


def _constant_mle(model: ParametrisedModel, z: np.ndarray, theta_start) -> np.ndarray:
    """theta_0: the MLE without a step, by Fisher scoring from ``theta_start`` when given and
    inside the MLE's bounds (a fit of the caller's), else from the start search."""
    if theta_start is not None:
        try:
            return identify(model, z, np.asarray(theta_start, dtype=float), method="mle", search=None).theta
        except ParameterDomainError as e:
            if e.field != "theta0":
                raise
    return identify(model, z, method="mle").theta


def decide(fits: ScanFits, false_step_rate: float = FALSE_STEP_RATE, max_steps: int = 1) -> StepScan:
    """The steps and per-day rows of :func:`scan_fits` at the threshold of ``false_step_rate``
    (module docstring, "The threshold", "Per-day rows")."""
    _check_options(false_step_rate, max_steps)
    model, zz, theta_0 = fits.model, fits.z, fits.theta_0
    candidates = tuple(fits.day_list[d] for d in fits.first_days)

    def rows(theta, z):
        return estimate(model, theta, z, fits.start, smooth=True, tau=fits.tau, tz=fits.tz).days

    no_step = _Gls(np.zeros(0), np.zeros((0, 0)), math.nan)
    if not fits.first_days:
        return StepScan((), _rows_with_steps(rows(theta_0, zz), [], no_step, np.zeros(0)), theta_0, theta_0, (),
                        np.zeros(0), np.zeros(0), math.inf, float(false_step_rate))  # fmt: skip
    at_0 = fits.at_0
    info = (at_0.r_X / at_0.B) @ at_0.r_X.T
    scale = 1.0 / np.sqrt(np.diag(info))
    threshold = step_threshold(info * np.outer(scale, scale), false_step_rate)
    best = max(fits.refits, key=lambda k: fits.statistics[k])
    if not fits.statistics[best] > threshold:
        return StepScan((), _rows_with_steps(rows(theta_0, zz), [], no_step, np.zeros(0)), theta_0, theta_0,
                        candidates, fits.scores, fits.statistics, threshold, float(false_step_rate))  # fmt: skip
    found = fitted_steps(fits, threshold, max_steps)
    theta = found.fit.theta
    days = _rows_with_steps(rows(theta, found.corrected), found.first_days, found.gls, found.level_X)
    return StepScan(found.steps, days, theta, theta_0, candidates, fits.scores, fits.statistics, threshold,
                    float(false_step_rate))  # fmt: skip


class FittedSteps(NamedTuple):
    """The steps of the best refitted midnight and of the forward selection after it."""

    fit: FitResult
    """The MLE refit of theta at the best midnight (theta of the model with the steps)."""
    steps: tuple[Step, ...]
    corrected: np.ndarray
    """z - X delta_hat: the series with the steps taken out."""
    first_days: list[int]
    gls: _Gls
    level_X: np.ndarray


def fitted_steps(fits: ScanFits, threshold: float, max_steps: int = 1) -> FittedSteps:
    """The refitted midnight of the largest LR, with further midnights added while one's LR
    exceeds ``threshold`` (up to ``max_steps``); the fits must have a candidate."""
    best = max(fits.refits, key=lambda k: fits.statistics[k])
    fit_best, at = fits.refits[best]
    chosen, lr = _forward([best], [float(fits.statistics[best])], at, threshold, max_steps)
    fit = at.gls(chosen)
    steps = tuple(Step(fits.day_list[fits.first_days[k]], float(fit.delta[i]), float(math.sqrt(fit.cov[i, i])), lr[i])
                  for i, k in enumerate(chosen))  # fmt: skip
    corrected = fits.z - fit.delta @ np.nan_to_num(fits.X[chosen])
    return FittedSteps(fit_best, steps, corrected, [fits.first_days[k] for k in chosen], fit, at.level_X[chosen])


def _forward(chosen: list[int], lr: list[float], at: _Pass, threshold: float, max_steps: int):
    """Add the midnight whose LR against the current steps is largest while it exceeds the
    threshold (theta kept); the steps in date order with the LR that admitted each."""
    current = at.gls(chosen).loglike
    while len(chosen) < min(max_steps, at.r_X.shape[0]):
        trials = [(at.gls(sorted(chosen + [k])).loglike, k) for k in range(at.r_X.shape[0]) if k not in chosen]
        loglike, k = max(trials)
        if not 2.0 * (loglike - current) > threshold:
            break
        chosen, lr, current = chosen + [k], lr + [2.0 * (loglike - current)], loglike
    order = np.argsort(chosen)
    return [chosen[i] for i in order], [lr[i] for i in order]


def _rows_with_steps(days: tuple[DayRow, ...], steps_days: list[int], fit: _Gls, level_X: np.ndarray
                     ) -> tuple[DayRow, ...]:  # fmt: skip
    """The corrected series' rows with the steps in force added (module docstring, "Per-day rows")."""
    out: list[DayRow] = []
    g_prev = None
    for D, row in enumerate(days):
        g = np.array([1.0 if D >= s else 0.0 for s in steps_days])
        lever = g - level_X
        mean = row.daily_mean + float(g @ fit.delta)
        std = math.sqrt(row.daily_mean_std**2 + float(lever @ fit.cov @ lever))
        change = change_std = None
        if g_prev is not None:  # the model's change: the step of this midnight, exactly 0 elsewhere
            e = g - g_prev
            change = float(e @ fit.delta)
            change_std = math.sqrt(float(e @ fit.cov @ e))
        out.append(replace(row, daily_mean=mean, daily_mean_std=std, change=change, change_std=change_std))
        g_prev = g
    return tuple(out)
