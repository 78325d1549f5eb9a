"""The options of :func:`aqf.identify`, validated in one place.

:func:`check_fit_options` owns every rule about how a fit may be asked for: the method,
the optimizer that goes with it, the search, theta0 inside the parameter domain and the
bounds, the burn-in and the evaluation budget. :func:`aqf.identify` calls it first, and
so does any caller that wants to refuse a bad request before it has data (the service
checks a stored model configuration this way). Every error names its field.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .errors import InputError, ParameterDomainError
from .lqg import ParametrisedModel, check_theta

__all__ = ["FitOptions", "check_fit_options", "METHODS", "OPTIMIZERS", "DEFAULT_OPTIMIZER", "SEARCHES"]

METHODS = ("aqf", "mle")
#: The local optimizers each method may use; the first is its default.
OPTIMIZERS = {
    "aqf": ("least_squares", "lbfgsb", "gradient"),
    "mle": ("scoring", "lbfgsb", "gradient"),
}
DEFAULT_OPTIMIZER = {method: names[0] for method, names in OPTIMIZERS.items()}
SEARCHES = ("grid", None)


class FitOptions(NamedTuple):
    """Validated options of one fit."""

    theta0: np.ndarray
    """(p,) the start, inside the domain and the bounds."""
    bounds: np.ndarray
    """(p, 2) [low, high] per parameter, 0 < low < high."""
    method: str
    optimizer: str
    search: str | None
    burn_in: int
    max_evaluations: int


def check_bounds(model: ParametrisedModel, bounds) -> np.ndarray:
    """``bounds`` as a (p, 2) array with 0 < low < high, or the model's default bounds."""
    p = len(model.param_names)
    if bounds is None:
        return np.asarray(model.default_bounds(), dtype=float)
    try:
        b = np.asarray(bounds, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"bounds must be {p} pairs (low, high) of numbers", field="bounds") from None
    if b.shape != (p, 2) or not np.all(np.isfinite(b)):
        raise InputError(f"bounds must be {p} finite pairs (low, high), got shape {b.shape}", field="bounds")
    for i, name in enumerate(model.param_names):
        lo, hi = b[i]
        if not lo > 0:
            model.check_domain(b[:, 0], "bounds")  # the model explains its domain where it can
            raise ParameterDomainError(f"bounds: the lower bound of {name} must be > 0, got {lo:g}", field="bounds")
        if not lo < hi:
            raise ParameterDomainError(f"bounds: {name} needs low < high, got ({lo:g}, {hi:g})", field="bounds")
    return b


def _check_count(value, name: str, minimum: int) -> int:
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < minimum:
        kind = "a non-negative" if minimum == 0 else "a positive"
        raise InputError(f"{name} must be {kind} integer, got {value!r}", field=name)
    return int(value)


def check_fit_options(
    model: ParametrisedModel,
    *,
    theta0,
    method: str = "aqf",
    optimizer: str | None = None,
    bounds=None,
    search: str | None = "grid",
    burn_in: int = 0,
    max_evaluations: int = 200,
) -> FitOptions:
    """Validate the options of :func:`aqf.identify` for ``model`` (no data needed).

    Raises
    ------
    InputError
        An unknown method or search, an optimizer that does not go with the method, a
        malformed theta0 or bounds, a bad burn-in or budget (``field`` names which).
    ParameterDomainError
        theta0 outside the parameter domain or outside the bounds, or bounds whose lower
        end is not positive or not below the upper end.
    """
    if method not in METHODS:
        raise InputError(f"method must be one of {METHODS}, got {method!r}", field="method")
    optimizer = optimizer or DEFAULT_OPTIMIZER[method]
    if optimizer not in OPTIMIZERS[method]:
        raise InputError(
            f"optimizer {optimizer!r} is not available for method {method!r}; choose from {OPTIMIZERS[method]}",
            field="optimizer",
        )
    if search not in SEARCHES:
        raise InputError(f"search must be one of {SEARCHES}, got {search!r}", field="search")
    burn_in = _check_count(burn_in, "burn_in", 0)
    max_evaluations = _check_count(max_evaluations, "max_evaluations", 1)
    theta0 = check_theta(theta0, len(model.param_names), "theta0")
    model.check_domain(theta0, "theta0")
    b = check_bounds(model, bounds)
    for name, value, (lo, hi) in zip(model.param_names, theta0, b):
        if not lo <= value <= hi:
            where = f"its bounds [{lo:g}, {hi:g}]" if bounds is not None else \
                f"the model's default bounds [{lo:g}, {hi:g}]; give bounds or another theta0"
            raise ParameterDomainError(f"theta0: {name} = {value:g} lies outside {where}", field="theta0")
    return FitOptions(theta0, b, method, optimizer, search, burn_in, max_evaluations)
