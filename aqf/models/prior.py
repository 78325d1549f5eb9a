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

import numpy as np

__all__ = ["cosinor_fit", "auto_prior", "moment_theta", "search_candidates"]


def cosinor_fit(z: np.ndarray, tau: float, period: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares cosinor of the measured samples of ``z``.

    Returns
    -------
    coef : (3,) [M, a, b]
    cov : (3, 3) ordinary least-squares covariance s^2 (X^T X)^-1 (via lstsq, no inverse)
    resid_var : float, residual variance s^2
    """
    k = np.flatnonzero(np.isfinite(z))
    phase = 2.0 * np.pi * tau * k / period
    X = np.column_stack([np.ones(k.size), np.cos(phase), np.sin(phase)])
    coef, *_ = np.linalg.lstsq(X, z[k], rcond=None)
    dof = max(k.size - 3, 1)
    resid_var = float(np.sum((z[k] - X @ coef) ** 2) / dof)
    # (X^T X)^-1 from the R factor of X: solve, never invert explicitly
    r = np.linalg.qr(X, mode="r")
    rinv = np.linalg.solve(r, np.eye(3))
    cov = resid_var * (rinv @ rinv.T)
    return coef, cov, resid_var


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
    z: np.ndarray, *, tau: float, period: float, R: float, inflation: float = FILTER_INFLATION
) -> tuple[np.ndarray, np.ndarray]:
    """x0bar and Pi0 (original coordinates) for the "auto" prior.

    Pi0 takes the cosinor's own uncertainty, inflated by ``inflation`` for the serial
    correlation that the OLS covariance ignores, with floors of (0.05 C)^2; Pi0[2, 2] is
    replaced by sigma^2 (the stationary variance of x3) in the model.
    """
    coef, cov, resid_var = cosinor_fit(z, tau, period)
    M, a, b = coef
    x0bar = np.array([(a + b) / 2.0, (a - b) / 2.0, 0.0, M])
    span = np.sum(np.isfinite(z))
    # The deviation x3 is correlated over ~1/lambda minutes: inflate by a generous factor.
    var_ab = max(inflation * 0.5 * (cov[1, 1] + cov[2, 2]) / 2.0, 0.05**2)
    var_m = max(inflation * cov[0, 0], 0.05**2, resid_var / max(span, 1))
    Pi0 = np.diag([var_ab, var_ab, 1.0, var_m])
    return x0bar, Pi0


def moment_theta(z: np.ndarray, *, tau: float, period: float, R: float, max_lag: int = 12) -> np.ndarray:
    """A moment estimate of theta = [lambda, sigma] from the cosinor residuals.

    The residual e = z - cosinor is approximately x3 + v, an AR(1) of variance sigma^2
    and lag-one correlation d = exp(-lambda tau) plus white noise of variance R, so its
    autocovariance is c(k) = sigma^2 d^k for k >= 1. A least-squares line through
    log c(k) over the first lags with c(k) > 0 gives log sigma^2 (intercept) and log d
    (slope). Only a start for the search: no filter pass, no claim of efficiency.
    """
    k = np.flatnonzero(np.isfinite(z))
    coef, _, _ = cosinor_fit(z, tau, period)
    phase = 2.0 * np.pi * tau * k / period
    e = np.full(z.shape[0], np.nan)
    e[k] = z[k] - (coef[0] + coef[1] * np.cos(phase) + coef[2] * np.sin(phase))
    e = e - np.nanmean(e)
    var0 = float(np.nanmean(e * e))
    lags, acov = [], []
    for L in range(1, max_lag + 1):
        prod = e[L:] * e[:-L]
        prod = prod[np.isfinite(prod)]
        if prod.size < 8:
            break
        c = float(prod.mean())
        if c <= 0:
            break
        lags.append(L)
        acov.append(c)
    sig2_floor = max(var0 - R, 0.1 * R, 1e-12)
    if len(lags) >= 2:
        slope, intercept = np.polyfit(np.array(lags, float), np.log(acov), 1)
        d = float(np.clip(np.exp(slope), 1e-3, 1.0 - 1e-6))
        sig2 = float(np.exp(intercept))
    elif len(lags) == 1:
        d = float(np.clip(acov[0] / sig2_floor, 1e-3, 1.0 - 1e-6))
        sig2 = sig2_floor
    else:
        d, sig2 = 0.5, sig2_floor
    lam = -np.log(d) / tau
    return np.array([lam, np.sqrt(max(sig2, 1e-12))])


def search_candidates(z: np.ndarray, *, tau: float, period: float, R: float) -> np.ndarray:
    """Deterministic starting candidates for :func:`aqf.identify`'s search (rows of theta).

    The moment estimate of :func:`moment_theta` and a 4 x 3 log-grid: lambda tau in
    {1.5e-3, 1.5e-2, 1.5e-1, 1.5} (correlation times from 55 h to 3 min at tau = 5 min),
    sigma = s0 x {1/3, 1, 3} with s0 = sqrt(max(var(e) - R, R)) the residual scale.
    """
    theta_m = moment_theta(z, tau=tau, period=period, R=R)
    coef, _, resid_var = cosinor_fit(z, tau, period)
    s0 = float(np.sqrt(max(resid_var - R, R)))
    lams = np.array([1.5e-3, 1.5e-2, 1.5e-1, 1.5]) / tau
    sigs = s0 * np.array([1.0 / 3.0, 1.0, 3.0])
    grid = np.array([[lam, sig] for lam in lams for sig in sigs])
    return np.vstack([theta_m[None, :], grid])
