"""Local optimizers of :func:`aqf.identify` in u = log(theta), on a memoised objective.

``obj`` is an :class:`aqf.objective.Objective`: it provides ``value(u)``,
``value_and_grad_u(u)``, ``curvature_u(u)`` (the scale-free model of the objective: the
Gauss-Newton matrix J^T J of the AQF's window residuals, the Fisher information of the
likelihood) and counts ``n_evaluations``.

:data:`LOCAL_OPTIMIZERS` maps each name of :data:`aqf.options.OPTIMIZERS` to a function
``run(obj, u0, lo, hi, *, budget, max_evaluations, tol) -> LocalOutcome`` (``budget``:
the passes left after the search; ``max_evaluations``: the fit's whole budget).

"least_squares"
    Bounded Gauss-Newton on the stacked window residuals with the Algorithm-2 Jacobian
    (eq. 21), the Newton-type case of eq. 19, with Levenberg-Marquardt damping
    (:func:`damped_newton` with the Gauss-Newton matrix). One full pass per trial point
    gives its residuals and Jacobian together, and the stop is decided from the pass at
    the current point (its Gauss-Newton decrement), so no pass is spent only to confirm
    convergence; for 2-3 parameters its own steps cost a few numpy calls where scipy's
    "trf" spent ~0.2 ms per iteration (docs/performance.md).
"scoring"
    Fisher scoring, the same :func:`damped_newton` with the expected information and the
    same secant term (the expected information is not the Hessian away from the truth:
    without it the steps zig-zag along the valley, 21 instead of 6 iterations on the
    benchmark day with R estimated).
"lbfgsb"
    L-BFGS-B on the value and gradient, the analogue of the paper's fmincon.
"gradient"
    The plain gradient method of eq. 19 (G = I) with Armijo backtracking.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numpy as np
from scipy.optimize import minimize

__all__ = [
    "DECREMENT_TOL", "LocalOutcome", "LOCAL_OPTIMIZERS", "gradient_descent", "damped_newton", "newton_decrement",
    "positive_definite",
]  # fmt: skip


class LocalOutcome(NamedTuple):
    """Where a local optimizer stopped and why."""

    u: np.ndarray
    """(p,) the last iterate in log(theta)."""
    n_iterations: int
    converged: bool
    """The optimizer met its own tolerance (not a budget stop)."""
    message: str

#: A stop counts as converged only if the scale-free model of the objective (Gauss-Newton
#: for the AQF, Fisher for the likelihood) predicts less than this decrease relative to
#: 1 + |objective|: a gradient test in theta units accepts theta0 = (1e-4, 1e-4), where the
#: gradient is O(sigma^2) ~ 1e-9 but the objective is far from its minimum.
DECREMENT_TOL = 1e-7


def gradient_descent(obj, u0, lo, hi, max_iter: int, gtol: float, ftol: float) -> LocalOutcome:
    """Eq. 19 with G = I in log coordinates; Armijo backtracking (sufficient decrease c = 1e-4)."""
    u = np.clip(u0, lo, hi)
    J, g = obj.value_and_grad_u(u)
    beta = 1.0
    for it in range(1, max_iter + 1):
        if np.linalg.norm(g) <= gtol:
            return LocalOutcome(u, it - 1, True, "gradient norm below tolerance")
        while True:
            u_new = np.clip(u - beta * g, lo, hi)
            step = u_new - u
            J_new = obj.value(u_new)
            if J_new <= J + 1e-4 * float(g @ step) or np.linalg.norm(step) < 1e-14:
                break
            beta *= 0.5
        if np.linalg.norm(step) < 1e-14:
            return LocalOutcome(u, it, True, "no descent step left (projected gradient is zero)")
        J_old = J
        u = u_new
        J, g = obj.value_and_grad_u(u)
        if abs(J_old - J) <= ftol * max(abs(J), 1e-300):
            return LocalOutcome(u, it, True, "relative decrease of J below tolerance")
        beta *= 2.0  # let the step grow again after a success
    return LocalOutcome(u, max_iter, False, f"stopped after {max_iter} iterations")


class _StructuredSecant:
    """The part of the AQF's Hessian that Gauss-Newton leaves out, sum f_i d2f_i, by secant updates.

    Gauss-Newton converges only linearly when the residuals do not vanish at the minimum
    (the AQF's do not: the windows compare noisy measurements with predictions), about a
    factor 5 per pass near it. The Dennis-Gay-Welsch update (NL2SOL, 1981) builds that
    term S from the steps: with s the step, y the change of the gradient and
    y# = (J_new - J_old)^T f_new, S is sized by min(1, |s^T y#| / |s^T S s|) and corrected
    so that (J^T J + S) s = y. The model J^T J + S is used only while it is positive
    definite, and forgotten when no step along it is acceptable; Gauss-Newton otherwise.

    For the likelihood (Fisher scoring, no residual vector) S stands for the Hessian
    minus the expected information I, and y# = y - I_new s is the change of the gradient
    that the expected information at the new point leaves out; the update is the same.
    """

    def __init__(self, obj, u: np.ndarray):
        self.S = np.zeros((u.size, u.size))
        self.jac = obj.jac_u(u) if obj.method == "aqf" else None

    def _y_sharp(self, obj, u_new: np.ndarray, step: np.ndarray, dg: np.ndarray) -> np.ndarray:
        """What S at the new point should map the step to."""
        if self.jac is None:  # the likelihood: the change of the gradient the Fisher matrix leaves out
            return dg - obj.curvature_u(u_new) @ step
        jac_new = obj.jac_u(u_new)
        y_sharp = (jac_new - self.jac).T @ obj.evaluate(u_new).f
        self.jac = jac_new
        return y_sharp

    def update(self, obj, u_new: np.ndarray, step: np.ndarray, dg: np.ndarray) -> None:
        y_sharp = self._y_sharp(obj, u_new, step, dg)
        ys = float(dg @ step)
        if not ys > 0:
            return
        sSs = float(step @ self.S @ step)
        if sSs != 0.0:
            self.S *= min(1.0, abs(float(step @ y_sharp)) / abs(sSs))
        r = y_sharp - self.S @ step
        rs, ys2 = float(r @ step), ys**2
        # S += (r dg^T + dg r^T) / ys - (r^T s) dg dg^T / ys^2, element by element as numpy does it
        rl, dl, S = r.tolist(), dg.tolist(), self.S.tolist()
        self.S = np.array([
            [S[i][j] + ((rl[i] * dl[j] + dl[i] * rl[j]) / ys - rs * (dl[i] * dl[j]) / ys2) for j in range(len(dl))]
            for i in range(len(dl))
        ])  # fmt: skip

    def reset(self) -> bool:
        """Forget S; whether there was one to forget."""
        had = bool(np.any(self.S))
        self.S[:] = 0.0
        return had

    def model(self, gauss_newton: np.ndarray) -> np.ndarray:
        A = gauss_newton + self.S
        return A if positive_definite(A) else gauss_newton


def positive_definite(A: np.ndarray) -> bool:
    """Whether the Cholesky factorisation of the symmetric A (its lower triangle) succeeds.

    Up to 3 x 3 the recurrence of LAPACK's dpotrf in floats (each pivot
    a_jj - sum l_jk^2 must be > 0), else ``np.linalg.cholesky``; a pivot at rounding
    level may be judged differently by the two, a question only for a matrix singular to
    working precision.
    """
    n = A.shape[0]
    if n > 3:
        try:
            np.linalg.cholesky(A)
        except np.linalg.LinAlgError:
            return False
        return True
    a = A.tolist()
    L = [[0.0] * n for _ in range(n)]
    for j in range(n):
        pivot = a[j][j] - sum(L[j][k] * L[j][k] for k in range(j))
        if not pivot > 0:  # NaN fails too
            return False
        L[j][j] = math.sqrt(pivot)
        for i in range(j + 1, n):
            L[i][j] = (a[i][j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
    return True


def damped_newton(obj, u0, lo, hi, max_evaluations: int, tol: float, secant: bool = False) -> LocalOutcome:
    """Newton-type steps on the scale-free model with Levenberg-Marquardt damping and bounds, in log(theta).

    The model of the objective is m(du) = J + g du + du^T I du / 2 with I =
    ``obj.curvature_u(u)``: the Gauss-Newton matrix (AQF, so this is bounded
    Gauss-Newton / Levenberg-Marquardt) or the expected information (MLE, Fisher
    scoring). A variable at a bound whose gradient, or whose component of the damped
    step, points outward is held fixed (active set); the damped step is cut to the trust radius and then shortened ALONG its
    direction to stay in the box (a componentwise clip could turn it into an ascent
    direction). Converged when the Newton decrement g I^-1 g / 2 of the free variables
    falls below tol * (1 + |J|), or when the last accepted step changed J by less than
    that and the decrement is below DECREMENT_TOL * (1 + |J|).

    The bookkeeping of the 2-3 components (the active set, the box, the trust radius) is
    done in Python floats, the same IEEE operations as numpy's elementwise ones; the
    solve, the norms and the model's prediction stay numpy's (BLAS: their bits depend on
    its kernels).
    """
    u = np.clip(np.asarray(u0, dtype=float), lo, hi)
    J, g = obj.value_and_grad_u(u)
    Iu = obj.curvature_u(u)
    sec = _StructuredSecant(obj, u) if secant else None
    box = _Box(lo, hi)
    radius, mu = 3.0, 0.0
    it = 0
    while obj.n_evaluations < max_evaluations:
        it += 1
        ul = u.tolist()
        free = box.free(ul, g.tolist())
        if not any(free):
            return LocalOutcome(u, it, True, "every parameter on a bound with the gradient pointing out")
        A0 = Iu if all(free) else Iu[np.ix_(free, free)]
        decrement = newton_decrement(A0, g[free], rcond=1e-13)
        if decrement <= tol * (1.0 + abs(J)):
            return LocalOutcome(u, it, True, "Newton decrement below tolerance")
        accepted = False
        for _ in range(40):
            A = A0 if mu == 0.0 else A0 + mu * np.diag(np.diag(A0) + 1e-300)
            step = _damped_step(A, g, free)
            blocked = box.blocked(ul, step)
            if any(blocked) and any(f and not b for f, b in zip(free, blocked)):
                # the step would leave the box at once: hold those
                free = [f and not b for f, b in zip(free, blocked)]
                A0 = Iu[np.ix_(free, free)]
                continue
            nrm = _norm(step)
            if nrm > radius:
                step = _scaled(step, radius / nrm)
            step = box.shortened(ul, step)  # along the direction, to stay inside the box
            u_new, step = box.stepped(ul, step)
            step_arr = np.array(step)
            pred = -(g @ step_arr + 0.5 * step_arr @ Iu @ step_arr)
            nrm = _norm(step_arr)
            if nrm < 1e-12:
                break
            if pred > 0:
                try:
                    J_new = obj.value(u_new)
                except (np.linalg.LinAlgError, ValueError):
                    J_new = np.inf
                rho = (J - J_new) / pred if np.isfinite(J_new) else -1.0
                if rho > 1e-4:
                    accepted = True
                    break
            radius = 0.25 * max(nrm, 1e-12)
            mu = max(4.0 * mu, 1e-3)
            if obj.n_evaluations >= max_evaluations:
                return LocalOutcome(u, it, False, f"stopped after {max_evaluations} evaluations")
        if not accepted and sec is not None and sec.reset():
            Iu, radius, mu = obj.curvature_u(u), 3.0, 0.0  # the secant model failed here: Gauss-Newton again
            continue
        if not accepted:
            ok = decrement <= DECREMENT_TOL * (1.0 + abs(J))
            return LocalOutcome(u, it, ok, "no acceptable step left" + ("" if ok else " (not stationary)"))
        u, J_old, g_old = u_new, J, g
        J, g = obj.value_and_grad_u(u)
        Iu = obj.curvature_u(u)
        if sec is not None:
            sec.update(obj, u, step_arr, g - g_old)
            Iu = sec.model(Iu)
        if rho > 0.75:
            radius = max(radius, 2.0 * nrm)
            mu *= 0.3
            if mu < 1e-8:
                mu = 0.0
        if abs(J_old - J) <= tol * (1.0 + abs(J)) and pred <= 10 * tol * (1.0 + abs(J)):
            return LocalOutcome(u, it, True, "predicted and actual decrease below tolerance")
    return LocalOutcome(u, it, False, f"stopped after {max_evaluations} evaluations")


def _damped_step(A: np.ndarray, g: np.ndarray, free: list[bool]) -> list[float]:
    """-A^-1 g over the free variables (0 elsewhere), or -g there when A is singular or
    the solve is not finite (as a list of floats)."""
    try:
        x = [-v for v in solve(A, g if all(free) else g[free])]
    except np.linalg.LinAlgError:
        x = None
    if x is None or not all(math.isfinite(v) for v in x):
        x = (-g[free]).tolist()
    it = iter(x)
    return [next(it) if f else 0.0 for f in free]


def solve(A: np.ndarray, b: np.ndarray) -> list[float]:
    """``np.linalg.solve(A, b)`` as a list, for 2 x 2 by :func:`_solve2` (the same bits).

    Raises LinAlgError where ``np.linalg.solve`` does (a zero pivot).
    """
    if A.shape == (2, 2):
        x = _solve2(A.tolist(), b.tolist())
        if x is not None:
            return x
    return np.linalg.solve(A, b).tolist()


#: Veltkamp's splitting constant 2^27 + 1: x * it splits a float64 into two 26-bit halves.
_SPLIT = 134217729.0
#: Products in this range of magnitudes have an exact error term by Dekker's method.
_EXACT_PRODUCT = (1e-250, 1e250)


def _fma(a: float, b: float, c: float) -> float:
    """a * b + c rounded once, as the fused multiply-add of the CPU (math.fma from Python
    3.13 on): Dekker's exact product p + e = a b, then the correctly rounded sum of p, e, c."""
    p = a * b
    t = _SPLIT * a
    a_hi = t - (t - a)
    a_lo = a - a_hi
    t = _SPLIT * b
    b_hi = t - (t - b)
    b_lo = b - b_hi
    e = ((a_hi * b_hi - p) + a_hi * b_lo + a_lo * b_hi) + a_lo * b_lo
    return math.fsum((p, e, c))


def _solve2(a: list[list[float]], b: list[float]) -> list[float] | None:
    """LAPACK's dgesv of a 2 x 2 system (OpenBLAS's: LU with partial pivoting, the multiplier
    by the pivot's reciprocal, the updates of the right-hand side fused), in floats; None
    where the emulation is not exact (non-finite entries, products outside
    :data:`_EXACT_PRODUCT`), so that numpy solves it. tests/test_optimizers.py holds it to
    ``np.linalg.solve`` bit for bit.
    """
    (a00, a01), (a10, a11) = a
    b0, b1 = b
    if abs(a10) > abs(a00):  # the pivot: the first of the largest magnitudes
        a00, a01, a10, a11, b0, b1 = a10, a11, a00, a01, b1, b0
    if a00 == 0.0 or not all(math.isfinite(v) for v in (a00, a01, a10, a11, b0, b1)):
        return None
    l = a10 * (1.0 / a00)
    u11 = a11 - l * a01
    if u11 == 0.0 or not all(_EXACT_PRODUCT[0] < abs(v) < _EXACT_PRODUCT[1] for v in (l * b0, a01 * b0 / u11)):
        return None
    x1 = _fma(-l, b0, b1) / u11
    if not _EXACT_PRODUCT[0] < abs(a01 * x1) < _EXACT_PRODUCT[1]:
        return None
    return [_fma(-a01, x1, b0) / a00, x1]


def _norm(step) -> float:
    """np.linalg.norm of a vector, the same dot product and square root without its dispatch."""
    step = np.asarray(step, dtype=float)
    return math.sqrt(float(step.dot(step)))


def _scaled(step: list[float], factor: float) -> list[float]:
    return [s * factor for s in step]


class _Box:
    """The bounds lo <= u <= hi of :func:`damped_newton` for lists of floats.

    Each method is the elementwise numpy expression it replaces, operation for operation
    (``np.clip`` is ``min(max(x, lo), hi)`` with NaN passed through).
    """

    def __init__(self, lo: np.ndarray, hi: np.ndarray):
        self.lo, self.hi = lo.tolist(), hi.tolist()
        self.near_lo = (lo + 1e-12).tolist()
        self.near_hi = (hi - 1e-12).tolist()

    def free(self, u: list[float], g: list[float]) -> list[bool]:
        """Not at a bound with the gradient pointing out of the box."""
        return [not ((x <= a and d > 0) or (x >= b and d < 0)) for x, d, a, b in zip(u, g, self.near_lo, self.near_hi)]

    def blocked(self, u: list[float], step: list[float]) -> list[bool]:
        """At a bound with the step pointing out of the box."""
        return [(x <= a and s < 0) or (x >= b and s > 0) for x, s, a, b in zip(u, step, self.near_lo, self.near_hi)]

    def shortened(self, u: list[float], step: list[float]) -> list[float]:
        """``step`` times the largest alpha <= 1 that keeps u + alpha step inside the box (0 at least)."""
        room = [(b - x) / s if s > 0 else ((a - x) / s if s < 0 else math.inf)
                for x, s, a, b in zip(u, step, self.lo, self.hi)]  # fmt: skip
        least = room[0]
        for r in room[1:]:  # np.min: the first NaN, else the smallest
            if least != least:
                break
            if r != r or r < least:
                least = r
        alpha = 1.0 if not least < 1.0 else least
        if alpha < 1.0:
            return _scaled(step, max(alpha, 0.0))
        return step

    def stepped(self, u: list[float], step: list[float]) -> tuple[np.ndarray, list[float]]:
        """u + step clipped to the box (an array) and the step actually taken."""
        new = [_clip(x + s, a, b) for x, s, a, b in zip(u, step, self.lo, self.hi)]
        return np.array(new), [y - x for y, x in zip(new, u)]


def _clip(x: float, lo: float, hi: float) -> float:
    """np.clip of one float: max(x, lo) then min(., hi), a NaN passed through."""
    x = x if (x != x or x > lo) else lo
    return x if (x != x or x < hi) else hi


#: The closed form of the Newton decrement is used while det(A) is at least this fraction of
#: the product of A's diagonal (the determinant of A's correlation matrix: cond <~ 1e5, where
#: the cofactor sums lose at most ~1e-11 relative); below it the SVD of np.linalg.lstsq.
_CLOSED_FORM_MIN_DET_RATIO = 1e-4


def newton_decrement(A: np.ndarray, g: np.ndarray, rcond: float) -> float:
    """g^T A^+ g / 2 for a symmetric positive semi-definite A; inf when the SVD fails.

    For up to 3 well-conditioned variables by the cofactors (Cramer's rule) in floats,
    else ``np.linalg.lstsq`` with ``rcond``. The decrement is only compared with
    tolerances (never part of a step), and the two agree to ~1e-11 relative where the
    closed form is used.
    """
    a, gl = A.tolist(), g.tolist()
    p = len(gl)
    if p == 1 and a[0][0] > 0:
        return 0.5 * gl[0] * (gl[0] / a[0][0])
    if p == 2:
        (a00, a01), (a10, a11) = a
        det = a00 * a11 - a01 * a10
        if a00 > 0 and a11 > 0 and det > _CLOSED_FORM_MIN_DET_RATIO * a00 * a11:
            g0, g1 = gl
            return 0.5 * (g0 * (a11 * g0 - a01 * g1) + g1 * (a00 * g1 - a10 * g0)) / det
    if p == 3:
        adjugate, det = _adjugate3(a)
        if all(a[i][i] > 0 for i in range(3)) and det > _CLOSED_FORM_MIN_DET_RATIO * a[0][0] * a[1][1] * a[2][2]:
            return 0.5 * sum(gl[i] * sum(adjugate[i][j] * gl[j] for j in range(3)) for i in range(3)) / det
    try:
        return 0.5 * float(g @ np.linalg.lstsq(A, g, rcond=rcond)[0])
    except np.linalg.LinAlgError:
        return np.inf


def _adjugate3(a: list[list[float]]) -> tuple[list[list[float]], float]:
    """The adjugate and the determinant of a 3 x 3 matrix (lists of floats)."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    c00, c01, c02 = a11 * a22 - a12 * a21, a12 * a20 - a10 * a22, a10 * a21 - a11 * a20
    adj = [
        [c00, a02 * a21 - a01 * a22, a01 * a12 - a02 * a11],
        [c01, a00 * a22 - a02 * a20, a02 * a10 - a00 * a12],
        [c02, a01 * a20 - a00 * a21, a00 * a11 - a01 * a10],
    ]
    return adj, a00 * c00 + a01 * c01 + a02 * c02


def _gauss_newton(obj, u0, lo, hi, *, budget: int, max_evaluations: int, tol: float) -> LocalOutcome:
    return damped_newton(obj, u0, lo, hi, max_evaluations, tol, secant=True)  # counts the search passes itself


def _scoring(obj, u0, lo, hi, *, budget: int, max_evaluations: int, tol: float) -> LocalOutcome:
    return damped_newton(obj, u0, lo, hi, max_evaluations, tol, secant=True)


def _lbfgsb(obj, u0, lo, hi, *, budget: int, max_evaluations: int, tol: float) -> LocalOutcome:
    out = minimize(
        obj.value_and_grad_u, u0, jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)),
        options={"maxfun": budget, "ftol": tol, "gtol": 1e-8, "maxls": 40},
    )  # fmt: skip
    return LocalOutcome(out.x, int(out.nit), bool(out.success), str(out.message))


def _gradient(obj, u0, lo, hi, *, budget: int, max_evaluations: int, tol: float) -> LocalOutcome:
    return gradient_descent(obj, u0, lo, hi, budget, gtol=1e-8, ftol=tol)


#: name -> run(obj, u0, lo, hi, *, budget, max_evaluations, tol) -> LocalOutcome
LOCAL_OPTIMIZERS: dict[str, Callable[..., LocalOutcome]] = {
    "least_squares": _gauss_newton,
    "scoring": _scoring,
    "lbfgsb": _lbfgsb,
    "gradient": _gradient,
}
