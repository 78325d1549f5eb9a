"""Asymptotic covariance of the estimates of :func:`aqf.identify`.

"mle": the inverse observed information (central differences of the Algorithm-2
gradient), with the expected (Fisher) information as fallback. "aqf": the M-estimator
sandwich with a Newey-West long-run variance of the per-window scores.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .functional import CONDITION_WEIGHT, AqfResiduals, InnovationCondition

if TYPE_CHECKING:  # the objective imports this module for fisher_information
    from .objective import Evaluation, Objective

__all__ = ["fisher_information", "estimate_covariance", "mle_covariance", "aqf_covariance", "solve_psd"]


def fisher_information(run) -> np.ndarray:
    """Expected information of the prediction-error likelihood from one adaptive-filter pass.

    Per measured component (whitened by U_B, so the sequential innovations are
    independent): r~ = D_B b ~ N(0, D_B), so
    I_ij = sum [dD_B,i dD_B,j / (2 D_B^2) + dr~_i dr~_j / D_B] with dr~ = dD_B b + D_B db
    (theta units, not normalised).
    """
    mask = np.isfinite(run.b)
    b, D_B = run.b[mask], run.d_B[mask]
    p = run.db.shape[0]
    dD_B = np.stack([run.dd_B[i][mask] for i in range(p)])
    db = np.stack([run.db[i][mask] for i in range(p)])
    dr = dD_B * b + D_B * db  # derivative of the whitened innovation r~ = D_B b
    return 0.5 * (dD_B / D_B) @ (dD_B / D_B).T + (dr / np.sqrt(D_B)) @ (dr / np.sqrt(D_B)).T


def estimate_covariance(objective: "Objective", evaluation: "Evaluation") -> np.ndarray:
    """Asymptotic covariance of theta_hat from the objective's last full pass.

    "mle": :func:`mle_covariance`; "aqf": :func:`aqf_covariance`.
    """
    if objective.method == "mle":
        return mle_covariance(objective, evaluation)
    return aqf_covariance(evaluation.residuals, evaluation.condition)


def mle_covariance(objective: "Objective", evaluation: "Evaluation") -> np.ndarray:
    """The inverse observed information at theta_hat.

    The Hessian of -log L by central differences (relative step 1e-4) of the analytic
    Algorithm-2 gradient (2p extra passes, counted by the objective); the inverse expected
    (Fisher) information if that Hessian is not positive definite. The observed information
    is the better calibrated of the two in the Monte Carlo of docs/accuracy.md (the
    expected one overstates SE(lambda) by ~25 %).
    """
    theta = evaluation.theta
    p = theta.size
    Hm = np.empty((p, p))
    try:
        for i in range(p):
            h = 1e-4 * theta[i]
            tp, tm = theta.copy(), theta.copy()
            tp[i] += h
            tm[i] -= h
            Hm[:, i] = -(objective.loglikelihood_gradient(tp) - objective.loglikelihood_gradient(tm)) / (2 * h)
        Hm = 0.5 * (Hm + Hm.T)
        if np.all(np.isfinite(Hm)) and np.all(np.linalg.eigvalsh(Hm) > 0):
            return solve_psd(Hm)
    except (np.linalg.LinAlgError, ValueError):
        pass
    return solve_psd(evaluation.info_theta * evaluation.n_obs)


def aqf_covariance(res: AqfResiduals, condition: InnovationCondition | None = None) -> np.ndarray:
    """The M-estimator sandwich A^-1 Omega A^-1 / T of the AQF.

    A = 1/T sum deps^T deps (Gauss-Newton) and Omega the Newey-West (Bartlett) long-run
    variance of the per-window scores eps^T deps, since windows overlap and the filter
    correlates them.

    With the innovation-variance condition c = log mean(r^2/B) among the residuals (R
    estimated, weight w), the estimating equation gains w^2 c dc, and c is the mean of
    the per-sample terms u_k = r_k^2 / (B_k m) - 1 to first order. So A gains
    w^2 dc dc^T and the score of window t gains w^2 dc u_t (sample t starts window t;
    the last s - 1 samples join the last window), and the same Newey-West Omega covers
    the correlation between the two parts.
    """
    complete = res.complete  # no component dropped: nothing to zero, every window a row
    eps = res.eps if complete else np.nan_to_num(res.eps)  # dropped components contribute nothing
    deps = res.deps if complete else np.nan_to_num(res.deps)
    scores = np.einsum("tr,ptr->tp", eps, deps)  # s_t = eps_t^T deps_t
    A_sum = np.einsum("ptr,qtr->pq", deps, deps)
    rows = np.isfinite(res.eps).any(axis=1)
    if condition is not None:
        w2 = CONDITION_WEIGHT**2
        u = np.nan_to_num(condition.terms)
        T_all = scores.shape[0]
        per_window = u[:T_all].copy()
        per_window[-1] += u[T_all:].sum()
        scores = scores + w2 * np.outer(per_window, condition.gradient)
        rows = rows | np.isfinite(condition.terms[:T_all])
        A_sum = A_sum + w2 * rows.sum() * np.outer(condition.gradient, condition.gradient)
    scores = scores[rows]
    T = scores.shape[0]
    A = A_sum / T
    sc = scores - scores.mean(axis=0)
    lags = int(np.ceil(1.5 * T ** (1.0 / 3.0)))
    omega = _newey_west(sc, lags)
    p = A.shape[0]
    try:
        _check_solvable(A)
        Ainv_omega = np.linalg.solve(A, omega)
        return np.linalg.solve(A, Ainv_omega.T) / T
    except np.linalg.LinAlgError:
        return np.full((p, p), np.nan)


def _newey_west(sc: np.ndarray, lags: int) -> np.ndarray:
    """Omega = Gamma_0 + sum_L (1 - L / (lags + 1)) (Gamma_L + Gamma_L^T), Gamma_L = sc[L:]^T sc[:-L] / T.

    The products by numpy (BLAS); the p x p sums element by element in floats, the same
    operations as numpy's elementwise ones.
    """
    T = sc.shape[0]
    omega = (sc.T @ sc / T).tolist()
    p = len(omega)
    for L in range(1, min(lags, T - 1) + 1):
        gam = (sc[L:].T @ sc[:-L]).tolist()
        w = 1.0 - L / (lags + 1.0)
        for i in range(p):
            row = omega[i]
            for j in range(p):
                row[j] += w * (gam[i][j] / T + gam[j][i] / T)
    return np.array(omega)


def solve_psd(A: np.ndarray, rhs: np.ndarray | None = None) -> np.ndarray:
    """A^-1 rhs (rhs = I by default), NaN where A is not finite or cond(A) > 1e14."""
    p = A.shape[0]
    rhs = np.eye(p) if rhs is None else rhs
    try:
        _check_solvable(A)
        return np.linalg.solve(A, rhs)
    except np.linalg.LinAlgError:
        return np.full((p, rhs.shape[1]), np.nan)


#: The largest condition number :func:`solve_psd` solves with.
_MAX_COND = 1e14


def _check_solvable(A: np.ndarray) -> None:
    """LinAlgError unless A is finite and cond(A) <= 1e14 (np.linalg.cond, its SVD skipped
    for a 2 x 2 A that :func:`_well_conditioned_2x2` shows far below that)."""
    if not np.all(np.isfinite(A)):
        raise np.linalg.LinAlgError
    if A.shape == (2, 2) and _well_conditioned_2x2(A.tolist()):
        return
    if np.linalg.cond(A) > _MAX_COND:
        raise np.linalg.LinAlgError


def _well_conditioned_2x2(a: list[list[float]]) -> bool:
    """Whether cond(A) < 1e13, a tenth of :data:`_MAX_COND`, provably from the closed form.

    The singular values of a 2 x 2 A satisfy s1 s2 = |det A| and s1^2 + s2^2 = |A|_F^2, so
    cond = s1 / s2 = s1^2 / |det| <= |A|_F^2 / |det|. Where |det| is at least 1e-8 of
    |a d| + |b c|, its rounding error is below 1e-7 relative, and a bound below 1e13 leaves
    cond far inside the threshold whatever the SVD rounds (for such matrices it is accurate
    to a few ulps); else the SVD decides.
    """
    (a00, a01), (a10, a11) = a
    det = a00 * a11 - a01 * a10
    size = abs(a00 * a11) + abs(a01 * a10)
    if not abs(det) >= 1e-8 * size or det == 0.0:
        return False
    frobenius2 = a00 * a00 + a01 * a01 + a10 * a10 + a11 * a11
    return frobenius2 / abs(det) < 0.1 * _MAX_COND
