"""UD (modified Cholesky) factorisation P = U D U^T and its derivative (docs/method.md section 4.1).

U is unit upper triangular and D = diag(d) is positive. These are the factors that the
orthogonalized UD filter (Algorithm 1) carries in place of the covariance P.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.linalg import solve_triangular

from .errors import InputError, NotPositiveDefiniteError

__all__ = ["UDFactors", "is_symmetric", "ud_factor", "ud_factor_derivative", "ud_rebuild"]


class UDFactors(NamedTuple):
    """P = U diag(d) U^T."""

    U: np.ndarray
    """(n, n) unit upper triangular."""
    d: np.ndarray
    """(n,) diagonal of D, positive (zero only where ``allow_singular``)."""


def is_symmetric(P: np.ndarray) -> bool:
    """``np.allclose(P, P.T)`` for a finite square P, exact equality tried first (the common case, cheaper)."""
    return bool(np.array_equal(P, P.T) or np.allclose(P, P.T))


def ud_factor(P: np.ndarray, *, name: str = "P", allow_singular: bool = False) -> UDFactors:
    """Factor a symmetric positive (semi)definite matrix as P = U D U^T (Bierman 1977).

    Parameters
    ----------
    P : (n, n) array_like
        Symmetric matrix.
    name : str
        Name of the input, used in error messages.
    allow_singular : bool
        Accept a positive semidefinite P (a zero pivot gives d_j = 0 and a zero column of
        U above the diagonal), as a process-noise covariance Q may be.

    Returns
    -------
    UDFactors
        ``U`` (n, n) unit upper triangular and ``d`` (n,).

    Raises
    ------
    NotPositiveDefiniteError
        A pivot d_j is not positive (or negative, with ``allow_singular``).

    Notes
    -----
    For j = n-1, ..., 0:  d_j = P_jj - sum_{k>j} d_k U_jk^2 and, for i < j,
    U_ij = (P_ij - sum_{k>j} d_k U_ik U_jk) / d_j. A diagonal P (every off-diagonal entry
    +0.0: the priors, Q and R of the 4dDRCM) gives the recursion's values without running it.
    """
    P = np.asarray(P, dtype=float)
    if P.ndim != 2 or P.shape[0] != P.shape[1]:
        raise InputError(f"{name} must be a square matrix, got shape {P.shape}", field=name)
    if not np.all(np.isfinite(P)):
        raise InputError(f"{name} has non-finite entries", field=name)
    n = P.shape[0]
    scale = max(float(np.max(np.abs(np.diag(P)))), np.finfo(float).tiny) if n else 1.0
    off_diagonal = P - np.diag(np.diag(P))
    if n and not (np.any(off_diagonal) or np.any(np.signbit(off_diagonal))):  # every one +0.0
        return _diagonal_factors(P, scale, name=name, allow_singular=allow_singular)
    return _recursion_factors(P, scale, name=name, allow_singular=allow_singular)


def _recursion_factors(P: np.ndarray, scale: float, *, name: str, allow_singular: bool) -> UDFactors:
    """The recursion of :func:`ud_factor` (its Notes), column by column from the last."""
    n = P.shape[0]
    U = np.eye(n)
    d = np.zeros(n)
    for j in range(n - 1, -1, -1):
        dj = P[j, j] - np.sum(d[j + 1 :] * U[j, j + 1 :] ** 2)
        if dj > 0.0 and not (allow_singular and dj <= 1e-14 * scale):
            d[j] = dj
            for i in range(j):
                U[i, j] = (P[i, j] - np.sum(d[j + 1 :] * U[i, j + 1 :] * U[j, j + 1 :])) / dj
        elif allow_singular and dj >= -1e-12 * scale:
            d[j] = 0.0
        else:
            raise NotPositiveDefiniteError(
                f"{name} is not positive {'semi' if allow_singular else ''}definite "
                f"(UD pivot {j} is {dj:.3g})",
                field=name,
            )
    return UDFactors(U, d)


def _diagonal_factors(P: np.ndarray, scale: float, *, name: str, allow_singular: bool) -> UDFactors:
    """:func:`ud_factor` of a diagonal P (every off-diagonal entry +0.0), without the loop.

    The loop's own values: its sums are sums of +0.0, so d_j = P_jj - 0 = P_jj and
    U_ij = (0 - 0) / d_j = +0.0, U = I; the pivots are judged as there, the last failing
    one named first.
    """
    p = np.diag(P).copy()
    positive = (p > 0.0) & ~(allow_singular & (p <= 1e-14 * scale))
    singular = ~positive & (allow_singular & (p >= -1e-12 * scale))
    if not np.all(positive | singular):
        j = int(np.flatnonzero(~(positive | singular))[-1])  # the loop runs from the last pivot down
        raise NotPositiveDefiniteError(
            f"{name} is not positive {'semi' if allow_singular else ''}definite (UD pivot {j} is {p[j]:.3g})",
            field=name,
        )
    return UDFactors(np.eye(P.shape[0]), np.where(positive, p, 0.0))


def ud_factor_derivative(U: np.ndarray, d: np.ndarray, dP: np.ndarray) -> UDFactors:
    """Derivative of the UD factors of P in the direction dP (docs/method.md section 4.1).

    With N = U^{-1} dU (strictly upper triangular) the identity
    U^{-1} dP U^{-T} = N D + dD + (N D)^T gives dD as the diagonal and N D as the
    strictly upper part of S = U^{-1} dP U^{-T}.

    Parameters
    ----------
    U, d : the factors of P, (n, n) and (n,), d > 0.
    dP : (..., n, n) symmetric derivative(s) of P (a leading axis for several parameters).

    Returns
    -------
    UDFactors
        ``U`` holds dU (..., n, n), strictly upper triangular; ``d`` holds dd (..., n).
    """
    dP = np.asarray(dP, dtype=float)
    lead = dP.shape[:-2]
    n = U.shape[0]
    dU = np.zeros(lead + (n, n))
    dd = np.zeros(lead + (n,))
    for idx in np.ndindex(*lead):
        # S = U^{-1} dP U^{-T}, two triangular solves
        left = solve_triangular(U, dP[idx], lower=False, unit_diagonal=True)
        S = solve_triangular(U, left.T, lower=False, unit_diagonal=True).T
        dd[idx] = np.diag(S)
        ND = np.triu(S, 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            N = np.where(d[None, :] > 0, ND / d[None, :], 0.0)
        dU[idx] = U @ N
    return UDFactors(dU, dd)


def ud_rebuild(U: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Return U diag(d) U^T."""
    return (U * d) @ U.T
