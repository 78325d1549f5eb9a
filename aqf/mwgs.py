"""Modified weighted Gram-Schmidt (MWGS) orthogonalisation and its derivative.

This is the array step of the orthogonalized UD filter (Algorithm 1, eq. 12) and of its
adaptive version (Algorithm 2). The *rows* of the pre-array A^T (k x r) are made
D_w-orthogonal, from the last row to the first (Bierman 1977, Thornton's MWGS):

    A^T = A_dag B^T,   B^T D_w B = D_dag (diagonal),   A_dag unit upper triangular,

so that A^T D_w A = A_dag D_dag A_dag^T.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.linalg import solve_triangular

__all__ = ["MWGSResult", "MWGSDerivative", "mwgs", "mwgs_derivative"]


class MWGSResult(NamedTuple):
    A_dag: np.ndarray
    """(k, k) unit upper triangular."""
    d_dag: np.ndarray
    """(k,) diagonal of D_dag."""
    B: np.ndarray
    """(r, k) with B^T D_w B = diag(d_dag) and A^T = A_dag B^T."""


class MWGSDerivative(NamedTuple):
    dA_dag: np.ndarray
    """(p, k, k) strictly upper triangular derivatives of A_dag."""
    dd_dag: np.ndarray
    """(p, k) derivatives of d_dag."""


def mwgs(pre: np.ndarray, w: np.ndarray) -> MWGSResult:
    """MWGS of the rows of ``pre`` = A^T with weights ``w`` (eq. 12, Algorithm 1 step 2b).

    Parameters
    ----------
    pre : (k, r) array
        The pre-array A^T.
    w : (r,) array
        Diagonal of the weight matrix D_w (non-negative).

    Returns
    -------
    MWGSResult
    """
    k = pre.shape[0]
    a = np.array(pre, dtype=float).T  # columns a_j of A, (r, k), overwritten by b_j
    A_dag = np.eye(k)
    d_dag = np.zeros(k)
    for j in range(k - 1, -1, -1):
        wb = w * a[:, j]
        dj = float(a[:, j] @ wb)  # D_dag[j] = b_j^T D_w b_j
        d_dag[j] = dj
        if j == 0:
            break
        if dj > 0.0:
            coef = (a[:, :j].T @ wb) / dj  # A_dag[i, j] = a_i^T D_w b_j / D_dag[j]
            A_dag[:j, j] = coef
            a[:, :j] -= np.outer(a[:, j], coef)  # modified GS: deflate the remaining rows now
    return MWGSResult(A_dag, d_dag, a)


def mwgs_derivative(
    res: MWGSResult, dpre: np.ndarray, w: np.ndarray, dw: np.ndarray
) -> MWGSDerivative:
    """Derivative of the MWGS factors (Algorithm 2, steps 11-14; docs/method.md section 5.2).

    X = B^T D_w dA A_dag^{-T} = L0 + D0 + U0 (strictly lower, diagonal, strictly upper),
    Y = B^T dD_w B = U2^T + D2 + U2, then

        dA_dag = A_dag (L0^T + U0 + U2) D_dag^{-1},   dD_dag = 2 D0 + D2.

    The first column of (L0^T + U0 + U2) is zero, so D_dag[0] is never divided by.

    Parameters
    ----------
    res : MWGSResult of the pre-array.
    dpre : (p, k, r) derivatives of the pre-array A^T.
    w, dw : (r,) and (p, r): the weights and their derivatives.
    """
    A_dag, d_dag, B = res
    p, k, _ = dpre.shape
    dA = np.zeros((p, k, k))
    dd = np.zeros((p, k))
    WB = w[:, None] * B
    for i in range(p):
        # X^T = A_dag^{-1} dA^T D_w B, a triangular solve instead of an inverse
        Xt = solve_triangular(A_dag, dpre[i] @ WB, lower=False, unit_diagonal=True)
        X = Xt.T
        Y = B.T @ (dw[i][:, None] * B)
        M = np.triu(X.T, 1) + np.triu(X, 1) + np.triu(Y, 1)  # L0^T + U0 + U2
        M[:, 1:] /= d_dag[None, 1:]
        dA[i] = A_dag @ M
        dd[i] = 2.0 * np.diag(X) + np.diag(Y)
    return MWGSDerivative(dA, dd)
