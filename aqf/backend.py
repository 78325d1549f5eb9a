"""The one switch between the compiled kernels and the numpy reference.

Two implementations compute the same numbers (to rounding; ``tests/test_kernels.py``
holds them to it):

``"kernels"`` (the default)
    the numba kernels of :mod:`aqf._kernels`: :func:`aqf._kernels.ud_filter_fast` for a
    filter pass and :func:`aqf._kernels.window_residuals` for the AQF windows.
``"reference"``
    the readable numpy code beside each algorithm: :func:`aqf.udfilter.ud_filter`
    (Algorithms 1 and 2) and :func:`aqf.functional.window_residuals_reference`
    (eq. 15, 21). Several times slower; it is what the kernels are tested against.

The setting is read in :func:`aqf.functional.run_filter` (every filter pass of the
AQF, the likelihood, ``identify`` and ``estimate``),
:func:`aqf.functional.residuals_from_run` (every AQF window assembly) and
:func:`aqf.observability.check_observable` (the staircase test of W*'s rows); the one-call
public passes of a 4dDRCM-size model (``aqf_value_and_gradient``, ``aqf_value``,
``loglikelihood``: :func:`aqf._kernels.public_aqf_pass`) step aside to those two
under the reference.

Two ways to choose:

- :func:`set_backend` changes the process-wide default (a script, a benchmark). Forked
  worker processes inherit it.
- :func:`use_backend` / :func:`use_reference` override it inside a ``with`` block for
  the current thread or asyncio task only (a :class:`contextvars.ContextVar`), so a
  test that runs the reference does not change what other threads compute, and the
  previous choice comes back when the block exits, also on an exception.

Examples
--------
>>> from aqf import backend
>>> with backend.use_reference():
...     backend.get_backend()
'reference'
>>> backend.get_backend()
'kernels'
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Iterator

from .errors import InputError

__all__ = ["BACKENDS", "get_backend", "set_backend", "use_backend", "use_reference", "uses_reference"]

#: The implementations :func:`set_backend` and :func:`use_backend` accept.
BACKENDS = ("kernels", "reference")

_default = "kernels"
# None: no override in this thread / task, the process-wide default applies
_override: contextvars.ContextVar[str | None] = contextvars.ContextVar("aqf_backend", default=None)


def _check(name: str) -> str:
    if name not in BACKENDS:
        raise InputError(f"backend must be one of {', '.join(map(repr, BACKENDS))}, not {name!r}", field="backend")
    return name


def get_backend() -> str:
    """The implementation in effect here: the innermost :func:`use_backend`, else the default."""
    name = _override.get()
    return _default if name is None else name


def uses_reference() -> bool:
    """Whether filter passes and window assemblies run the numpy reference here."""
    return get_backend() == "reference"


def set_backend(name: str) -> None:
    """Set the process-wide default, ``"kernels"`` or ``"reference"``.

    Raises
    ------
    aqf.errors.InputError
        ``name`` is not one of :data:`BACKENDS` (``field = "backend"``).
    """
    global _default
    _default = _check(name)


@contextlib.contextmanager
def use_backend(name: str) -> Iterator[str]:
    """Run the ``with`` block on ``name`` in the current thread or task; yields ``name``.

    Raises
    ------
    aqf.errors.InputError
        ``name`` is not one of :data:`BACKENDS` (``field = "backend"``).
    """
    token = _override.set(_check(name))
    try:
        yield name
    finally:
        _override.reset(token)


def use_reference() -> contextlib.AbstractContextManager[str]:
    """``use_backend("reference")``: the numpy reference inside the ``with`` block."""
    return use_backend("reference")
