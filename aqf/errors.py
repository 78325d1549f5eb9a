"""The exceptions of the library: a small hierarchy the service maps to HTTP 4xx.

Every error subclasses :class:`AqfError` and one of the builtin ``ValueError`` or
``numpy.linalg.LinAlgError``, so callers that only know the builtins still catch them.
Messages name the offending input (``field``) and the reason.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "AqfError",
    "InputError",
    "InputErrors",
    "SeriesTooShortError",
    "ParameterDomainError",
    "UnobservableError",
    "NotPositiveDefiniteError",
]


class AqfError(Exception):
    """Base class of every error raised by :mod:`aqf`.

    Parameters
    ----------
    message : str
        What is wrong, in words a user can act on.
    field : str, optional
        The name of the offending input (``"z"``, ``"theta0"``, ``"bounds"``, ...).
    """

    def __init__(self, message: str, field: str | None = None):
        super().__init__(message)
        self.field = field


class InputError(AqfError, ValueError):
    """An argument has the wrong shape, type or non-finite values."""


class InputErrors(InputError):
    """Several inputs are wrong at once (e.g. many bad rows of an upload), each named.

    Parameters
    ----------
    items : sequence of (field, reason)
        Every offending input with its reason, in input order; at least one.
    message : str, optional
        A summary; by default the count and the first item.

    Attributes
    ----------
    items : list of (str, str)
        The (field, reason) pairs.
    field : str
        The field of the first item, so a caller that handles one error still names one.
    """

    def __init__(self, items, message: str | None = None):
        self.items = [(str(f), str(r)) for f, r in items]
        if not self.items:
            raise ValueError("InputErrors needs at least one (field, reason) item")
        first_field, first_reason = self.items[0]
        if message is None:
            count = len(self.items)
            message = f"{count} invalid input(s); first: {first_field}: {first_reason}"
        super().__init__(message, field=first_field)


class SeriesTooShortError(InputError):
    """The series has fewer usable samples than the model or the AQF window needs."""


class ParameterDomainError(InputError):
    """theta, theta0 or a bound lies outside the parameter domain (e.g. lambda <= 0)."""


class UnobservableError(AqfError, ValueError):
    """The model is not completely observable at theta (det W = 0, eq. 6-7)."""


class NotPositiveDefiniteError(AqfError, np.linalg.LinAlgError):
    """A covariance that must be positive definite is not (UD factorisation failed)."""
