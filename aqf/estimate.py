"""State estimation with a given theta: the daily curve, the daily mean and the rhythm.

One pass of the UD filter (Algorithm 1) gives the a priori g[t] of eq. 2 (the paper's
Fig. 1 curve H g[t]) and, from the same array step, the a posteriori (filtered) estimate

    x[t|t] = g[t] + P H^T B^{-1} r = g[t] + P H^T b,   b = (U_B D_B)^{-1} r  (U_B = 1, m = 1)
    P[t|t] = P - P H^T D_B^{-1} H P,

with no matrix inverse. What is reported is the model's: its
:class:`aqf.lqg.StateReadout` says which linear functionals of x[t|t] are the daily mean,
the circadian wave and the deviation, and its ``rhythm`` reads the amplitude and the peak
time off the final filtered state, which has seen every sample (for the 4dDRCM the
circadian pair rotates by omega tau per sample: amplitude sqrt(2 (x1^2 + x2^2)), peak of
x1 + x2).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from datetime import datetime, timedelta, tzinfo

import numpy as np
from scipy.special import chdtrc  # chi-square survival; scipy.stats is slow to import

from .errors import InputError
from .functional import prepare, run_filter
from .lqg import ParametrisedModel, Rhythm, check_theta
from .days import DayRow, day_bounds, day_rows, resolve_zone
from .smoother import linear_functional_variance, ud_rts_smoother
from .timestamps import on_model_grid
from .udfilter import UDFilterRun

__all__ = ["Estimate", "EstimateSummary", "Whiteness", "estimate", "estimate_summary", "ljung_box"]


@dataclass(frozen=True)
class Whiteness:
    """Ljung-Box portmanteau test of the standardized innovations (white if the model fits)."""

    statistic: float
    p_value: float
    lags: int
    mean: float
    """Sample mean (0 for a correct model)."""
    variance: float
    """Sample variance (1 for a correct model)."""


@dataclass(frozen=True)
class Estimate:
    """The filtered daily thermometry picture for one series (N samples).

    Attributes
    ----------
    curve : (N,) H x[t|t], the fitted temperature curve.
    predicted_curve : (N,) H g[t], the one-step prediction (the paper's Fig. 1 curve).
    circadian : (N,) the filtered circadian wave (x1 + x2 for the 4dDRCM), or None for a
        model without one.
    deviation : (N,) the filtered thermoregulation deviation (x3), or None.
    daily_mean, daily_mean_std : (N,) the filtered daily mean (x4[t|t]) and its standard
        deviation (sqrt(P[t|t]_44)).
    daily_mean_final, daily_mean_final_std : at the last sample (all data seen).
    amplitude : amplitude of the circadian wave (C), or None.
    acrophase_minutes : time of the peak, minutes after midnight when ``start`` is given,
        else minutes after z[0] modulo the period; None without a wave.
    acrophase_clock : "HH:MM" when ``start`` is given and the model has a wave, else None.
    standardized_innovations : (N,) r[t] / sqrt(B[t]); NaN where z[t] is missing.
    whiteness : Ljung-Box test of the standardized innovations.
    state : (N, n) x[t|t]; covariance : (N, n, n) P[t|t].
    smoothed_curve, smoothed_circadian, smoothed_daily_mean, smoothed_daily_mean_std,
    smoothed_state, smoothed_covariance : the same from the fixed-interval smoother
        (x[t|N], P[t|N], every sample seen; :mod:`aqf.smoother`) with ``smooth=True``,
        else None (``smoothed_circadian`` is None also for a model without a wave).
    smoothed_daily_mean_overall, smoothed_daily_mean_overall_std : the average of the
        smoothed daily mean over the whole series and its std (lag covariances included);
        for a constant daily mean, x4[t|N] itself.
    days : one :class:`aqf.days.DayRow` per local calendar day (daily mean +- std, its
        change from the previous day, amplitude, acrophase clock, n_observed) with
        ``smooth=True``, ``start`` and ``tau``; else None.
    """

    curve: np.ndarray
    predicted_curve: np.ndarray
    circadian: np.ndarray | None
    deviation: np.ndarray | None
    daily_mean: np.ndarray
    daily_mean_std: np.ndarray
    daily_mean_final: float
    daily_mean_final_std: float
    amplitude: float | None
    acrophase_minutes: float | None
    acrophase_clock: str | None
    standardized_innovations: np.ndarray
    whiteness: Whiteness
    state: np.ndarray
    covariance: np.ndarray
    smoothed_curve: np.ndarray | None = None
    smoothed_circadian: np.ndarray | None = None
    smoothed_daily_mean: np.ndarray | None = None
    smoothed_daily_mean_std: np.ndarray | None = None
    smoothed_daily_mean_overall: float | None = None
    smoothed_daily_mean_overall_std: float | None = None
    smoothed_state: np.ndarray | None = None
    smoothed_covariance: np.ndarray | None = None
    days: tuple[DayRow, ...] | None = None


@dataclass(frozen=True)
class EstimateSummary:
    """The fields of an :class:`Estimate` with ``smooth=True`` that are not per sample
    (:func:`estimate_summary`); ``days`` is None also where its rows were not needed (one
    local day of a constant daily mean)."""

    daily_mean_final: float
    daily_mean_final_std: float
    amplitude: float | None
    acrophase_minutes: float | None
    acrophase_clock: str | None
    whiteness: Whiteness
    smoothed_daily_mean_overall: float
    smoothed_daily_mean_overall_std: float
    days: tuple[DayRow, ...] | None


def ljung_box(x: np.ndarray, lags: int | None = None) -> Whiteness:
    """Ljung-Box Q = n (n + 2) sum_{k=1}^{h} rho_k^2 / (n - k) on the finite values of x.

    Gaps are closed up (the statistic then slightly understates correlation across gaps).
    """
    x = np.asarray(x, dtype=float)
    finite = np.isfinite(x)
    if not finite.all():
        x = x[finite]
    n = x.size
    if lags is None:
        lags = int(min(20, max(1, n // 5)))
    if n == 0:  # np.mean and np.var of nothing: NaN
        return Whiteness(0.0, 1.0, 0, math.nan, math.nan)
    # np.mean and np.var(ddof=0, 1) are these sums over these counts
    mean = float(x.sum()) / n
    xc = x - mean
    squares = float((xc * xc).sum())
    var = squares / n
    if n < 3 or var == 0.0:
        return Whiteness(0.0, 1.0, 0, mean, var)
    lags = int(min(lags, n - 1))
    denom = float(xc @ xc)
    q = 0.0
    for k in range(1, lags + 1):
        rho = float(xc[k:] @ xc[:-k]) / denom
        q += rho * rho / (n - k)
    q *= n * (n + 2)
    return Whiteness(float(q), float(chdtrc(lags, q)), lags, mean, squares / (n - 1))



def _filter_pass(model, theta, z, start, tz):
    """The problem of the series (on the model's grid, prepared for the estimate), the filter
    pass at theta without sensitivities, and the start (the series' first timestamp when
    ``start`` is None): what :func:`estimate` and :func:`estimate_summary` both begin with."""
    z, first = on_model_grid(model, z, tz=tz)
    start = first if start is None else start
    problem = prepare(model, z, purpose="estimate")
    theta = check_theta(theta, len(problem.model.param_names))
    system, run = run_filter(problem, theta, sensitivities=False)
    if system.m != 1:
        raise InputError("estimate summarises a series with one output", field="model")
    return problem, system, run, start


def estimate(
    model: ParametrisedModel, theta, z, start: datetime | None = None, *, smooth: bool = False,
    tau: float | None = None, tz: str | tzinfo | None = None,
) -> Estimate:  # fmt: skip
    """Filter the series with theta and summarise it (and smooth it with ``smooth``).

    Parameters
    ----------
    model : ParametrisedModel, e.g. :class:`aqf.Drcm4`; its prior is resolved on ``z`` for
        the purpose "estimate" (for the 4dDRCM "auto" prior: the cosinor mean with a
        diffuse covariance, so that the reported daily-mean std is not overconfident).
    theta : (p,) parameters, e.g. [lambda, sigma].
    z : (N,) measurements, NaN for missing samples; or a pandas Series with a
        DatetimeIndex, put on the model's grid by :func:`aqf.timestamps.on_model_grid`.
    start : time of z[0], to express the acrophase as a clock time; default the first
        slot of a timestamped ``z``.
    smooth : also run the fixed-interval smoother on the same pass (the RTS smoother in UD
        factors, :func:`aqf.smoother.ud_rts_smoother`) and fill the ``smoothed_*`` fields.
    tau : sampling interval in minutes; with ``smooth`` and ``start`` it places the samples
        on the calendar for the per-day rows (``days``, :func:`aqf.days.day_rows`).
    tz : IANA zone (e.g. "Europe/Berlin") of the local days; default the UTC offset of
        ``start``. Also the zone of naive timestamps of a timestamped ``z``.

    Returns
    -------
    Estimate
    """
    problem, system, run, start = _filter_pass(model, theta, z, start, tz)
    x_f, P_f, std_innov = _filtered(problem.z[:, 0], system.H[0], run)
    readout = problem.model.readout
    mean, mean_std = _component(readout.daily_mean, x_f, P_f)
    circadian = None if readout.circadian is None else x_f @ readout.circadian
    deviation = None if readout.deviation is None else x_f @ readout.deviation
    N = problem.z.shape[0]
    rhythm = problem.model.rhythm(x_f[-1], N - 1)
    amplitude, acrophase, clock = (None, None, None) if rhythm is None else _acrophase(rhythm, start)
    smoothed = _smoothed_fields(problem, system, run, start, tau, tz) if smooth else {}
    return Estimate(
        curve=x_f @ system.H[0],
        predicted_curve=run.g[:N] @ system.H[0],
        circadian=circadian,
        deviation=deviation,
        daily_mean=mean,
        daily_mean_std=mean_std,
        daily_mean_final=float(mean[-1]),
        daily_mean_final_std=float(mean_std[-1]),
        amplitude=amplitude,
        acrophase_minutes=acrophase,
        acrophase_clock=clock,
        standardized_innovations=std_innov,
        whiteness=ljung_box(std_innov),
        state=x_f,
        covariance=P_f,
        **smoothed,
    )


def estimate_summary(
    model: ParametrisedModel, theta, z, start: datetime | None = None, *, tau: float | None = None,
    tz: str | tzinfo | None = None,
) -> EstimateSummary:  # fmt: skip
    """The summary of ``estimate(model, theta, z, start, smooth=True, tau=tau, tz=tz)``
    without its per-sample arrays, from the same filter pass.

    Of the filtered states only the last, x[N-1|N-1] and P[N-1|N-1], is formed (the final
    daily mean and the rhythm read it; the innovations give the whiteness test). The
    smoother runs only where the summary needs it: for a model whose daily mean is constant
    (``model.constant_mean``: no process noise on that state, an identity row of Phi) every
    smoothed value of it is the last filtered one, x_m[t|N] = x_m[N-1|N-1], and so is their
    average, whose variance is P[N-1|N-1]_mm; with one local day (no per-day rows) those
    are the smoothed daily mean and its std. A drifting mean or two or more local days (the
    per-day rows) run the smoother as :func:`estimate` does.

    Every field equals :func:`estimate`'s bit for bit (the daily-mean readout of every
    model of the library is one state, so its products with the last state are exact in
    any order), except that the identity's smoothed mean and std are the filter's values
    where the smoother's carry its own roundings: they differ by about 1e-13 C
    (tests/tolerances.py ``RTOL_SMOOTHED_MEAN_IDENTITY``).
    """
    problem, system, run, start = _filter_pass(model, theta, z, start, tz)
    N = problem.z.shape[0]
    x_last, P_last, std_innov = _filtered(problem.z[:, 0], system.H[0], run, last_only=True)
    readout = problem.model.readout
    mean, mean_std = _component(readout.daily_mean, x_last, P_last)
    rhythm = problem.model.rhythm(x_last[-1], N - 1)
    amplitude, acrophase, clock = (None, None, None) if rhythm is None else _acrophase(rhythm, start)
    if problem.model.constant_mean and not _several_days(start, tau, tz, N):
        smoothed_mean, smoothed_std, days = float(mean[-1]), float(mean_std[-1]), None
    else:
        smoothed = _smoothed_fields(problem, system, run, start, tau, tz)
        smoothed_mean = smoothed["smoothed_daily_mean_overall"]
        smoothed_std, days = smoothed["smoothed_daily_mean_overall_std"], smoothed["days"]
    return EstimateSummary(
        daily_mean_final=float(mean[-1]), daily_mean_final_std=float(mean_std[-1]), amplitude=amplitude,
        acrophase_minutes=acrophase, acrophase_clock=clock, whiteness=ljung_box(std_innov),
        smoothed_daily_mean_overall=smoothed_mean, smoothed_daily_mean_overall_std=smoothed_std, days=days,
    )  # fmt: skip


def _several_days(start: datetime | None, tau: float | None, tz, N: int) -> bool:
    """Whether :func:`estimate` would give the N samples two or more per-day rows."""
    if start is None or tau is None:
        return False
    if not (isinstance(tau, (int, float)) and math.isfinite(tau) and tau > 0):
        raise InputError(f"tau must be a positive number of minutes, got {tau!r}", field="tau")
    bounds, _ = day_bounds(start, float(tau), N, resolve_zone(start, tz))
    return len(bounds) > 2


def _smoothed_fields(problem, system, run: UDFilterRun, start, tau, tz) -> dict:
    """The ``smoothed_*`` fields and ``days`` of :class:`Estimate` from the UD RTS smoother on the filter pass."""
    sm = ud_rts_smoother(system, run, problem.z)
    readout = problem.model.readout
    days = None
    if start is not None and tau is not None:
        if not (isinstance(tau, (int, float)) and math.isfinite(tau) and tau > 0):
            raise InputError(f"tau must be a positive number of minutes, got {tau!r}", field="tau")
        days = day_rows(problem.model, sm, problem.z, tau=float(tau), start=start, tz=tz)
    N = problem.z.shape[0]
    overall_std = math.sqrt(linear_functional_variance(sm, np.full(N, 1.0 / N), readout.daily_mean))
    covariance = sm.covariance  # a property that multiplies the factors out: once
    mean, mean_std = _component(readout.daily_mean, sm.state, covariance)
    return {
        "smoothed_curve": sm.state @ system.H[0],
        "smoothed_circadian": None if readout.circadian is None else sm.state @ readout.circadian,
        "smoothed_daily_mean": mean,
        "smoothed_daily_mean_std": mean_std,
        "smoothed_daily_mean_overall": float(np.mean(mean)),
        "smoothed_daily_mean_overall_std": overall_std,
        "smoothed_state": sm.state,
        "smoothed_covariance": covariance,
        "days": days,
    }


def _filtered(z: np.ndarray, h: np.ndarray, run: UDFilterRun,
              last_only: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x[t|t], P[t|t] and r[t] / sqrt(B[t]) of a one-output pass (h the row of H).

    With one output U_B = 1, so G = P h^T and the update is a rank-one correction,
    vectorised over t (a per-sample LAPACK call costs seconds under threaded BLAS).
    ``last_only``: x[t|t] and P[t|t] of the last sample only, (1, n) and (1, n, n), the
    same values as the last rows of the whole (each row's sums do not depend on the others).
    """
    N = z.shape[0]
    rows = slice(N - 1, N) if last_only else slice(0, N)
    P = np.einsum("tij,tj,tkj->tik", run.U[rows], run.d[rows], run.U[rows])  # P = U D U^T
    obs = np.isfinite(z)
    b = np.where(obs, run.b[:, 0], 0.0)
    d_B = np.where(obs, run.d_B[:, 0], 1.0)
    std_innov = np.where(obs, b * np.sqrt(d_B), np.nan)  # r / sqrt(B)
    obs, b, d_B = obs[rows], b[rows], d_B[rows]
    PHt = P @ h  # (N, n)
    x_f = run.g[rows] + PHt * b[:, None]  # x[t|t] = g + P H^T B^-1 r
    P_f = P - np.einsum("ti,tj->tij", PHt, PHt) / d_B[:, None, None]  # P - P H^T B^-1 H P
    P_f[~obs] = P[~obs]
    return x_f, P_f, std_innov


def _component(weights: np.ndarray, x_f: np.ndarray, P_f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """c^T x[t|t] and its standard deviation sqrt(c^T P[t|t] c) for the weights c."""
    var = np.einsum("i,tij,j->t", weights, P_f, weights)
    return x_f @ weights, np.sqrt(np.maximum(var, 0.0))


def _acrophase(rhythm: Rhythm, start: datetime | None) -> tuple[float, float, str | None]:
    """Amplitude, acrophase in minutes (after midnight when ``start`` is given) and "HH:MM"."""
    clock = None
    if start is not None:
        midnight = start.replace(hour=0, minute=0, second=0, microsecond=0)
        offset = (start - midnight).total_seconds() / 60.0
        acrophase = (offset + rhythm.peak_minutes) % rhythm.period
        peak = midnight + timedelta(minutes=acrophase)
        clock = f"{peak.hour:02d}:{peak.minute:02d}"
    else:
        acrophase = rhythm.peak_minutes
    return float(rhythm.amplitude), float(acrophase), clock
