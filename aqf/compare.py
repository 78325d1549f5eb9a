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

Steps of the daily mean
-----------------------
A :class:`WithSteps` candidate is a constant-mean model whose daily mean steps at local
midnights of the series (:mod:`aqf.steps`): the midnight of the largest likelihood ratio
(theta refitted by MLE there, delta by GLS), and up to ``max_steps`` - 1 further midnights
while each raises 2 log L by more than log N_obs (each step must lower the BIC). Its
log L is the same exact likelihood, of the series with the steps taken out, z - X
delta_hat, at the refitted theta (the prior of "likelihood" resolved on that series, as
for any candidate on its data), k = p + n_states + the number of steps (each step's size;
the midnight is chosen, not counted: its multiplicity is what the scan's own threshold
accounts for), and the whiteness is that of the same corrected series.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, tzinfo
from typing import Sequence

import numpy as np

from .errors import InputError
from .estimate import estimate
from .functional import loglikelihood, prepare
from .identify import FitResult, identify
from .lqg import ParametrisedModel
from .steps import Step, fitted_steps, scan_fits

__all__ = ["Candidate", "Comparison", "WithSteps", "compare"]


@dataclass(frozen=True)
class WithSteps:
    """A candidate of :func:`compare`: ``model`` (a constant daily mean) with steps of its daily
    mean at local midnights (module docstring); ``start`` and ``tz`` place the series on the
    local calendar as in :func:`aqf.scan_steps`."""

    model: ParametrisedModel
    start: datetime
    tz: str | tzinfo | None = None
    max_steps: int = 1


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
    steps: tuple[Step, ...] = ()
    """The steps of a :class:`WithSteps` candidate (empty for the others)."""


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
    models : the candidates, e.g. ``[aqf.Drcm(harmonics=K) for K in (1, 2, 3)]``, and
        :class:`WithSteps` ones (their theta always by MLE, ``identify_options`` unused).
    z : (N,) measurements, NaN where missing.
    method : the identification method of every other fit ("mle" by default, which
        maximises the same log L that the BIC scores; "aqf" is allowed).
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
        if isinstance(model, WithSteps):
            candidates.append(_with_steps(model, z))
        else:
            candidates.append(_scored(model, identify(model, z, method=method, **identify_options), z))
    bics = [c.bic if math.isfinite(c.bic) else math.inf for c in candidates]
    return Comparison(tuple(candidates), int(np.argmin(bics)))


def _scored(model: ParametrisedModel, fit: FitResult, z, steps: tuple[Step, ...] = ()) -> Candidate:
    """The candidate of ``fit`` on the series ``z`` (its steps taken out), with its log L, k and BIC."""
    problem = prepare(model, z, purpose="likelihood")
    n_states = sum(problem.structure.indices)  # the observability indices sum to n
    ll = loglikelihood(problem, fit.theta, gradient=False)
    k = len(fit.theta) + n_states + len(steps)
    bic = -2.0 * ll.value + k * math.log(max(ll.n_obs, 1))
    white = estimate(model, fit.theta, z).whiteness
    return Candidate(model, fit, float(ll.value), k, ll.n_obs, float(bic), float(white.p_value), steps)


def _with_steps(candidate: WithSteps, z) -> Candidate:
    """The step candidate's fit (module docstring, "Steps of the daily mean")."""
    fits = scan_fits(candidate.model, z, start=candidate.start, tz=candidate.tz)
    if not fits.first_days:
        raise InputError("a candidate with steps needs a local midnight with measured samples on both sides",
                         field="models")  # fmt: skip
    found = fitted_steps(fits, math.log(int(np.isfinite(fits.z).sum())), candidate.max_steps)
    return _scored(candidate.model, found.fit, found.corrected, found.steps)
