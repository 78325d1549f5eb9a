"""Model choice: fit several candidate models to one series and choose by BIC.

Each candidate is identified (:func:`aqf.identify`, by default ``method="mle"``), its
exact Gaussian log-likelihood log L at theta_hat is the prediction-error likelihood of the
UD filter (:func:`aqf.loglikelihood`, the prior resolved for the purpose "likelihood"),
and

    BIC = -2 log L + k log N_obs,   k = p + n_states,

with p = len(theta) and n_states the dimension of the state: the initial state is part
of what the data determine (the "auto" prior takes its mean from a cosinor of the same
series, one coefficient per rotation state and the daily mean), so each state counts as a
parameter. The smallest BIC wins; every candidate's log L, BIC and the Ljung-Box p-value
of its standardized innovations (:func:`aqf.estimate`) are reported, so that a chosen
model whose innovations are not white is visible. docs/accuracy.md ("Model choice") has
the Monte Carlo behind k.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .errors import InputError
from .estimate import estimate
from .functional import loglikelihood, prepare
from .identify import FitResult, identify
from .lqg import ParametrisedModel

__all__ = ["Candidate", "Comparison", "compare"]


@dataclass(frozen=True)
class Candidate:
    """One fitted candidate of :func:`compare`."""

    model: ParametrisedModel
    fit: FitResult
    loglike: float
    """Exact log-likelihood at fit.theta."""
    n_parameters: int
    """k of the BIC: len(theta) + state dimension."""
    n_obs: int
    bic: float
    whiteness_p: float
    """Ljung-Box p-value of the standardized innovations at fit.theta."""


@dataclass(frozen=True)
class Comparison:
    """All candidates in the order given and the index of the chosen one (smallest BIC)."""

    candidates: tuple[Candidate, ...]
    best: int

    @property
    def chosen(self) -> Candidate:
        return self.candidates[self.best]


def compare(models: Sequence[ParametrisedModel], z, *, method: str = "mle", **identify_options) -> Comparison:
    """Fit each model to ``z`` and choose by BIC (module docstring).

    Parameters
    ----------
    models : the candidates, e.g. ``[aqf.Drcm(harmonics=K) for K in (1, 2, 3)]``.
    z : (N,) measurements, NaN where missing.
    method : the identification method of every fit ("mle" by default, which maximises
        the same log L that the BIC scores; "aqf" is allowed).
    identify_options : passed to :func:`aqf.identify`.

    Returns
    -------
    Comparison
    """
    models = list(models)
    if not models:
        raise InputError("compare needs at least one model", field="models")
    candidates = []
    for model in models:
        fit = identify(model, z, method=method, **identify_options)
        problem = prepare(model, z, purpose="likelihood")
        n_states = sum(problem.structure.indices)  # the observability indices sum to n
        ll = loglikelihood(problem, fit.theta, gradient=False)
        k = len(fit.theta) + n_states
        bic = -2.0 * ll.value + k * math.log(max(ll.n_obs, 1))
        white = estimate(model, fit.theta, z).whiteness
        candidates.append(Candidate(model, fit, float(ll.value), k, ll.n_obs, float(bic), float(white.p_value)))
    bics = [c.bic if math.isfinite(c.bic) else math.inf for c in candidates]
    return Comparison(tuple(candidates), int(np.argmin(bics)))
