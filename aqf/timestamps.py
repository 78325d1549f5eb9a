"""Series with timestamps in :func:`aqf.identify`, :func:`aqf.estimate` and :func:`aqf.identify_many`.

A pandas Series with a DatetimeIndex carries its own time axis: the index gives the
sampling interval and the gaps. :func:`on_model_grid` puts such a series on the model's
regular grid with :func:`aqf.io.as_regular` (a missing slot becomes NaN, the interval
of the index must equal the model's ``tau``, naive timestamps need ``tz``) and returns
the values with the time of the first slot. Anything else (a list, an array, a Series
without a DatetimeIndex) passes through unchanged, as before. pandas stays optional: it
is never imported here, only recognised when the caller already uses it.
"""

from __future__ import annotations

import sys
from datetime import datetime
from typing import Any

from .lqg import ParametrisedModel

__all__ = ["on_model_grid"]


def _is_timestamped(z: Any) -> bool:
    pd = sys.modules.get("pandas")
    return pd is not None and isinstance(z, pd.Series) and isinstance(z.index, pd.DatetimeIndex)


def on_model_grid(model: ParametrisedModel, z: Any, *, tz=None, field: str = "z") -> tuple[Any, datetime | None]:
    """``z`` on the model's grid, and the aware time of its first slot (None without timestamps).

    Parameters
    ----------
    model : the model whose ``tau`` (minutes) the timestamps must follow.
    z : a pandas Series with a DatetimeIndex, or anything :func:`aqf.identify` takes.
    tz : IANA zone name or tzinfo of naive timestamps (required for them).
    field : the name of the series in errors.

    Raises
    ------
    InputError
        ``field``: duplicated, unsorted or off-grid timestamps, naive ones without ``tz``;
        ``"tau"``: an index whose interval differs from ``model.tau``.
    """
    if not _is_timestamped(z):
        return z, None
    from .io import as_regular

    values, _, start = as_regular(z, tau=float(model.tau), tz=tz, field=field)
    return values, start
