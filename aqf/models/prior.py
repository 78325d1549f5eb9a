"""Empirical initial conditions for the 4dDRCM filter from the series alone (prior "auto").

Specific to :class:`aqf.models.drcm4.Drcm4`; another family brings its own.

A real series comes with neither the daily mean u* nor the circadian phase. The "auto"
prior fits a least-squares cosinor z[k] ~ M + a cos(omega tau k) + b sin(omega tau k)
to the measured samples and maps it to the state at the first sample:
x1 + x2 = a, x1 - x2 = b (so that x1 + x2 follows a cos + b sin under the rotation of
eq. 3), x3 = 0, x4 = M. Pi0 is diagonal: the cosinor's OLS variances inflated for the
serial correlation of x3 (FILTER_INFLATION = 25, floors (0.05 C)^2), and sigma^2 (the
stationary variance of x3) for x3. The likelihood (method "mle") uses the same mean with
a 4x wider inflation (LIKELIHOOD_INFLATION = 100), because the prior comes from the very
data the likelihood scores; :func:`aqf.estimate` keeps the mean with the diffuse
covariance diag(1, 1, sigma^2, 4) (``Drcm4.prior_for("estimate", z)``), so that its
daily-mean std is honest. docs/accuracy.md has the Monte Carlo behind each choice.

:func:`moment_theta` and :func:`search_candidates` give :func:`aqf.identify` its
deterministic, data-derived starting candidates (the search before the local optimizer).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np

from ..lqg import SearchPlan

__all__ = [
    "cosinor_design", "cosinor_fit", "auto_prior", "moment_theta", "moment_noise", "search_candidates",
    "search_plan", "grid_plan", "GRID_LAMBDA_TAU", "GRID_SIGMA_FACTORS", "FIRST_CELLS",
]  # fmt: skip


def cosinor_design(k: np.ndarray, tau: float, period: float, harmonics: int = 1) -> np.ndarray:
    """Columns [1, cos(j phi), sin(j phi) for j = 1..harmonics] at samples k, phi = 2 pi tau k / period."""
    phase = 2.0 * np.pi * tau * np.asarray(k, dtype=float) / period
    cols = [np.ones(phase.size)]
    for j in range(1, harmonics + 1):
        cols += [np.cos(j * phase), np.sin(j * phase)]
    return np.column_stack(cols)


def cosinor_fit(
    z: np.ndarray, tau: float, period: float, harmonics: int = 1
) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares cosinor of the measured samples of ``z`` (``harmonics`` harmonics).

    Returns
    -------
    coef : (1 + 2 harmonics,) [M, a_1, b_1, a_2, b_2, ...]
    cov : ordinary least-squares covariance s^2 (X^T X)^-1 (via lstsq, no inverse)
    resid_var : float, residual variance s^2
    """
    coef, resid_var, X = _cosinor_coef(z, tau, period, harmonics)
    # (X^T X)^-1 from the R factor of X: solve, never invert explicitly
    r = np.linalg.qr(X, mode="r")
    rinv = np.linalg.solve(r, np.eye(X.shape[1]))
    cov = resid_var * (rinv @ rinv.T)
    return coef, cov, resid_var


def _cosinor_coef(z: np.ndarray, tau: float, period: float, harmonics: int) -> tuple[np.ndarray, float, np.ndarray]:
    """The coefficients and residual variance of :func:`cosinor_fit`, and its design matrix."""
    fit = _cosinor_residuals(z, tau, period, harmonics)
    return fit.coef, fit.resid_var, fit.X


class _CosinorResiduals(NamedTuple):
    coef: np.ndarray
    resid_var: float
    X: np.ndarray
    """The design at the measured samples ``k`` (read-only: shared between series of one length)."""
    k: np.ndarray
    """The indices of the measured samples."""
    resid: np.ndarray
    """z[k] - X coef."""


def _cosinor_residuals(z: np.ndarray, tau: float, period: float, harmonics: int) -> _CosinorResiduals:
    """The least-squares cosinor of the measured samples of z with its residuals."""
    k = np.flatnonzero(np.isfinite(z))
    if k.size == z.shape[0]:
        X = _complete_design(k.size, tau, period, harmonics)
    else:
        X = cosinor_design(k, tau, period, harmonics)
    coef, *_ = np.linalg.lstsq(X, z[k], rcond=None)
    dof = max(k.size - X.shape[1], 1)
    resid = z[k] - X @ coef
    return _CosinorResiduals(coef, float(np.sum(resid**2) / dof), X, k, resid)


@functools.lru_cache(maxsize=16)
def _complete_design(n: int, tau: float, period: float, harmonics: int) -> np.ndarray:
    """:func:`cosinor_design` at the samples 0..n-1 (a series without gaps), made once per length."""
    X = cosinor_design(np.arange(n), tau, period, harmonics)
    X.setflags(write=False)
    return X


#: Inflation of the cosinor's OLS covariance in the "auto" prior used for filtering and
#: for the AQF. The OLS covariance ignores the serial correlation of x3: for an AR(1) of
#: correlation time 1/lambda the variance of a mean over a span T is larger by about
#: 2 / (lambda tau) (40 at the paper's truth); 25 is of that order (docs/accuracy.md).
FILTER_INFLATION = 25.0
#: Inflation used for the likelihood (method "mle"): the prior is fitted on the same data
#: that the likelihood then scores, so a tight prior counts the data twice and biases
#: (lambda up, sigma down); the exact cure is the diffuse likelihood (inflation -> inf),
#: which in turn lengthens the tails. 100 is the compromise the Monte Carlo supports.
LIKELIHOOD_INFLATION = 100.0


def auto_prior(
    z: np.ndarray, *, tau: float, period: float, R: float, inflation: float = FILTER_INFLATION,
    harmonics: int = 1,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """x0bar and Pi0 (original coordinates) for the "auto" prior.

    Pi0 takes the cosinor's own uncertainty, inflated by ``inflation`` for the serial
    correlation that the OLS covariance ignores, with floors of (0.05 C)^2; Pi0[2, 2] is
    replaced by sigma^2 (the stationary variance of x3) in the model. With ``harmonics``
    K > 1 the state is that of :class:`aqf.models.drcm.Drcm`: [x1, x2, x3, x4] followed by
    the rotation pairs of harmonics 2..K, each mapped from its (a_j, b_j) as the first.
    """
    coef, cov, resid_var = cosinor_fit(z, tau, period, harmonics)
    span = np.sum(np.isfinite(z))

    def pair(j):  # harmonic j: x1 + x2 = a_j, x1 - x2 = b_j; its variance
        a, b = coef[2 * j - 1], coef[2 * j]
        # The deviation x3 is correlated over ~1/lambda minutes: inflate by a generous factor.
        var = max(inflation * 0.5 * (cov[2 * j - 1, 2 * j - 1] + cov[2 * j, 2 * j]) / 2.0, 0.05**2)
        return [(a + b) / 2.0, (a - b) / 2.0], [var, var]

    (m1, v1), M = pair(1), coef[0]
    var_m = max(inflation * cov[0, 0], 0.05**2, resid_var / max(span, 1))
    means, variances = m1 + [0.0, M], v1 + [1.0, var_m]
    for j in range(2, harmonics + 1):
        mj, vj = pair(j)
        means, variances = means + mj, variances + vj
    return np.array(means), np.diag(variances)


def moment_theta(
    z: np.ndarray, *, tau: float, period: float, R: float, max_lag: int = 12, harmonics: int = 1,
    coef: np.ndarray | None = None,
) -> np.ndarray:
    """A moment estimate of theta = [lambda, sigma] from the cosinor residuals.

    The residual e = z - cosinor is approximately x3 + v, an AR(1) of variance sigma^2
    and lag-one correlation d = exp(-lambda tau) plus white noise of variance R, so its
    autocovariance is c(k) = sigma^2 d^k for k >= 1. A least-squares line through
    log c(k) over the first lags with c(k) > 0 gives log sigma^2 (intercept) and log d
    (slope). Only a start for the search: no filter pass, no claim of efficiency.
    ``coef``: the :func:`cosinor_fit` coefficients of z when the caller has them.
    """
    if coef is None:
        fit = _cosinor_residuals(z, tau, period, harmonics)
        k, resid = fit.k, fit.resid
    else:
        k = np.flatnonzero(np.isfinite(z))
        resid = z[k] - cosinor_design(k, tau, period, harmonics) @ coef
    return _moment_from_residuals(resid, k, z.shape[0], tau=tau, R=R, max_lag=max_lag)


def _moment_from_residuals(
    resid: np.ndarray, k: np.ndarray, N: int, *, tau: float, R: float, max_lag: int = 12
) -> np.ndarray:
    """:func:`moment_theta` from the cosinor residuals ``resid`` at the measured samples k of N.

    Without gaps each mean is the sum over the count (what np.mean computes), and the line
    is np.polyfit's least squares of degree 1 (:func:`_line`).
    """
    e = np.full(N, np.nan)
    e[k] = resid
    complete = k.size == N  # then every residual and product is finite: no selection to make
    if complete:
        e = e - float(e.sum()) / N
        var0 = float((e * e).sum()) / N
    else:
        e = e - np.nanmean(e)
        var0 = float(np.nanmean(e * e))
    lags, acov = [], []
    for L in range(1, max_lag + 1):
        prod = e[L:] * e[:-L]
        if not complete:
            prod = prod[np.isfinite(prod)]
        if prod.size < 8:
            break
        c = float(prod.sum()) / prod.size
        if c <= 0:
            break
        lags.append(L)
        acov.append(c)
    sig2_floor = max(var0 - R, 0.1 * R, 1e-12)
    if len(lags) >= 2:
        slope, intercept = _line(np.array(lags, float), np.log(acov))
        d = _clip(float(np.exp(slope)), 1e-3, 1.0 - 1e-6)
        sig2 = float(np.exp(intercept))
    elif len(lags) == 1:
        d = _clip(acov[0] / sig2_floor, 1e-3, 1.0 - 1e-6)
        sig2 = sig2_floor
    else:
        d, sig2 = 0.5, sig2_floor
    lam = -np.log(d) / tau
    return np.array([lam, math.sqrt(max(sig2, 1e-12))])  # sqrt is correctly rounded in both


def _clip(x: float, lo: float, hi: float) -> float:
    """np.clip of one float: max(x, lo), then min(., hi), NaN passed through."""
    x = x if (x != x or x > lo) else lo
    return x if (x != x or x < hi) else hi


def _line(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(slope, intercept) of the least-squares line: ``np.polyfit(x, y, 1)``'s operations
    (its columns scaled to unit norm, lstsq with its rcond), without its argument checks."""
    lhs = np.column_stack([x, np.ones_like(x)])  # np.vander(x, 2)
    scale = np.sqrt((lhs * lhs).sum(axis=0))
    lhs /= scale
    c = np.linalg.lstsq(lhs, y, rcond=len(x) * np.finfo(float).eps)[0]
    return c / scale


def moment_noise(z: np.ndarray, *, tau: float, period: float) -> float:
    """A moment estimate of the measurement noise variance R from the cosinor residuals.

    The residual e = z - cosinor is approximately x3 + v with autocovariance
    c(0) = sigma^2 + R and c(k) = sigma^2 d^k for k >= 1, so R = c(0) minus the AR(1)
    part extrapolated to lag 0 (the intercept of :func:`moment_theta`), kept at least
    5 % of c(0). Only a start for the search (docs/accuracy.md, "The measurement noise R
    as a parameter").
    """
    fit = _cosinor_residuals(z, tau, period, 1)
    sig = _moment_from_residuals(fit.resid, fit.k, z.shape[0], tau=tau, R=0.0)[1]
    return float(max(fit.resid_var - sig * sig, 0.05 * fit.resid_var))


#: The rows of the search grid: lambda tau (correlation times from 55 h to 3 min at tau = 5 min).
GRID_LAMBDA_TAU = (1.5e-3, 1.5e-2, 1.5e-1, 1.5)
#: The columns of the search grid: sigma / s0, s0 the residual scale.
GRID_SIGMA_FACTORS = (1.0 / 3.0, 1.0, 3.0)
#: The grid cells (row, column) that :func:`grid_plan` evaluates first: lambda tau 1.5e-2 and
#: 0.15 with sigma s0 and 3 s0, the cells where the best candidate lies in the Table-1 Monte
#: Carlo (docs/accuracy.md, "The start search"); the descent from them reaches the others.
FIRST_CELLS = ((1, 1), (1, 2), (2, 1), (2, 2))


def search_candidates(z: np.ndarray, *, tau: float, period: float, R: float, harmonics: int = 1) -> np.ndarray:
    """Deterministic starting candidates for :func:`aqf.identify`'s search (rows of theta).

    Row 0 the moment estimate of :func:`moment_theta`, then a 4 x 3 log-grid row by row:
    lambda tau in :data:`GRID_LAMBDA_TAU`, sigma = s0 x :data:`GRID_SIGMA_FACTORS` with
    s0 = sqrt(max(var(e) - R, R)) the residual scale.
    """
    fit = _cosinor_residuals(z, tau, period, harmonics)
    theta_m = _moment_from_residuals(fit.resid, fit.k, z.shape[0], tau=tau, R=R)
    s0 = math.sqrt(max(fit.resid_var - R, R))
    rows = [theta_m.tolist()] + [[lt / tau, s0 * f] for lt in GRID_LAMBDA_TAU for f in GRID_SIGMA_FACTORS]
    return np.array(rows)


def grid_plan(candidates: np.ndarray) -> SearchPlan:
    """The search plan over candidates laid out as :func:`search_candidates` gives them.

    First the moment estimate (row 0) and the grid cells :data:`FIRST_CELLS`; a grid
    cell's neighbours are the (up to 8) cells adjacent to it, so the search descends on
    the grid from the best first cell until no adjacent cell is better (a local minimum
    of the grid), and the moment estimate, when it is the best, ends the search.
    Rows beyond the grid are evaluated first and have no neighbours.
    """
    first, neighbours = _grid_order(len(candidates))
    return SearchPlan(np.asarray(candidates, dtype=float), first, neighbours)


@functools.lru_cache(maxsize=8)
def _grid_order(n_candidates: int) -> tuple[tuple[int, ...], tuple[tuple[int, ...], ...]]:
    """``first`` and ``neighbours`` of :func:`grid_plan` for ``n_candidates`` candidates (made once)."""
    n_rows, n_cols = len(GRID_LAMBDA_TAU), len(GRID_SIGMA_FACTORS)

    def index(i: int, j: int) -> int:
        return 1 + n_cols * i + j

    grid = range(1, 1 + n_rows * n_cols)
    neighbours = [()] + [
        tuple(index(i + di, j + dj) for di in (-1, 0, 1) for dj in (-1, 0, 1)
              if (di, dj) != (0, 0) and 0 <= i + di < n_rows and 0 <= j + dj < n_cols)
        for i, j in (divmod(k - 1, n_cols) for k in grid)
    ]  # fmt: skip
    extra = tuple(range(1 + n_rows * n_cols, n_candidates))
    neighbours += [()] * len(extra)
    first = (0,) + tuple(index(i, j) for i, j in FIRST_CELLS) + extra
    return first, tuple(neighbours)


def search_plan(z: np.ndarray, *, tau: float, period: float, R: float, harmonics: int = 1) -> SearchPlan:
    """:func:`search_candidates` with the order of :func:`grid_plan`."""
    return grid_plan(search_candidates(z, tau=tau, period=period, R=R, harmonics=harmonics))
