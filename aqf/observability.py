"""Observability indices and the standard observable transformation W (eq. 6-8).

For an LQG system with m >= 1 outputs the partial observability indices p_j select the
rows h_j Phi^k (k < p_j) of the transformation W* (eq. 7); x* = W* x gives the standard
observable model (eq. 8-11). The AQF (eq. 14-18) compares stacked measurements with
W* g[t]; ``aqf.functional`` evaluates that product in the original coordinates, which
docs/method.md section 3.4 shows to be exact and far better conditioned than running the filter on
the transformed matrices.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import _kernels
from .backend import uses_reference
from .errors import UnobservableError
from .lqg import LqgSystem

__all__ = [
    "ObservabilityStructure",
    "observability_indices",
    "observability_structure",
    "observability_matrix",
    "observability_matrix_derivative",
    "check_observable",
    "staircase_reference",
    "StandardObservableForm",
    "standard_observable_form",
]

#: Relative singular-value threshold below which W counts as singular. cond(W) reaches
#: ~1e8 for the 4dDRCM at lambda = 1e-4 (docs/method.md section 3.4), which is still observable.
_RANK_RTOL = 1e-13


class ObservabilityStructure(NamedTuple):
    """Which rows h_j Phi^k make up W* (eq. 7), in order."""

    indices: tuple[int, ...]
    """Partial observability indices p_1..p_m (sum = n)."""
    rows: tuple[tuple[int, int], ...]
    """(j, k) for each row of W*: output j, power k."""

    @property
    def s(self) -> int:
        """Maximal observability index: the AQF window length."""
        return max(self.indices)


def _rank(M: np.ndarray) -> int:
    if M.size == 0:
        return 0
    sv = np.linalg.svd(M, compute_uv=False)
    return int(np.sum(sv > _RANK_RTOL * sv[0])) if sv[0] > 0 else 0


def observability_indices(Phi: np.ndarray, H: np.ndarray) -> tuple[int, ...]:
    """Partial observability indices p_j (eq. 6).

    Rows are taken in the order h_1, h_1 Phi, h_1 Phi^2, ..., then h_2, ... and a chain
    stops at the first row that is linearly dependent on those chosen so far (Luenberger's
    selection; for m = 1, or chains that are independent of each other, this is eq. 6,
    and it guarantees a nonsingular W*).

    Raises
    ------
    UnobservableError
        Fewer than n independent rows exist (rank W < n).
    """
    n, m = Phi.shape[0], H.shape[0]
    chosen: list[np.ndarray] = []
    indices = []
    for j in range(m):
        row = H[j].astype(float)
        p_j = 0
        while p_j < n:
            trial = np.vstack(chosen + [row])
            if _rank(trial) <= len(chosen):
                break
            chosen.append(row)
            p_j += 1
            row = row @ Phi
        indices.append(p_j)
    if sum(indices) < n:
        raise UnobservableError(
            f"the system is not completely observable: rank W = {sum(indices)} < n = {n} "
            f"(partial indices {indices})",
            field="theta",
        )
    return tuple(indices)


def observability_structure(indices: tuple[int, ...]) -> ObservabilityStructure:
    """The (j, k) rows of W* for given partial indices."""
    rows = tuple((j, k) for j, p_j in enumerate(indices) for k in range(p_j))
    return ObservabilityStructure(tuple(indices), rows)


def observability_matrix(Phi: np.ndarray, H: np.ndarray, structure: ObservabilityStructure) -> np.ndarray:
    """W* = [h_1; h_1 Phi; ...; h_m Phi^(p_m - 1)] (eq. 7), shape (n, n)."""
    n = Phi.shape[0]
    W = np.empty((len(structure.rows), n))
    for r, (j, k) in enumerate(structure.rows):
        W[r] = H[j] if k == 0 else W[r - 1] @ Phi
    return W


def observability_matrix_derivative(
    Phi: np.ndarray, H: np.ndarray, dPhi: np.ndarray, dH: np.ndarray, structure: ObservabilityStructure
) -> np.ndarray:
    """dW*/dtheta_i, shape (p, n, n), by the product rule on h_j Phi^k.

    d(h Phi^k) = d(h Phi^(k-1)) Phi + (h Phi^(k-1)) dPhi, with d(h) = dh_j.
    """
    W = observability_matrix(Phi, H, structure)
    p, n = dPhi.shape[0], Phi.shape[0]
    dW = np.empty((p, len(structure.rows), n))
    for r, (j, k) in enumerate(structure.rows):
        if k == 0:
            dW[:, r] = dH[:, j]
        else:
            dW[:, r] = dW[:, r - 1] @ Phi + W[r - 1] @ dPhi
    return dW


def check_nonsingular(W: np.ndarray) -> None:
    """Raise UnobservableError when W is numerically singular (det W = 0)."""
    sv = np.linalg.svd(W, compute_uv=False)
    if not sv[0] > 0 or sv[-1] <= _RANK_RTOL * sv[0]:
        cond = np.inf if sv[-1] == 0 else sv[0] / sv[-1]
        raise UnobservableError(
            f"the observability matrix W is singular at this theta (cond(W) = {cond:.3g}); "
            "for the 4dDRCM this happens at lambda = 0 or when tau is a multiple of period/2",
            field="theta",
        )


def check_observable(Phi: np.ndarray, H: np.ndarray, structure: ObservabilityStructure) -> None:
    """Raise UnobservableError unless the rows of W* (eq. 7) are independent, tested without forming W*.

    The powers h Phi^k of W* are nearly parallel when the eigenvalues of Phi cluster (the
    K-harmonic model at small lambda: cond(W*) = 3.4e14 for K = 3, tau = 5 min, lambda =
    1e-4), so the singular values of W* cannot tell such a system from an unobservable
    one. The orthogonal staircase (:func:`staircase_reference`, compiled as
    :func:`aqf._kernels.staircase`, the one :mod:`aqf.backend` chooses) spans the same rows with an orthonormal basis, and a
    row counts as dependent when its part orthogonal to the rows before it, relative to
    its length, is not above 1e-13. Only a caller that inverts W* (the standard
    observable form) needs W* itself to be well conditioned.
    """
    if uses_reference():
        r, part = staircase_reference(Phi, H, structure)
    else:
        r, part = _kernels.staircase(Phi, H, structure.rows, _RANK_RTOL)
    if r >= 0:
        j, k = structure.rows[r]
        raise UnobservableError(
            f"the system is not observable at this theta: row {k} of output {j} of W is dependent on the "
            f"rows before it (relative part {part:.3g}); for the 4dDRCM this "
            "happens at lambda = 0 or when tau is a multiple of period/2",
            field="theta",
        )


def staircase_reference(Phi: np.ndarray, H: np.ndarray, structure: ObservabilityStructure) -> tuple[int, float]:
    """The orthogonal staircase in numpy: (the first dependent row of W* or -1, its relative part).

    Arnoldi on Phi^T from the rows h_j, with reorthogonalisation (Paige 1981,
    docs/method.md section 15.1): each new row is Phi^T applied to the last basis vector
    of its chain, and its part orthogonal to the basis so far, relative to its length,
    is the step's subdiagonal. It is of the order of the eigenvalue gaps (lambda tau for
    x3 and x4: 5e-4 at lambda = 1e-4) for an observable system and at rounding level
    (1e-31 at lambda = 0) for an unobservable one. The readable form of the compiled
    kernel (``tests/test_observability.py`` holds them equal).
    """
    n = Phi.shape[0]
    basis = np.zeros((n, 0))
    last: dict[int, np.ndarray] = {}
    for r, (j, k) in enumerate(structure.rows):
        v = H[j].astype(float) if k == 0 else Phi.T @ last[j]
        length = float(np.linalg.norm(v))
        for _ in range(2):  # classical Gram-Schmidt twice: orthogonal to rounding
            v = v - basis @ (basis.T @ v)
        part = float(np.linalg.norm(v))
        if not part > _RANK_RTOL * length:
            return r, (part / length if length > 0 else 0.0)
        last[j] = v / part
        basis = np.column_stack([basis, last[j]])
    return -1, 0.0


class StandardObservableForm(NamedTuple):
    """x* = W x: Phi* = W Phi W^-1, Gamma* = W Gamma, H* = H W^-1 (eq. 8) and derivatives."""

    W: np.ndarray
    Phi: np.ndarray
    Gamma: np.ndarray
    H: np.ndarray
    dW: np.ndarray
    dPhi: np.ndarray
    dGamma: np.ndarray
    dH: np.ndarray
    structure: ObservabilityStructure


def standard_observable_form(
    system: LqgSystem, indices: tuple[int, ...] | None = None
) -> StandardObservableForm:
    """The standard observable model of eq. 8-11 with its theta-derivatives.

    All products with W^-1 are linear solves (``X W^-1`` solves ``W^T Y^T = X^T``).
    Derivatives: d(W Phi W^-1) = (dW Phi + W dPhi - Phi* dW) W^-1 and
    d(H W^-1) = (dH - H* dW) W^-1.

    Raises
    ------
    UnobservableError
        rank W < n or W numerically singular.
    """
    if indices is None:
        indices = observability_indices(system.Phi, system.H)
    structure = observability_structure(indices)
    W = observability_matrix(system.Phi, system.H, structure)
    check_nonsingular(W)
    dW = observability_matrix_derivative(system.Phi, system.H, system.dPhi, system.dH, structure)

    def right_solve(X: np.ndarray) -> np.ndarray:  # X W^-1
        return np.linalg.solve(W.T, X.T).T

    Phi_s = right_solve(W @ system.Phi)
    H_s = right_solve(system.H)
    Gamma_s = W @ system.Gamma
    dPhi_s = np.stack([right_solve(dW[i] @ system.Phi + W @ system.dPhi[i] - Phi_s @ dW[i]) for i in range(system.p)])
    dH_s = np.stack([right_solve(system.dH[i] - H_s @ dW[i]) for i in range(system.p)])
    dGamma_s = dW @ system.Gamma + W @ system.dGamma
    return StandardObservableForm(W, Phi_s, Gamma_s, H_s, dW, dPhi_s, dGamma_s, dH_s, structure)
