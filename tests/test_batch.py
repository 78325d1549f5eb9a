"""aqf.identify_many: order preserved, deterministic, equal to one-by-one aqf.identify."""

from __future__ import annotations


import numpy as np
import pytest

import aqf
from aqf.errors import InputError, SeriesTooShortError
from constants import THETA_TRUE, U_STAR
from fit_equality import assert_fit_equal


def _series(n, N=288):
    sim = aqf.Drcm4(u_star=U_STAR)
    out = []
    for seed in range(n):
        z = aqf.simulate(sim, THETA_TRUE, N, seed=1000 + seed)
        if seed % 3 == 1:
            z[40:70] = np.nan  # a gap
        out.append(z)
    return out


@pytest.fixture(scope="module")
def series():
    return _series(7)


@pytest.mark.parametrize("method", ["aqf", "mle"])
def test_identify_many_equals_one_by_one(series, method):
    model = aqf.Drcm4()
    one = [aqf.identify(model, z, method=method) for z in series]
    many = aqf.identify_many(model, series, method=method, n_jobs=2, chunksize=2)
    assert len(many) == len(series)
    for a, b in zip(one, many):
        assert_fit_equal(a, b)


def test_chunking_and_jobs_do_not_change_results(series):
    model = aqf.Drcm4()
    a = aqf.identify_many(model, series[:4], n_jobs=1, burn_in=2)
    b = aqf.identify_many(model, series[:4], n_jobs=2, chunksize=3, burn_in=2)
    c = aqf.identify_many(model, series[:4], n_jobs=2, chunksize=1, burn_in=2)
    d = aqf.identify_many(model, series[:4], n_jobs=2, burn_in=2, mp_context="forkserver")
    for x, y, w, v in zip(a, b, c, d):
        assert_fit_equal(x, y)
        assert_fit_equal(x, w)
        assert_fit_equal(x, v)


def test_errors_raise_or_return_in_order(series):
    model = aqf.Drcm4()
    bad = np.full(288, np.nan)
    items = [series[0], bad, series[1]]
    with pytest.raises(SeriesTooShortError):
        aqf.identify_many(model, items, n_jobs=2, chunksize=1)
    out = aqf.identify_many(model, items, n_jobs=2, chunksize=1, errors="return")
    assert isinstance(out[0], aqf.FitResult) and isinstance(out[2], aqf.FitResult)
    assert isinstance(out[1], SeriesTooShortError)
    assert_fit_equal(out[2], aqf.identify(model, series[1]))


def test_existing_executor_and_edge_cases(series):
    from concurrent.futures import ProcessPoolExecutor

    model = aqf.Drcm4()
    assert aqf.identify_many(model, []) == []
    with ProcessPoolExecutor(max_workers=2, initializer=aqf.warmup) as ex:
        out = aqf.identify_many(model, series[:3], executor=ex)
    for a, z in zip(out, series[:3]):
        assert_fit_equal(a, aqf.identify(model, z))
    for bad in (dict(n_jobs=0), dict(chunksize=0), dict(errors="ignore")):
        with pytest.raises(InputError):
            aqf.identify_many(model, series[:2], **bad)
