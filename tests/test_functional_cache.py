"""The public value/gradient calls remember the prepared problem and S(theta), W* between
calls (aqf/functional.py): a remembered result is the uncached result bit for bit, and a
different theta, model or series (a series mutated in place included) is never served
from a stale entry."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import aqf
from aqf import functional
from constants import SEED_DAY, THETA0, THETA_TRUE, U_STAR


def same_bits(a, b) -> bool:
    """Equal to the last bit (NaN included), shape and all."""
    if isinstance(a, tuple):
        return len(a) == len(b) and all(same_bits(x, y) for x, y in zip(a, b))
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


def uncached(fn, *args, **kwargs):
    """``fn`` with every cache of aqf.functional emptied first (and again after)."""
    functional.clear_caches()
    try:
        return fn(*args, **kwargs)
    finally:
        functional.clear_caches()


def public_calls(model, theta, z, burn_in=0):
    """Everything the public value/gradient functions return, as one tuple of arrays."""
    v, g = aqf.aqf_value_and_gradient(model, theta, z, burn_in=burn_in)
    ll = aqf.loglikelihood(model, theta, z)
    res = aqf.aqf_residuals(model, theta, z, burn_in=burn_in)
    return (
        np.float64(v), g, np.float64(aqf.aqf_value(model, theta, z, burn_in=burn_in)),
        np.float64(ll.value), ll.gradient, res.eps, res.deps, *res.least_squares(),
    )


@pytest.fixture(scope="module")
def series():
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, 288, seed=SEED_DAY)
    gappy = z.copy()
    gappy[40:60] = np.nan
    gappy[[3, 100, 101, 250]] = np.nan
    return z, gappy


MODELS = {
    "paper": aqf.Drcm4(u_star=U_STAR),
    "auto": aqf.Drcm4(),
    "diffuse": aqf.Drcm4(prior="diffuse"),
    "R estimated": aqf.Drcm4(R="estimate"),
    "harmonics 2": aqf.Drcm(harmonics=2),
}


def theta_for(model, theta):
    if len(model.param_names) == len(theta):
        return np.asarray(theta, dtype=float)
    return np.r_[theta, 0.02]


@pytest.mark.parametrize("name", list(MODELS))
@pytest.mark.parametrize("gaps", [False, True], ids=["full", "gaps"])
@pytest.mark.parametrize("burn_in", [0, 6])
def test_remembered_equals_uncached_bit_for_bit(series, name, gaps, burn_in):
    model = MODELS[name]
    z = series[1] if gaps else series[0]
    theta = theta_for(model, THETA_TRUE)
    fresh = uncached(public_calls, model, theta, z, burn_in)
    functional.clear_caches()
    first = public_calls(model, theta, z, burn_in)  # fills the caches
    again = public_calls(model, theta, z, burn_in)  # served from them
    problem = functional._as_problem(model, z)
    assert functional._as_problem(model, z.copy()) is problem  # the second call is a hit
    assert functional._system_at(problem, theta) is functional._system_at(problem, theta.copy())
    assert same_bits(first, fresh)
    assert same_bits(again, fresh)


def test_prepared_problem_path_equals_model_path(series):
    model, z = MODELS["auto"], series[1]
    problem = aqf.prepare(model, z)
    assert same_bits(
        aqf.aqf_value_and_gradient(problem, THETA_TRUE), uncached(aqf.aqf_value_and_gradient, model, THETA_TRUE, z)
    )


@settings(max_examples=25, deadline=None)
@given(
    lam=st.floats(1e-4, 0.5), sig=st.floats(1e-3, 3.0),
    lam2=st.floats(1e-4, 0.5), sig2=st.floats(1e-3, 3.0),
)
def test_another_theta_is_not_served_stale(series, lam, sig, lam2, sig2):
    model, z = MODELS["paper"], series[0]
    a, b = np.array([lam, sig]), np.array([lam2, sig2])
    aqf.aqf_value_and_gradient(model, a, z)
    got = (aqf.aqf_value_and_gradient(model, b, z), aqf.loglikelihood(model, b, z).gradient)
    want = uncached(lambda: (aqf.aqf_value_and_gradient(model, b, z), aqf.loglikelihood(model, b, z).gradient))
    assert same_bits(got, want)


@pytest.mark.parametrize("first,second", [("paper", "auto"), ("auto", "diffuse"), ("auto", "R estimated")])
def test_another_model_on_the_same_series_is_not_served_stale(series, first, second):
    z = series[0]
    aqf.aqf_value_and_gradient(MODELS[first], theta_for(MODELS[first], THETA_TRUE), z)
    m2 = MODELS[second]
    theta = theta_for(m2, THETA_TRUE)
    assert same_bits(aqf.aqf_value_and_gradient(m2, theta, z), uncached(aqf.aqf_value_and_gradient, m2, theta, z))


def test_an_equal_but_distinct_model_gives_the_same_result(series):
    z = series[0]
    a, b = aqf.Drcm4(), aqf.Drcm4()
    assert same_bits(aqf.aqf_value_and_gradient(a, THETA_TRUE, z), aqf.aqf_value_and_gradient(b, THETA_TRUE, z))


def test_a_series_mutated_in_place_is_prepared_again(series):
    model = MODELS["auto"]  # its prior is a cosinor of z: a stale problem would show
    z = series[0].copy()
    before = aqf.aqf_value_and_gradient(model, THETA_TRUE, z)
    ll_before = aqf.loglikelihood(model, THETA_TRUE, z).value
    z[10] += 0.5
    z[200:210] = np.nan
    after = aqf.aqf_value_and_gradient(model, THETA_TRUE, z)
    assert not same_bits(after, before)
    assert same_bits(after, uncached(aqf.aqf_value_and_gradient, model, THETA_TRUE, z.copy()))
    assert aqf.loglikelihood(model, THETA_TRUE, z).value == uncached(aqf.loglikelihood, model, THETA_TRUE, z).value
    assert aqf.loglikelihood(model, THETA_TRUE, z).value != ll_before


def test_another_series_and_a_list_and_a_column(series):
    model = MODELS["auto"]
    z, gappy = series
    aqf.aqf_value_and_gradient(model, THETA_TRUE, z)
    for other in (gappy, z[:200], z.tolist(), z[:, None], z.astype(np.float32)):
        assert same_bits(
            aqf.aqf_value_and_gradient(model, THETA_TRUE, other),
            uncached(aqf.aqf_value_and_gradient, model, THETA_TRUE, np.array(other)),
        )


def test_several_series_of_one_model_alternate(series):
    model = MODELS["auto"]
    zs = [aqf.simulate(MODELS["paper"], THETA_TRUE, 288, seed=SEED_DAY + k) for k in range(6)]
    want = [uncached(aqf.aqf_value_and_gradient, model, THETA0, z) for z in zs]
    for _ in range(2):
        for z, w in zip(zs, want):
            assert same_bits(aqf.aqf_value_and_gradient(model, THETA0, z), w)


def test_errors_are_raised_again_not_remembered(series):
    model, z = MODELS["paper"], series[0]
    for _ in range(2):
        with pytest.raises(aqf.errors.ParameterDomainError):
            aqf.aqf_value_and_gradient(model, [-0.01, 0.3], z)
        with pytest.raises(aqf.errors.InputError):
            aqf.aqf_value_and_gradient(model, [0.01, 0.3], ["a"] * 288)
    assert same_bits(aqf.aqf_value_and_gradient(model, THETA_TRUE, z), uncached(aqf.aqf_value_and_gradient, model, THETA_TRUE, z))


def test_the_caches_are_bounded(series):
    functional.clear_caches()
    for k in range(40):
        m = aqf.Drcm4(R=0.01 + 0.001 * k)
        aqf.aqf_value_and_gradient(m, THETA_TRUE, series[0])
    assert len(functional._PROBLEMS) <= 8 and len(functional._SYSTEMS) <= 8


def test_threads_get_their_own_results(series):
    """Concurrent callers with different series and theta (the kernels release the GIL)."""
    model = MODELS["auto"]
    zs = [aqf.simulate(MODELS["paper"], THETA_TRUE, 288, seed=SEED_DAY + 20 + k) for k in range(4)]
    thetas = [np.array([0.005 * (k + 1), 0.2 + 0.1 * k]) for k in range(4)]
    want = [uncached(aqf.aqf_value_and_gradient, model, t, z) for t, z in zip(thetas, zs)]
    bad = []

    def worker(k):
        for _ in range(30):
            if not same_bits(aqf.aqf_value_and_gradient(model, thetas[k], zs[k]), want[k]):
                bad.append(k)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert bad == []


def test_a_theta_of_another_shape_is_checked_after_a_hit(series):
    """A hit skips the checks of theta only for a float64 vector with the remembered bytes."""
    model, z = MODELS["paper"], series[0]
    want = aqf.aqf_value_and_gradient(model, THETA_TRUE, z)
    with pytest.raises(aqf.errors.InputError):
        aqf.aqf_value_and_gradient(model, THETA_TRUE.reshape(1, 2), z)
    with pytest.raises(aqf.errors.InputError):
        aqf.loglikelihood(model, np.r_[THETA_TRUE, THETA_TRUE], z)
    assert same_bits(aqf.aqf_value_and_gradient(model, THETA_TRUE.tolist(), z), want)
    assert same_bits(aqf.aqf_value_and_gradient(model, THETA_TRUE.astype(np.float32).astype(float), z),
                     uncached(aqf.aqf_value_and_gradient, model, THETA_TRUE.astype(np.float32).astype(float), z))


def test_a_problem_with_a_read_only_or_strided_series_gives_the_same_bits(series):
    problem = aqf.prepare(MODELS["paper"], series[1])
    want = (aqf.aqf_value_and_gradient(problem, THETA_TRUE), aqf.loglikelihood(problem, THETA_TRUE))
    read_only = problem.z.copy()
    read_only.setflags(write=False)
    strided = np.repeat(problem.z, 2, axis=0)[::2]
    for z in (read_only, strided):
        other = problem._replace(z=z)
        assert same_bits((aqf.aqf_value_and_gradient(other, THETA_TRUE), aqf.loglikelihood(other, THETA_TRUE)), want)
