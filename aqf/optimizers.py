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

from typing import Callable, NamedTuple

import numpy as np
from scipy.optimize import minimize

__all__ = ["DECREMENT_TOL", "LocalOutcome", "LOCAL_OPTIMIZERS", "gradient_descent", "damped_newton"]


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
        self.S += (np.outer(r, dg) + np.outer(dg, r)) / ys - float(r @ step) * np.outer(dg, dg) / ys**2

    def reset(self) -> bool:
        """Forget S; whether there was one to forget."""
        had = bool(np.any(self.S))
        self.S[:] = 0.0
        return had

    def model(self, gauss_newton: np.ndarray) -> np.ndarray:
        A = gauss_newton + self.S
        try:
            np.linalg.cholesky(A)
        except np.linalg.LinAlgError:
            return gauss_newton
        return A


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
    """
    u = np.clip(np.asarray(u0, dtype=float), lo, hi)
    J, g = obj.value_and_grad_u(u)
    Iu = obj.curvature_u(u)
    sec = _StructuredSecant(obj, u) if secant else None
    radius, mu = 3.0, 0.0
    it = 0
    while obj.n_evaluations < max_evaluations:
        it += 1
        free = ~(((u <= lo + 1e-12) & (g > 0)) | ((u >= hi - 1e-12) & (g < 0)))
        if not free.any():
            return LocalOutcome(u, it, True, "every parameter on a bound with the gradient pointing out")
        A0 = Iu if free.all() else Iu[np.ix_(free, free)]
        try:
            newton = np.linalg.lstsq(A0, g[free], rcond=1e-13)[0]
            decrement = 0.5 * float(g[free] @ newton)
        except np.linalg.LinAlgError:
            decrement = np.inf
        if decrement <= tol * (1.0 + abs(J)):
            return LocalOutcome(u, it, True, "Newton decrement below tolerance")
        accepted = False
        for _ in range(40):
            step = np.zeros_like(u)
            A = A0 if mu == 0.0 else A0 + mu * np.diag(np.diag(A0) + 1e-300)
            try:
                step[free] = -np.linalg.solve(A, g[free])
            except np.linalg.LinAlgError:
                step[free] = -g[free]
            if not np.all(np.isfinite(step)):
                step = np.zeros_like(u)
                step[free] = -g[free]
            blocked = ((u <= lo + 1e-12) & (step < 0)) | ((u >= hi - 1e-12) & (step > 0))
            if blocked.any() and (free & ~blocked).any():  # the step would leave the box at once: hold those
                free = free & ~blocked
                A0 = Iu[np.ix_(free, free)]
                continue
            nrm = np.linalg.norm(step)
            if nrm > radius:
                step *= radius / nrm
            # shorten along the direction to stay inside the box
            with np.errstate(divide="ignore", invalid="ignore"):
                room = np.where(step > 0, (hi - u) / step, np.where(step < 0, (lo - u) / step, np.inf))
            alpha = float(min(1.0, np.min(room)))
            if alpha < 1.0:
                step *= max(alpha, 0.0)
            u_new = np.clip(u + step, lo, hi)
            step = u_new - u
            pred = -(g @ step + 0.5 * step @ Iu @ step)
            if np.linalg.norm(step) < 1e-12:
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
            radius = 0.25 * max(np.linalg.norm(step), 1e-12)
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
            sec.update(obj, u, step, g - g_old)
            Iu = sec.model(Iu)
        if rho > 0.75:
            radius = max(radius, 2.0 * np.linalg.norm(step))
            mu *= 0.3
            if mu < 1e-8:
                mu = 0.0
        if abs(J_old - J) <= tol * (1.0 + abs(J)) and pred <= 10 * tol * (1.0 + abs(J)):
            return LocalOutcome(u, it, True, "predicted and actual decrease below tolerance")
    return LocalOutcome(u, it, False, f"stopped after {max_evaluations} evaluations")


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
