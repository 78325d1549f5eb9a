"""Least-squares cosinor with heteroskedasticity-and-autocorrelation-consistent intervals.

The classical single-component cosinor (Nelson et al. 1979, Cornelissen 2014) fits

    z[t] = M + beta cos(omega t) + gamma sin(omega t) + e[t],   omega = 2 pi / period,

by ordinary least squares on the observed samples. Written as a wave,
beta cos(omega t) + gamma sin(omega t) = A cos(omega (t - t_peak)) with

    A = sqrt(beta^2 + gamma^2)              (amplitude, C)
    t_peak = atan2(gamma, beta) / omega     (acrophase: time of the peak, mod period)

and M is the MESOR (the rhythm-adjusted mean). It is reported beside the state-space
answer so that users of cosinor tools can compare like for like: M plays the part of the
daily mean u*, A and t_peak those of the amplitude and acrophase of the filtered wave.

Thermometry residuals are strongly autocorrelated (the AR(1) deviation of the model), so
the textbook OLS standard errors are far too small. The covariance of (M, beta, gamma) is
the Newey-West (1987) sandwich

    V = n / (n - 3) (X^T X)^{-1} S (X^T X)^{-1},
    S = sum_t s_t s_t^T + sum_{l=1}^{L} w_l sum_t (s_t s_{t-l}^T + s_{t-l} s_t^T),
    s_t = x_t e_t,   w_l = 1 - l / (L + 1)  (Bartlett kernel),

with the lags l counted on the sampling grid: a missing sample contributes s_t = 0, so
two samples l grid steps apart are paired whatever lies between them. On a series without
gaps this is exactly statsmodels' ``OLS(...).fit(cov_type="HAC", cov_kwds={"maxlags": L,
"use_correction": True})`` (and Stata's ``newey``: the factor n / (n - 3) is its small-sample
correction).
The default L is Andrews' (1991) data-driven bandwidth for the Bartlett kernel with AR(1)
approximations of the score columns a (as R's ``sandwich::bwAndrews``, unit weights):

    L = ceil(1.1447 (alpha n)^(1/3)),
    alpha = sum_a 4 rho_a^2 s_a^4 / ((1 - rho_a)^6 (1 + rho_a)^2) / sum_a s_a^4 / (1 - rho_a)^4,

rho_a and s_a^2 the lag-one coefficient and innovation variance of column a on the grid.
It follows the autocorrelation of the data: body temperature deviations correlate over
hours, and a fixed rule such as Newey and West's floor(4 (n/100)^(2/9)) (5 lags, 25 min,
for two days at 5 min) would leave the standard errors far too small. Measured on the
Table-1 simulation (theta = (0.01, 0.3), u* = 36.6, two days at 5 min, 200 seeds;
``tests/test_cosinor.py::test_mesor_coverage_on_the_model_simulation``): the 95 % MESOR
interval covers u* in 75 % of the seeds with this L (median 24) and in 53 % with L = 5.
HAC intervals stay optimistic when the series spans few correlation times; the
state-space daily-mean standard deviation is the primary uncertainty of the level.

The intervals of A and t_peak come from the delta method on (beta, gamma):

    grad A      = (beta, gamma) / A,
    grad t_peak = (-gamma, beta) / (omega A^2),

so var = grad^T V_(beta, gamma) grad, and the 95 % intervals are estimate +- 1.96 SE
(normal quantiles, as the HAC covariance is asymptotic). The acrophase interval is only
meaningful when the amplitude is clearly non-zero (``p_value`` of the Wald test of
beta = gamma = 0 small); when its half-width reaches half a period it covers the whole
cycle and is reported as None.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime

import numpy as np
from scipy.special import chdtrc, ndtri

from .errors import InputError, SeriesTooShortError

__all__ = ["Cosinor", "andrews_lags", "clock_text", "cosinor", "hac_meat", "minutes_after_local_midnight"]

#: Normal 97.5 % quantile: the two-sided 95 % intervals.
Z_95 = float(ndtri(0.975))


@dataclass(frozen=True)
class Cosinor:
    """A single-component cosinor fit with HAC (Newey-West) standard errors.

    Attributes
    ----------
    mesor, amplitude : C.
    acrophase_minutes : time of the peak, minutes after local midnight when the series'
        start time is known, else minutes after z[0] (both modulo the period).
    acrophase_clock : "HH:MM" when the start time is known, else None.
    std_errors : {"mesor", "amplitude", "acrophase_minutes"} (C, C, minutes).
    ci95 : {"mesor": (lo, hi), "amplitude": (lo, hi), "acrophase_minutes": (lo, hi) or None,
        "acrophase_clock": (lo, hi) or None}; an acrophase interval may wrap past midnight
        (lo > hi); the amplitude interval is cut at 0.
    p_value : Wald test (chi-square, 2 df, HAC covariance) of "no rhythm", beta = gamma = 0.
    beta, gamma : the cosine and sine coefficients; covariance : (3, 3) HAC covariance
        of (mesor, beta, gamma).
    maxlags : the Bartlett lag window L; n_observed : samples used; period : minutes.
    """

    mesor: float
    amplitude: float
    acrophase_minutes: float
    acrophase_clock: str | None
    std_errors: dict
    ci95: dict
    p_value: float
    beta: float
    gamma: float
    covariance: np.ndarray
    maxlags: int
    n_observed: int
    period: float

    def to_json(self) -> dict:
        """Plain JSON-ready data (lists, floats, strings, None) for a result document."""

        def pair(p):
            return None if p is None else [p[0], p[1]]

        return {
            "mesor": self.mesor,
            "amplitude": self.amplitude,
            "acrophase_clock": self.acrophase_clock,
            "acrophase_minutes": self.acrophase_minutes,
            "std_errors": dict(self.std_errors),
            "ci95": {k: pair(v) for k, v in self.ci95.items()},
            "p_value": self.p_value,
            "maxlags": self.maxlags,
            "n_observed": self.n_observed,
            "method": "OLS cosinor, Newey-West HAC covariance (Bartlett), delta method for amplitude and acrophase",
        }


def minutes_after_local_midnight(start: datetime) -> float:
    """Minutes from the local midnight of ``start``'s own day (in its own UTC offset) to it."""
    midnight = start.replace(hour=0, minute=0, second=0, microsecond=0)
    return (start - midnight).total_seconds() / 60.0


def clock_text(minutes: float) -> str:
    """"HH:MM" of a time of day given in minutes after midnight (rounded to the minute)."""
    m = int(round(minutes)) % 1440
    return f"{m // 60:02d}:{m % 60:02d}"


def andrews_lags(scores: np.ndarray, n_observed: int) -> int:
    """Andrews' (1991) AR(1) plug-in bandwidth for the Bartlett kernel (see the module text)."""
    num = den = 0.0
    for column in scores.T:
        previous, current = column[:-1], column[1:]
        ss = float(previous @ previous)
        if ss == 0.0:
            continue
        rho = min(max(float(current @ previous) / ss, -0.99), 0.99)
        var = float(np.mean((current - rho * previous) ** 2))
        num += 4.0 * rho**2 * var**2 / ((1.0 - rho) ** 6 * (1.0 + rho) ** 2)
        den += var**2 / (1.0 - rho) ** 4
    alpha = num / den if den > 0.0 else 0.0
    return int(min(math.ceil(1.1447 * (alpha * n_observed) ** (1.0 / 3.0)), scores.shape[0] - 1))


def hac_meat(scores: np.ndarray, maxlags: int) -> np.ndarray:
    """S = Gamma_0 + sum_l w_l (Gamma_l + Gamma_l^T), Gamma_l = sum_t s_t s_{t-l}^T, Bartlett w_l.

    ``scores`` is (N, p) on the sampling grid, zero rows where a sample is missing.
    """
    S = scores.T @ scores
    for lag in range(1, maxlags + 1):
        weight = 1.0 - lag / (maxlags + 1.0)
        gamma_l = scores[lag:].T @ scores[:-lag]
        S += weight * (gamma_l + gamma_l.T)
    return S


def _design(n: int, interval_minutes: float, origin_minutes: float, omega: float) -> np.ndarray:
    t = origin_minutes + interval_minutes * np.arange(n)
    return np.column_stack([np.ones(n), np.cos(omega * t), np.sin(omega * t)])


def _check_inputs(z, interval_minutes: float, period: float) -> np.ndarray:
    z = np.asarray(z, dtype=float)
    if z.ndim != 1:
        raise InputError(f"z must be one-dimensional, got shape {z.shape}", field="z")
    if np.isinf(z).any():
        raise InputError("z has infinite values (use NaN for a missing sample)", field="z")
    if not (math.isfinite(interval_minutes) and interval_minutes > 0):
        raise InputError(f"interval_minutes must be positive, got {interval_minutes!r}", field="interval_minutes")
    if not (math.isfinite(period) and period > 0):
        raise InputError(f"period must be positive, got {period!r}", field="period")
    return z


def cosinor(
    z,
    *,
    interval_minutes: float,
    period: float = 1440.0,
    start: datetime | None = None,
    maxlags: int | None = None,
) -> Cosinor:
    """Fit the single-component cosinor to a regularly sampled series.

    Parameters
    ----------
    z : (N,) measurements on a regular grid, NaN for missing samples.
    interval_minutes : the sampling interval tau.
    period : the rhythm's period in minutes (24 h).
    start : time of z[0] (aware); the acrophase is then a local clock time in start's offset.
    maxlags : Bartlett lag window L in grid steps; default Andrews' AR(1) plug-in bandwidth.

    Returns
    -------
    Cosinor

    Raises
    ------
    InputError, SeriesTooShortError
    """
    z = _check_inputs(z, float(interval_minutes), float(period))
    observed = np.isfinite(z)
    n_obs = int(observed.sum())
    if n_obs < 4:
        raise SeriesTooShortError(f"the cosinor needs at least 4 observed samples, got {n_obs}", field="z")
    omega = 2.0 * math.pi / period
    origin = 0.0 if start is None else minutes_after_local_midnight(start)
    X = _design(z.size, float(interval_minutes), origin, omega)
    X_obs = X[observed]
    if np.linalg.matrix_rank(X_obs) < 3:
        raise InputError("the observed samples do not determine a cosinor (all at one phase)", field="z")
    coef, *_ = np.linalg.lstsq(X_obs, z[observed], rcond=None)
    residual = np.where(observed, z - X @ coef, 0.0)
    scores = X * residual[:, None]
    if maxlags is None:
        maxlags = andrews_lags(scores, n_obs)
    if not (isinstance(maxlags, (int, np.integer)) and 0 <= maxlags < z.size):
        raise InputError(f"maxlags must be an integer in [0, {z.size - 1}], got {maxlags!r}", field="maxlags")
    bread = np.linalg.inv(X_obs.T @ X_obs)
    meat = hac_meat(scores, int(maxlags))
    V = n_obs / (n_obs - 3.0) * (bread @ meat @ bread)
    return _summarise(coef, V, omega, float(period), start is not None, int(maxlags), n_obs)


def _summarise(coef, V, omega, period, has_clock, maxlags, n_obs) -> Cosinor:
    mesor, beta, gamma = (float(c) for c in coef)
    amplitude = math.hypot(beta, gamma)
    V_bg = V[1:, 1:]
    se_mesor = math.sqrt(max(V[0, 0], 0.0))
    if amplitude > 0.0:
        grad_amplitude = np.array([beta, gamma]) / amplitude
        grad_peak = np.array([-gamma, beta]) / (omega * amplitude * amplitude)
        se_amplitude = math.sqrt(max(grad_amplitude @ V_bg @ grad_amplitude, 0.0))
        se_peak = math.sqrt(max(grad_peak @ V_bg @ grad_peak, 0.0))
    else:
        se_amplitude, se_peak = math.sqrt(max(np.trace(V_bg) / 2.0, 0.0)), math.inf
    peak = (math.atan2(gamma, beta) / omega) % period
    # pinv: a noise-free constant series has V = 0 (and then no rhythm, p = 1)
    wald = float(np.array([beta, gamma]) @ np.linalg.pinv(V_bg) @ np.array([beta, gamma]))
    half = Z_95 * se_peak
    if half < period / 2.0:
        peak_ci = ((peak - half) % period, (peak + half) % period)
        clock_ci = (clock_text(peak_ci[0]), clock_text(peak_ci[1])) if has_clock else None
    else:
        peak_ci = clock_ci = None
    return Cosinor(
        mesor=mesor,
        amplitude=amplitude,
        acrophase_minutes=peak,
        acrophase_clock=clock_text(peak) if has_clock else None,
        std_errors={"mesor": se_mesor, "amplitude": se_amplitude,
                    "acrophase_minutes": se_peak if math.isfinite(se_peak) else None},
        ci95={
            "mesor": (mesor - Z_95 * se_mesor, mesor + Z_95 * se_mesor),
            "amplitude": (max(amplitude - Z_95 * se_amplitude, 0.0), amplitude + Z_95 * se_amplitude),
            "acrophase_minutes": peak_ci,
            "acrophase_clock": clock_ci,
        },
        p_value=float(chdtrc(2, wald)),
        beta=beta,
        gamma=gamma,
        covariance=V,
        maxlags=maxlags,
        n_observed=n_obs,
        period=period,
    )
