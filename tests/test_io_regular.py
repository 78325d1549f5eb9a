"""as_regular: a DatetimeIndex (or times and values) -> z with NaN in the missing slots, tau, start."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

import numpy as np
import pandas as pd
import pytest

from aqf.errors import InputError
from aqf.io import as_regular
UTC = timezone.utc


def _series(minutes, values=None, tz="UTC"):
    index = pd.DatetimeIndex(pd.Timestamp("2024-03-01") + pd.to_timedelta(minutes, unit="min"))
    if tz is not None:
        index = index.tz_localize(tz)
    return pd.Series(values if values is not None else 36.5 + 0.01 * np.arange(len(minutes)), index=index)


def test_gaps_become_nan_and_tau_comes_from_the_index():
    z, tau, start = as_regular(_series([0, 10, 20, 50, 60]))
    assert tau == 10.0 and start == datetime(2024, 3, 1, tzinfo=UTC)
    assert z == pytest.approx([36.5, 36.51, 36.52, np.nan, np.nan, 36.53, 36.54], nan_ok=True)


def test_same_as_the_explicit_nan_path():
    z, tau, _ = as_regular(_series([0, 5, 10, 20], [36.0, np.nan, 36.1, 36.2]))
    assert tau == 5.0 and z == pytest.approx([36.0, np.nan, 36.1, np.nan, 36.2], nan_ok=True)


def test_tau_that_disagrees_with_the_index():
    with pytest.raises(InputError) as e:
        as_regular(_series([0, 10, 20, 40]), tau=5.0)
    assert e.value.field == "tau" and "10 min" in str(e.value)
    with pytest.raises(InputError) as e:
        as_regular(_series([0, 5, 10, 15]), tau=10.0)
    assert e.value.field == "tau"
    z, tau, _ = as_regular(_series([0, 10, 20, 40]), tau=10.0)
    assert tau == 10.0 and len(z) == 5


def test_naive_stamps_need_tz():
    naive = _series([0, 10, 20], tz=None)
    with pytest.raises(InputError) as e:
        as_regular(naive)
    assert e.value.field == "z" and "tz=" in str(e.value)
    z, tau, start = as_regular(naive, tz="Europe/Berlin")
    assert start == datetime(2024, 2, 29, 23, 0, tzinfo=UTC) and start.utcoffset() == timedelta(hours=1)


@pytest.mark.parametrize("minutes", [[0, 10, 10, 20], [0, 20, 10, 30]])
def test_duplicated_or_unsorted_stamps_name_the_field(minutes):
    with pytest.raises(InputError) as e:
        as_regular(_series(minutes), field="series")
    assert e.value.field == "series" and "position 2" in str(e.value)


def test_not_a_datetime_index():
    with pytest.raises(InputError) as e:
        as_regular(pd.Series([36.0, 36.1]))
    assert e.value.field == "z"


def test_arrays_of_times_and_values():
    t0 = datetime(2024, 3, 1, 8, tzinfo=timezone(timedelta(hours=2)))
    times = [t0 + timedelta(minutes=m) for m in (0, 5, 10, 20)]
    z, tau, start = as_regular((times, [36.0, 36.1, 36.2, 36.3]))
    assert tau == 5.0 and start == t0 and z == pytest.approx([36.0, 36.1, 36.2, np.nan, 36.3], nan_ok=True)
    stamps = np.array(["2024-03-01T00:00", "2024-03-01T00:05"], dtype="datetime64[m]")
    with pytest.raises(InputError):
        as_regular((stamps, [36.0, 36.1]))
    assert as_regular((stamps, [36.0, 36.1]), tz="UTC")[1] == 5.0


def test_the_readers_do_not_import_pandas():
    import subprocess
    import sys

    code = "import sys, aqf.io; aqf.io.read_csv('time,temperature\\n2024-03-01T00:00:00Z,36.5\\n', unit='C', " \
           "interval_minutes=5); print('pandas' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
