"""The full passes in compiled lanes (aqf._lockstep.lockstep_full, aqf.objective.evaluate_many).

Three claims, each where the inputs vary (hypothesis over theta, N, missing samples per
lane, methods, R known or estimated, burn-in, the number of lanes and so the idle lanes
of the last vector block):

- batch = alone, bit for bit: every field of each lane's Evaluation from ``evaluate_many``
  equals (np.array_equal) the one of ``Objective.evaluate`` alone (one lane, the scalar
  filter kernel), and each objective ends in the same state (passes counted, the memo,
  the callback, the condition it serves); a lane that fails raises the same error in the
  order of the loop;
- the filter and window kernels: eps, deps, f, df/dtheta (the condition's row aside) and
  the innovations equal those of the one-by-one path (ud_filter_fast, window_residuals,
  AqfResiduals.least_squares) bit for bit, and J and its gradient those of the public
  one-call pass (aqf.aqf_value_and_gradient);
- the sums: the value, gradient, expected information and condition agree with the
  one-by-one path's numpy / BLAS sums within RTOL_SUM_ORDER of the sum of the terms'
  magnitudes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import aqf
from aqf import backend
from aqf.errors import ParameterDomainError
from aqf.functional import CONDITION_WEIGHT, prepare
from aqf.objective import Evaluation, Objective, evaluate_many
from tolerances import RTOL_SUM_ORDER


@pytest.fixture(scope="module", autouse=True)
def _warm():
    aqf.warmup()


def _problem(seed, N, gap, head, noisy, method, prior="paper"):
    z = aqf.simulate(aqf.Drcm4(u_star=36.0), (0.01, 0.3), N, seed=seed)
    z[gap[0] : gap[0] + gap[1]] = np.nan
    z[:head] = np.nan
    model = aqf.Drcm4(u_star=36.0, prior=prior, R="estimate" if noisy else aqf.models.drcm4.R_PAPER)
    return prepare(model, z, purpose="likelihood" if method == "mle" else "aqf")


def _recorder():
    calls = []
    return calls, lambda theta, value: calls.append((theta.tobytes(), value))


def _state(o: Objective, calls) -> tuple:
    return (o.n_evaluations, o.n_value_evaluations, o._key, len(calls), [c[0] for c in calls], [c[1] for c in calls])


def _equal(a: Evaluation, b: Evaluation) -> None:
    for name in Evaluation._fields:
        x, y = getattr(a, name), getattr(b, name)
        if name == "residuals" and x is not None:
            assert np.array_equal(x.eps, y.eps, equal_nan=True) and np.array_equal(x.deps, y.deps, equal_nan=True)
            assert x.n_windows == y.n_windows
        elif name == "condition" and x is not None:
            assert x.value == y.value and np.array_equal(x.gradient, y.gradient)
            assert np.array_equal(x.terms, y.terms, equal_nan=True)
        elif x is None:
            assert y is None, name
        else:
            assert np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True), name


_LANE = st.tuples(
    st.integers(0, 2**32 - 1),  # the series' seed
    st.integers(0, 300), st.integers(0, 50),  # a gap: start, length
    st.integers(0, 6),  # missing samples at the head
    st.floats(math.log(1e-5), math.log(0.9)), st.floats(math.log(1e-3), math.log(8.0)),  # log lambda, log sigma
    st.floats(math.log(1e-3), math.log(0.2)),  # log R (when estimated)
)  # fmt: skip


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    N=st.integers(12, 300),
    method=st.sampled_from(["aqf", "mle"]),
    noisy=st.booleans(),
    burn_in=st.integers(0, 3),
    lanes=st.lists(_LANE, min_size=1, max_size=10),
)
def test_each_lane_of_a_batch_is_the_pass_alone_bit_for_bit(N, method, noisy, burn_in, lanes):
    problems, U = [], []
    for seed, g0, glen, head, ll, ls, lr in lanes:
        try:
            problems.append(_problem(seed, N, (g0, glen), head, noisy, method))
        except aqf.errors.SeriesTooShortError:
            return
        U.append(np.array([ll, ls] + ([lr] if noisy else [])))
    alone, batch = [], []
    for group in (alone, batch):
        for pb in problems:
            calls, callback = _recorder()
            group.append((Objective(pb, method, burn_in, callback), calls))
    results, error = [], None
    for (o, calls), u in zip(alone, U):
        try:
            results.append(o.evaluate(u))
        except (ValueError, np.linalg.LinAlgError) as exc:
            error = exc
            break
    if error is None:
        many = evaluate_many([o for o, _ in batch], U)
        for a, b in zip(many, results):
            _equal(a, b)
    else:
        with pytest.raises(type(error)):
            evaluate_many([o for o, _ in batch], U)
    for (a, ca), (b, cb) in zip(alone, batch):
        assert _state(a, ca) == _state(b, cb)
        if a._last is not None:
            _equal(a._last, b._last)
            if method == "aqf":
                ua = np.frombuffer(a._key)
                assert _condition_equal(a.condition(ua), b.condition(ua))


def _condition_equal(x, y) -> bool:
    return x.value == y.value and np.array_equal(x.gradient, y.gradient) and np.array_equal(x.terms, y.terms, equal_nan=True)


def _magnitudes_close(new, old, scale) -> bool:
    return bool(np.all(np.abs(np.asarray(new) - np.asarray(old)) <= RTOL_SUM_ORDER * np.asarray(scale)))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    N=st.integers(12, 300),
    method=st.sampled_from(["aqf", "mle"]),
    noisy=st.booleans(),
    burn_in=st.integers(0, 3),
    prior=st.sampled_from(["paper", "auto", "diffuse"]),
    lane=_LANE,
)
def test_the_compiled_pass_is_the_one_by_one_pass(N, method, noisy, burn_in, prior, lane):
    seed, g0, glen, head, ll, ls, lr = lane
    try:
        pb = _problem(seed, N, (g0, glen), head, noisy, method, prior)
    except aqf.errors.SeriesTooShortError:
        return
    theta = np.exp([ll, ls] + ([lr] if noisy else []))
    obj = Objective(pb, method, burn_in)
    try:
        old, run = obj._full_pass_one_by_one(theta)
    except (ValueError, np.linalg.LinAlgError) as exc:
        with pytest.raises(type(exc)):
            obj._full_pass(theta)
        return
    new, _ = obj._full_pass(theta)
    assert np.array_equal(new.innovations, old.innovations, equal_nan=True) and new.n_obs == old.n_obs
    assert np.array_equal(new.theta, old.theta)
    measured = np.isfinite(run.b[:, 0])
    b, D, db, dD = run.b[measured, 0], run.d_B[measured, 0], run.db[:, measured, 0], run.dd_B[:, measured, 0]
    if method == "mle":
        n = measured.sum()
        terms = np.abs(np.log(2 * np.pi) + np.log(D)) + D * b * b
        assert _magnitudes_close(new.value, old.value, 0.5 * terms.sum() / n)
        grad_terms = np.abs(dD / D) + np.abs(2.0 * D * b * db) + np.abs(b * b * dD)
        assert _magnitudes_close(new.grad_theta, old.grad_theta, 0.5 * grad_terms.sum(axis=1) / n)
        diag = np.sqrt(np.diag(old.info_theta))
        assert _magnitudes_close(new.info_theta, old.info_theta, np.outer(diag, diag))
        return
    assert np.array_equal(new.residuals.eps, old.residuals.eps, equal_nan=True)
    assert np.array_equal(new.residuals.deps, old.residuals.deps, equal_nan=True)
    assert new.residuals.n_windows == old.residuals.n_windows
    k = len(old.f) - (1 if noisy else 0)
    assert np.array_equal(new.f[:k], old.f[:k]) and np.array_equal(new.jac_theta[:k], old.jac_theta[:k])
    J, G = aqf.aqf_value_and_gradient(pb, theta, burn_in=burn_in)
    if noisy:
        c_new, c_old = new.condition, old.condition
        ratio = D * b * b
        assert abs(c_new.value - c_old.value) <= RTOL_SUM_ORDER  # log of a mean of positive terms
        c_terms = np.abs(dD * b * b) + np.abs(2.0 * D * b * db)
        assert _magnitudes_close(c_new.gradient, c_old.gradient, c_terms.sum(axis=1) / ratio.sum())
        assert np.allclose(c_new.terms, c_old.terms, rtol=RTOL_SUM_ORDER, atol=RTOL_SUM_ORDER, equal_nan=True)
        wc = CONDITION_WEIGHT * c_new.value
        J, G = J + 0.5 * wc * wc, G + CONDITION_WEIGHT * c_new.gradient * wc
        assert new.f[k] == wc
    assert new.value == J and np.array_equal(new.grad_theta, G)
    assert _magnitudes_close(new.value, old.value, 0.5 * (old.f**2).sum())
    assert _magnitudes_close(new.grad_theta, old.grad_theta, np.abs(old.jac_theta * old.f[:, None]).sum(axis=0))


def test_a_failing_lane_raises_in_the_order_of_the_loop():
    """The objectives before a failing lane are evaluated, those after it are not touched."""
    problems = [_problem(s, 288, (40, 10), 0, False, "aqf") for s in range(5)]
    objs = [Objective(pb, "aqf", 0) for pb in problems]
    U = [np.log([0.01, 0.3])] * 5
    U[2] = np.array([np.log(0.01), np.inf])  # sigma = inf: outside the domain
    with pytest.raises(ParameterDomainError):
        evaluate_many(objs, U)
    assert [o.n_evaluations for o in objs] == [1, 1, 1, 0, 0]
    assert objs[0]._last is not None and objs[3]._last is None
    assert all(o._prepared is None for o in objs)
    again = evaluate_many(objs[:2], U[:2])  # the memo: no second pass
    assert [o.n_evaluations for o in objs[:2]] == [1, 1] and again[0] is objs[0]._last


def test_an_objective_twice_and_other_sizes_run_one_by_one():
    """The same objective twice in one call is the loop (its second theta wins); a model the
    compiled full pass does not cover (harmonics K = 2) and the numpy reference take the
    one-by-one pass, with the same results as evaluate."""
    pb = _problem(3, 288, (40, 10), 0, False, "aqf")
    o = Objective(pb, "aqf", 0)
    U = [np.log([0.01, 0.3]), np.log([0.02, 0.3])]
    first, second = evaluate_many([o, o], U)
    assert o.n_evaluations == 2 and o._last is second and np.array_equal(first.theta, np.exp(U[0]))
    z = aqf.simulate(aqf.Drcm4(u_star=36.0), (0.01, 0.3), 288, seed=4)
    harmonic = prepare(aqf.Drcm(harmonics=2), z)
    objs = [Objective(harmonic, "aqf", 0), Objective(harmonic, "aqf", 0)]
    u = np.log(harmonic.model.default_theta0())
    _equal(evaluate_many(objs[:1], [u])[0], objs[1]._full_pass_one_by_one(np.exp(u))[0])
    with backend.use_reference():
        ref = Objective(pb, "mle", 0)
        _equal(evaluate_many([ref], [U[0]])[0], ref._full_pass_one_by_one(np.exp(U[0]))[0])
