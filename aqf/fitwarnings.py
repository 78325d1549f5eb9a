"""Warnings about a fit that a user must see: stable codes, a message, no side effects.

A fit can converge and still be untrustworthy: the model does not describe the data
(the innovations are not white), the AQF could not fix the scale, a parameter ends on a
bound, or the series is too short for some of what is reported. Each function here looks
at plain numbers and returns the warnings they imply; :func:`aqf.identify` collects them
in ``FitResult.warnings`` and the service copies them into the result document. A warning
does not make a fit fail (docs/method.md, section 10.2).

Codes (stable; the service and the CLI print them as they are):

``innovations_not_white``
    Ljung-Box test of the standardized innovations r / sqrt(B) at theta_hat rejects
    whiteness at the 1 % level (p < :data:`WHITENESS_P`): the model (often the noise
    variance R) does not fit the data, and theta_hat and its standard errors are suspect.
``sigma_not_identified``
    The AQF was flat in the scale parameter and the scale was fixed by the
    innovation-variance condition mean(r^2 / B) = 1 instead (the scale fallback).
``on_bound``
    A parameter ends on a bound of the search (or on the floor that the data's
    resolution sets for R); its standard error is not meaningful.
``not_converged``
    The optimizer stopped on its budget or away from a stationary point.
``shorter_than_one_period``
    The measured samples span less than one circadian period, so the amplitude and the
    acrophase of the 24 h wave are extrapolated from part of a cycle.
``few_observed``
    Fewer than :data:`FEW_OBSERVED` measured samples: see there.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

__all__ = [
    "FitWarning",
    "CODES",
    "WHITENESS_P",
    "FEW_OBSERVED",
    "whiteness_warning",
    "scale_warning",
    "bound_warning",
    "convergence_warning",
    "span_warning",
    "observed_warning",
    "collect",
]


class FitWarning(NamedTuple):
    """One warning: a stable machine-readable ``code`` and a sentence for a person."""

    code: str
    message: str

    def as_dict(self) -> dict:
        return {"code": self.code, "message": self.message}


CODES = (
    "innovations_not_white",
    "sigma_not_identified",
    "on_bound",
    "not_converged",
    "shorter_than_one_period",
    "few_observed",
)

#: Ljung-Box p-value under which the innovations count as not white (1 % level: a
#: correct model warns in 1 fit in 100, a wrong noise variance almost always, see
#: tests/test_fitwarnings.py).
WHITENESS_P = 0.01

#: Fewest measured samples without a ``few_observed`` warning. Two reasons for 100:
#: the Ljung-Box test of the innovations uses min(20, n / 5) lags and so has its full
#: 20 lags only from 100 samples on, and the reported standard errors are asymptotic
#: (from the curvature of the objective), which for the three parameters of the 4dDRCM
#: with R estimated asks for tens of samples per parameter. At 5-minute sampling 100
#: samples are 8.3 hours.
FEW_OBSERVED = 100


def whiteness_warning(p_value: float, lags: int) -> FitWarning | None:
    """``innovations_not_white`` when the Ljung-Box p-value is below :data:`WHITENESS_P`."""
    if not (math.isfinite(p_value) and p_value < WHITENESS_P):
        return None
    return FitWarning(
        "innovations_not_white",
        f"the standardized innovations are not white (Ljung-Box p = {p_value:.2g} with {lags} lags, "
        f"< {WHITENESS_P}): the model does not describe the data well (check the measurement noise R); "
        "the estimates and their standard errors are suspect",
    )


def scale_warning(scale_calibrated: bool, name: str) -> FitWarning | None:
    """``sigma_not_identified`` when the AQF scale fallback fixed parameter ``name``."""
    if not scale_calibrated:
        return None
    return FitWarning(
        "sigma_not_identified",
        f"the AQF does not identify {name} on this series (it is flat in {name}); {name} was fixed by "
        "the innovation-variance condition mean(r^2/B) = 1",
    )


def bound_warning(
    on_bound: Sequence[bool], names: Sequence[str], theta: Sequence[float], floors: dict[str, str] | None = None
) -> FitWarning | None:
    """``on_bound`` naming every parameter that ends on a bound.

    ``floors`` maps a parameter name to the reason of its lower bound (e.g. R and the
    resolution of the data) so that the message can say why the bound is where it is.
    """
    hit = [i for i, b in enumerate(on_bound) if b]
    if not hit:
        return None
    floors = floors or {}
    parts = []
    for i in hit:
        why = floors.get(names[i])
        parts.append(f"{names[i]} = {theta[i]:.4g}" + (f" ({why})" if why else ""))
    return FitWarning(
        "on_bound",
        "on a bound of the search: " + "; ".join(parts) + ". Its standard error is not meaningful",
    )


def convergence_warning(converged: bool, message: str) -> FitWarning | None:
    """``not_converged`` with the optimizer's reason."""
    if converged:
        return None
    return FitWarning("not_converged", f"the optimizer did not converge: {message}")


def span_warning(span_minutes: float, period: float) -> FitWarning | None:
    """``shorter_than_one_period`` when the measured samples span less than ``period``.

    ``span_minutes`` is (last measured index - first measured index + 1) * tau.
    """
    if span_minutes >= period:
        return None
    return FitWarning(
        "shorter_than_one_period",
        f"the measured samples span {span_minutes / 60:.1f} h, less than one period ({period / 60:.0f} h): "
        "the amplitude and the acrophase are extrapolated from part of a cycle",
    )


def observed_warning(n_observed: int) -> FitWarning | None:
    """``few_observed`` when fewer than :data:`FEW_OBSERVED` samples are measured."""
    if n_observed >= FEW_OBSERVED:
        return None
    return FitWarning(
        "few_observed",
        f"only {n_observed} measured samples (fewer than {FEW_OBSERVED}): the whiteness test has fewer "
        "lags and the standard errors, which are asymptotic, are rough",
    )


def collect(*warnings: FitWarning | None) -> tuple[FitWarning, ...]:
    """The warnings that fired, in the given order."""
    return tuple(w for w in warnings if w is not None)
