"""The lockstep driver of identify_many: each subject's fit equals aqf.identify alone, bit for bit.

The reference is the one-by-one path itself: ``aqf.identify`` of each subject in a plain
loop. Every field of every FitResult must be equal exactly (arrays by np.array_equal,
floats by ==), every failing subject must fail with the same exception, in its place.
"""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import aqf
from aqf._lockstep_driver import run_in_lockstep
from aqf.objective import Objective, evaluate_many
from aqf.options import OPTIMIZERS
from constants import THETA0, THETA_TRUE, U_STAR
from fit_equality import assert_fit_equal

#: A truth where sigma^2 >> R saturates the gain and the AQF's scale fallback often runs
#: (tests/test_identify.py, test_aqf_scale_fallback_when_the_gain_saturates).
THETA_SATURATED = np.array([0.05, 0.5])


def _one_by_one(calls):
    out = []
    for call in calls:
        try:
            out.append(("ok", call()))
        except Exception as exc:  # noqa: BLE001 - compared with the driver's outcome
            out.append(("error", exc))
    return out


def _assert_outcomes_equal(lockstep, alone):
    assert len(lockstep) == len(alone)
    for (status, value), (status_alone, value_alone) in zip(lockstep, alone):
        assert status == status_alone, (value, value_alone)
        if status == "ok":
            assert_fit_equal(value, value_alone)
        else:
            assert type(value) is type(value_alone) and value.args == value_alone.args


def _subject(seed: int, N: int, theta, gap: bool, empty: bool) -> np.ndarray:
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), theta, N, seed=seed)
    if gap:
        start = seed % (N // 2)
        z[start : start + 25] = np.nan
    if empty:  # a subject whose fit fails (SeriesTooShortError) among the others
        z[:] = np.nan
    return z


_subjects = st.lists(
    st.tuples(
        st.integers(0, 10_000), st.sampled_from([144, 288]), st.booleans(),
        st.sampled_from(["truth", "saturated"]), st.integers(0, 9),
    ),  # fmt: skip
    min_size=2,
    max_size=6,
)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    subjects=_subjects,
    method=st.sampled_from(["aqf", "mle"]),
    noise=st.sampled_from(["known", "estimate"]),
    optimizer_index=st.integers(0, 1),
    search=st.sampled_from(["grid", None]),
    burn_in=st.sampled_from([0, 2]),
)
def test_lockstep_fits_equal_one_by_one(subjects, method, noise, optimizer_index, search, burn_in):
    model = aqf.Drcm4() if noise == "known" else aqf.Drcm4(R="estimate")
    optimizer = OPTIMIZERS[method][optimizer_index]  # the gradient method (slow: many passes) below
    series = [
        _subject(seed, N, THETA_TRUE if truth == "truth" else THETA_SATURATED, gap=kind % 3 == 1, empty=kind == 9)
        for seed, N, _, truth, kind in subjects
    ]
    calls = [
        partial(aqf.identify, model, z, method=method, optimizer=optimizer, search=search, burn_in=burn_in)
        for z in series
    ]
    _assert_outcomes_equal(run_in_lockstep(calls), _one_by_one(calls))


def test_scale_fallback_and_every_optimizer_in_one_chunk():
    # the saturated day takes the scale fallback (Newton steps, full passes); the gradient
    # method and L-BFGS-B (scipy's loop calling back into the objective) run beside it
    saturated = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_SATURATED, 288, seed=3)
    days = [saturated] + [_subject(seed, 288, THETA_TRUE, gap=seed == 2, empty=False) for seed in range(3)]
    model = aqf.Drcm4()
    calls = [partial(aqf.identify, model, z, THETA0, optimizer=opt) for z in days for opt in OPTIMIZERS["aqf"]]
    calls += [partial(aqf.identify, model, z, THETA0, method="mle", optimizer="gradient") for z in days[:2]]
    lockstep, alone = run_in_lockstep(calls), _one_by_one(calls)
    _assert_outcomes_equal(lockstep, alone)
    assert alone[0][1].scale_calibrated


class _Stop(RuntimeError):
    """Raised by a callback: it propagates out of identify (the optimizers catch only
    numerical errors)."""


def _recording_callback(log: list, stop_at: int | None = None):
    def callback(theta, value):
        log.append((theta.copy(), value))
        if stop_at is not None and len(log) == stop_at:
            raise _Stop(f"stopped at pass {stop_at}")

    return callback


def test_callbacks_and_an_exception_inside_a_pass_belong_to_their_subject():
    model = aqf.Drcm4()
    days = [_subject(seed, 288, THETA_TRUE, gap=False, empty=False) for seed in range(4)]
    stops = [None, 3, None, 1]  # subjects 1 and 3 raise from the callback of their 3rd / 1st full pass
    outcomes = {}
    for path, run in (("lockstep", run_in_lockstep), ("alone", _one_by_one)):
        logs = [[] for _ in days]
        calls = [
            partial(aqf.identify, model, z, callback=_recording_callback(log, stop)) for z, log, stop in zip(days, logs, stops)
        ]
        outcomes[path] = (run(calls), logs)
    (lockstep, logs), (alone, logs_alone) = outcomes["lockstep"], outcomes["alone"]
    _assert_outcomes_equal(lockstep, alone)
    assert [s for s, _ in lockstep] == ["ok", "error", "ok", "error"]
    for log, log_alone in zip(logs, logs_alone):
        assert len(log) == len(log_alone)
        for (theta, value), (theta_alone, value_alone) in zip(log, log_alone):
            assert np.array_equal(theta, theta_alone) and value == value_alone


def test_evaluate_many_is_the_loop_over_evaluate():
    model = aqf.Drcm4()
    problems = [aqf.prepare(model, _subject(seed, 288, THETA_TRUE, gap=seed == 1, empty=False)) for seed in range(3)]
    U = [np.log(THETA_TRUE) + 0.1 * k for k in range(3)]
    many = [Objective(p, "aqf", 0) for p in problems]
    alone = [Objective(p, "aqf", 0) for p in problems]
    evaluations = evaluate_many(many, U)
    for ev, obj, obj_alone, u in zip(evaluations, many, alone, U):
        ev_alone = obj_alone.evaluate(u)
        assert ev.value == ev_alone.value and np.array_equal(ev.jac_theta, ev_alone.jac_theta)
        assert obj.n_evaluations == obj_alone.n_evaluations == 1
        assert obj.evaluate(u) is ev  # memoised: no second pass
        assert obj.n_evaluations == 1
    # when the second one's pass raises (its callback), the first is evaluated, the third untouched
    raising = [Objective(p, "aqf", 0) for p in problems]
    raising[1].callback = _recording_callback([], stop_at=1)
    with pytest.raises(_Stop):
        evaluate_many(raising, U)
    assert [obj.n_evaluations for obj in raising] == [1, 1, 0]


def test_identify_many_lockstep_and_one_by_one_workers_agree():
    model = aqf.Drcm4(R="estimate")
    days = [_subject(seed, N, THETA_TRUE, gap=seed % 2 == 0, empty=seed == 4) for seed, N in enumerate([288, 144] * 3)]
    a = aqf.identify_many(model, days, method="mle", n_jobs=2, chunksize=3, errors="return")
    b = aqf.identify_many(model, days, method="mle", n_jobs=2, chunksize=3, errors="return", lockstep=False)
    _assert_outcomes_equal(
        [("error" if isinstance(x, Exception) else "ok", x) for x in a],
        [("error" if isinstance(x, Exception) else "ok", x) for x in b],
    )


def test_a_batched_call_that_raises_before_any_pass_lets_each_subject_make_its_own(monkeypatch):
    # a compiled evaluate_many or lockstep_values may refuse a batch before touching any
    # objective: every subject then makes its own pass, and the fits are unchanged
    from aqf import _lockstep_driver

    def refuse(*args, **kwargs):
        raise ValueError("batch refused")

    model = aqf.Drcm4()
    days = [_subject(seed, 288, THETA_TRUE, gap=seed == 1, empty=False) for seed in range(3)]
    calls = [partial(aqf.identify, model, z) for z in days]
    alone = _one_by_one(calls)
    monkeypatch.setattr(_lockstep_driver, "evaluate_many", refuse)
    monkeypatch.setattr(_lockstep_driver, "lockstep_values", refuse)
    _assert_outcomes_equal(run_in_lockstep(calls), alone)


#: The most lanes one subject's first search round has (theta0, the moment estimate and four
#: grid cells; two more moment candidates with R estimated: docs/performance.md).
_MOST_FIRST_ROUND_LANES = 8


def test_subjects_of_one_length_share_calls_and_lengths_do_not_mix(monkeypatch):
    from aqf import _lockstep, _lockstep_driver

    lanes_calls, full_calls = [], []

    def record_lanes(systems, z_lanes, rows, **options):
        lanes_calls.append((len(systems), z_lanes.shape[1]))
        return _lockstep.lockstep_values(systems, z_lanes, rows, **options)

    def record_full(objectives, U):
        full_calls.append([obj.problem.z.shape for obj in objectives])
        return evaluate_many(objectives, U)

    monkeypatch.setattr(_lockstep_driver, "lockstep_values", record_lanes)
    monkeypatch.setattr(_lockstep_driver, "evaluate_many", record_full)
    model = aqf.Drcm4()
    days = [_subject(seed, N, THETA_TRUE, gap=False, empty=False) for seed, N in enumerate([288, 144] * 3)]
    run_in_lockstep([partial(aqf.identify, model, z) for z in days])
    first_round = lanes_calls[:2]  # the first search round of every subject: one call per length
    assert sorted(N for _, N in first_round) == [144, 288]
    assert all(lanes > _MOST_FIRST_ROUND_LANES for lanes, _ in first_round)  # three subjects' lanes each
    assert all(len(set(shapes)) == 1 for shapes in full_calls)
    assert max(len(shapes) for shapes in full_calls) == 3  # the three subjects of a length together
