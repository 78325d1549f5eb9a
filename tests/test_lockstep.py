"""The lockstep value-only passes (aqf._lockstep) against the one-by-one path.

Two claims, each tested where the inputs vary (hypothesis over theta, N, gaps, priors,
the objective):

- bit for bit: a lane's filter is the one-by-one kernel's, so its value equals, exactly,
  the same reduction written out here in Python over the outputs of
  ``aqf._kernels.ud_filter_fast`` (W*, then the sums in sample order);
- to rounding: a lane's value equals ``Objective.value_only`` (numpy reductions) within
  VALUE_RTOL, and inf where it is inf; the start search of ``identify`` and the whole fit
  are the same as with the one-by-one search.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import aqf
from aqf import _kernels, _lockstep, backend
from aqf.functional import CONDITION_WEIGHT, prepare
from aqf.objective import Objective
from aqf.observability import observability_indices, observability_structure
from reference.systems import random_family, simulate_system

VALUE_RTOL = _lockstep.VALUE_RTOL
_LOG_2PI = math.log(2.0 * math.pi)


@pytest.fixture(scope="module", autouse=True)
def _warm():
    aqf.warmup()


def _series(seed, N, gaps):
    z = aqf.simulate(aqf.Drcm4(u_star=36.0), (0.01, 0.3), N, seed=seed)
    for a, b in gaps:
        z[a:b] = np.nan
    return z


def _python_value(kind, S, z, rows, burn_in, run):
    """The lane's value from a one-by-one filter pass, the kernel's sums in the kernel's order."""
    N, m = z.shape
    n = S.n
    W = np.empty((len(rows), n))
    for r, (j, k) in enumerate(rows):
        for c in range(n):
            if k == 0:
                W[r, c] = S.H[j, c]
            else:
                acc = 0.0
                for e in range(n):
                    acc += float(W[r - 1, e]) * float(S.Phi[e, c])
                W[r, c] = acc
    n_obs, ll, ratio = 0, 0.0, 0.0
    for t in range(N):
        for j in range(m):
            bb = float(run.b[t, j])
            if math.isfinite(bb):
                D = float(run.d_B[t, j])
                n_obs += 1
                ll += _LOG_2PI + math.log(D) + D * bb * bb
                ratio += D * (bb * bb)
    if kind == "mle":
        return 0.5 * ll / n_obs
    s = max(k for _, k in rows) + 1
    ss, present = 0.0, 0
    for t in range(burn_in, N - s + 1):
        for r, (j, k) in enumerate(rows):
            acc = 0.0
            for c in range(n):
                acc += float(run.g[t, c]) * float(W[r, c])
            e = float(z[t + k, j]) - acc
            if math.isfinite(e):
                present += 1
                ss += e * e
    v = ss / (2.0 * (present / len(rows)))
    if kind == "aqf+condition":
        cval = CONDITION_WEIGHT * math.log(ratio / n_obs)
        v += 0.5 * cval * cval
    return v


_THETAS = st.lists(
    st.tuples(st.floats(math.log(1e-5), math.log(0.9)), st.floats(math.log(1e-3), math.log(8.0))),
    min_size=1, max_size=9,
)  # fmt: skip


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    N=st.integers(8, 400),
    gap_start=st.integers(0, 400),
    gap_len=st.integers(0, 60),
    head_gap=st.booleans(),
    prior=st.sampled_from(["paper", "auto", "diffuse"]),
    kind=st.sampled_from(["aqf", "aqf+condition", "mle"]),
    burn_in=st.integers(0, 3),
    log_thetas=_THETAS,
)
def test_each_lane_is_the_one_by_one_pass_bit_for_bit(seed, N, gap_start, gap_len, head_gap, prior, kind, burn_in, log_thetas):
    gaps = [(gap_start, gap_start + gap_len)] + ([(0, 2)] if head_gap else [])
    z = _series(seed, N, gaps)
    if np.isfinite(z).sum() < 10:
        return
    noisy = kind == "aqf+condition"
    model = aqf.Drcm4(u_star=36.0, prior=prior, R="estimate" if noisy else aqf.models.drcm4.R_PAPER)
    pb = prepare(model, z, purpose="likelihood" if kind == "mle" else "aqf")
    thetas = [np.exp(np.r_[lt, [0.02] if noisy else []]) for lt in log_thetas]
    systems = [pb.model.system(t) for t in thetas]
    # every lane its own series: the missing pattern of lane l drops its first l samples too
    lanes = np.stack([pb.z] * len(systems))
    for l in range(len(systems)):
        lanes[l, :l] = np.nan
    values, W = _lockstep.lockstep_values(systems, lanes, pb.structure.rows, objective=kind, burn_in=burn_in)
    assert values.shape == (len(systems),) and W.shape == (len(systems), 4, 4)
    for l, S in enumerate(systems):
        run = _kernels.ud_filter_fast(S, lanes[l], sensitivities=False)
        expected = _python_value(kind, S, lanes[l], pb.structure.rows, burn_in, run)
        assert values[l] == expected or (np.isnan(values[l]) and np.isnan(expected)), (l, values[l], expected)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    N=st.integers(8, 300),
    gap_start=st.integers(0, 300),
    gap_len=st.integers(0, 50),
    method=st.sampled_from(["aqf", "mle"]),
    noisy=st.booleans(),
    burn_in=st.integers(0, 2),
    log_thetas=_THETAS,
)
def test_values_only_equals_value_only(seed, N, gap_start, gap_len, method, noisy, burn_in, log_thetas):
    z = _series(seed, N, [(gap_start, gap_start + gap_len)])
    if np.isfinite(z).sum() < 10:
        return
    model = aqf.Drcm4(R="estimate") if noisy else aqf.Drcm4()
    pb = prepare(model, z, purpose="likelihood" if method == "mle" else "aqf")
    U = np.array([np.r_[lt, [math.log(0.02)] if noisy else []] for lt in log_thetas])
    obj = Objective(pb, method, burn_in)
    lock = obj.values_only(U)
    assert obj.n_evaluations == obj.n_value_evaluations == len(U)
    one = np.array([obj.value_only(u) for u in U])
    assert np.array_equal(np.isinf(lock), np.isinf(one))
    fin = np.isfinite(one)
    assert np.all(np.abs(lock[fin] - one[fin]) <= VALUE_RTOL * np.abs(one[fin]))


@numba.njit(error_model="numpy")
def _scalar_lanes_411(objective, Phi, Gamma, H, Q, R, x0bar, Pi0, z, rows_j, rows_k, burn_in, weight, W, out):
    """The 4dDRCM lanes one after another through aqf._kernels._filter_core (constant sizes)."""
    _lockstep._lanes(4, 1, 1, objective, Phi, Gamma, H, Q, R, x0bar, Pi0, z, rows_j, rows_k, burn_in, weight, W, out)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    N=st.integers(8, 300),
    gap_len=st.integers(0, 40),
    kind=st.sampled_from(["aqf", "aqf+condition", "mle"]),
    log_thetas=_THETAS,
    bad_lane=st.integers(0, 9),
)
def test_vector_lanes_equal_scalar_lanes_bit_for_bit(seed, N, gap_len, kind, log_thetas, bad_lane):
    """The vectorised 4dDRCM kernel (blocks of aqf._vector.WIDTH lanes) against the same lanes
    one after another through the scalar filter: every value and W* equal bit for bit, with
    lanes of different missing patterns in one block, idle lanes in the last block and a
    lane whose R is not positive (it fails; its block neighbours do not change)."""
    z = _series(seed, N, [(N // 3, N // 3 + gap_len)])
    if np.isfinite(z).sum() < 10:
        return
    noisy = kind == "aqf+condition"
    model = aqf.Drcm4(u_star=36.0, R="estimate" if noisy else aqf.models.drcm4.R_PAPER)
    pb = prepare(model, z, purpose="likelihood" if kind == "mle" else "aqf")
    systems = [pb.model.system(np.exp(np.r_[lt, [0.02] if noisy else []])) for lt in log_thetas]
    mats = [_lockstep._stack([getattr(S, k) for S in systems]) for k in ("Phi", "Gamma", "H", "Q", "R", "x0bar", "Pi0")]
    if bad_lane < len(systems):
        mats[4][bad_lane] = -1.0  # R
    lanes = np.stack([pb.z] * len(systems))
    for l in range(len(systems)):
        lanes[l, : 2 * l] = np.nan
    rows_j, rows_k, _ = _kernels._rows_arrays(pb.structure.rows)
    out = {}
    for name, kernel in (("vector", _lockstep._lanes_411), ("scalar", _scalar_lanes_411)):
        W, values = np.zeros((len(systems), 4, 4)), np.empty(len(systems))
        kernel(_lockstep.OBJECTIVES[kind], *mats, lanes, rows_j, rows_k, 1, CONDITION_WEIGHT, W, values)
        out[name] = values, W
    assert np.array_equal(out["vector"][0], out["scalar"][0], equal_nan=True)
    assert np.array_equal(out["vector"][1], out["scalar"][1])
    if bad_lane < len(systems):
        assert np.isnan(out["vector"][0][bad_lane])


def test_failed_lanes_are_inf_like_value_only():
    """Outside the domain, unobservable (lambda tau so small that d = exp(-lambda tau) is 1: x3 and x4 alike)
    and a non-positive R give inf in the lockstep call as one by one; the others are finite."""
    z = _series(1, 288, [(50, 60)])
    pb = prepare(aqf.Drcm4(R="estimate"), z)
    U = np.log([[0.01, 0.3, 0.02], [1e-300, 0.3, 0.02], [0.02, 0.2, 0.01]])
    U = np.vstack([U, [[np.log(0.01), np.log(0.3), -np.inf]]])  # R = 0
    obj = Objective(pb, "aqf", 0)
    lock = obj.values_only(U)
    one = np.array([obj.value_only(u) for u in U])
    assert np.array_equal(np.isinf(lock), np.isinf(one)) and np.isinf(one[[1, 3]]).all()
    assert np.all(np.abs(lock[[0, 2]] - one[[0, 2]]) <= VALUE_RTOL * one[[0, 2]])


def test_other_sizes_and_families():
    """The generic-size kernel (a random 3-state, 2-output family) is the one-by-one pass
    bit for bit; another model family (aqf.Drcm) through values_only equals value_only."""
    rng = np.random.default_rng(5)
    S = random_family(rng, 3, 2, 2, 2).system(np.array([0.1, -0.2]))
    z = simulate_system(rng, S, 60)
    z[10:14] = np.nan
    structure = observability_structure(observability_indices(S.Phi, S.H))
    values, _ = _lockstep.lockstep_values([S, S], np.stack([z, z]), structure.rows, objective="aqf")
    run = _kernels.ud_filter_fast(S, z, sensitivities=False)
    assert values[0] == values[1] == _python_value("aqf", S, z, structure.rows, 0, run)
    model = aqf.Drcm(harmonics=1)
    zp = _series(4, 100, [(5, 9)])
    obj = Objective(prepare(model, zp), "aqf", 0)
    U = np.log([[0.01, 0.3], [0.05, 0.2]])
    assert np.all(np.abs(obj.values_only(U) - [obj.value_only(u) for u in U]) <= VALUE_RTOL * obj.values_only(U))


@pytest.mark.parametrize("method", ["aqf", "mle"])
def test_identify_with_the_lockstep_search_equals_the_one_by_one_search(method, monkeypatch):
    """The same start for every seed, hence the same fit bit for bit (the local stage is
    the same code from the same start)."""
    model = aqf.Drcm4()
    series = [_series(s, 288, [(40 + s, 60 + 2 * s)]) for s in range(6)]
    lock = [aqf.identify(model, z, method=method) for z in series]
    monkeypatch.setattr(Objective, "values_only", lambda self, U: np.array([self.value_only(u) for u in U]))
    one = [aqf.identify(model, z, method=method) for z in series]
    for a, b in zip(lock, one):
        assert np.array_equal(a.start, b.start)
        assert np.array_equal(a.theta, b.theta) and a.n_evaluations == b.n_evaluations
        assert a.n_search_evaluations == b.n_search_evaluations
        assert 6 <= a.n_search_evaluations < 14  # theta0 and the plan's first round, then its descent


def test_reference_backend_searches_one_by_one():
    z = _series(2, 288, [])
    obj = Objective(prepare(aqf.Drcm4(), z), "aqf", 0)
    U = np.log([[0.01, 0.3], [0.1, 1.0]])
    with backend.use_reference():
        ref = obj.values_only(U)
    assert np.all(np.abs(obj.values_only(U) - ref) <= 1e-11 * ref)  # numpy filter vs kernel: RTOL of test_kernels
