"""Seeded simulation of an LQG model (docs/method.md section 0)."""

from __future__ import annotations

import numpy as np

from .errors import InputError
from .lqg import ParametrisedModel, check_theta

__all__ = ["simulate"]


def simulate(model: ParametrisedModel, theta, n: int, seed=None, *, x0=None, return_states: bool = False):
    """Simulate z[0..n-1] from the model at theta.

    Conventions (docs/method.md section 0): rng = numpy.random.default_rng(seed); w = standard
    normals (n, q), then v = standard normals (n, m), in that order; x[0] = x0 (eq. 5 for
    the 4dDRCM, which needs ``u_star``); z[t] = H x[t] + chol(R) v[t];
    x[t+1] = Phi x[t] + Gamma chol(Q) w[t].

    Parameters
    ----------
    model : a model family (e.g. :class:`aqf.Drcm4`); its prior is irrelevant here.
    theta : (p,) true parameters.
    n : number of samples.
    seed : seed for ``numpy.random.default_rng``.
    x0 : (n_state,) initial state; default ``model.true_initial_state()``.
    return_states : also return the states x (n, n_state).

    Returns
    -------
    z : (n,) for one output, else (n, m); and x (n, n_state) with ``return_states``.
    """
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"n must be a positive integer, got {n!r}", field="n")
    theta = check_theta(theta, len(model.param_names))
    model.check_domain(theta)
    if x0 is None:
        x0 = model.true_initial_state()
    x0 = np.asarray(x0, dtype=float)
    dim = x0.shape[0]
    S = model.with_initial_state(x0).system(theta)  # only the dynamics and x0 matter here
    rng = np.random.default_rng(seed)
    w = rng.standard_normal((n, S.q)) @ np.linalg.cholesky(S.Q).T
    v = rng.standard_normal((n, S.m)) @ np.linalg.cholesky(S.R).T
    x = np.empty((n, dim))
    x[0] = x0
    for t in range(n - 1):
        x[t + 1] = S.Phi @ x[t] + S.Gamma @ w[t]
    z = x @ S.H.T + v
    if S.m == 1:
        z = z[:, 0]
    return (z, x) if return_states else z
