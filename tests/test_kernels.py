"""The compiled kernels (aqf._kernels) against the numpy reference (aqf.udfilter.ud_filter,
aqf.functional.window_residuals_reference), and the one switch between them (aqf.backend).

Every field of the UDFilterRun, the likelihood and the AQF residuals must agree to a few
hundred ulps relative to the norm of each array (RTOL_EXACT_ALGEBRA): the kernel performs
the same operations as the reference, only the order of some sums differs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import aqf
from aqf import _kernels, backend, functional
from aqf.errors import InputError, NotPositiveDefiniteError
from aqf.functional import loglikelihood_from_run, prepare, residuals_from_run, window_residuals_reference
from aqf.udfilter import ud_filter
from reference.systems import random_family, simulate_system
from tolerances import RTOL_EXACT_ALGEBRA

# Derivative arrays sum terms of both signs at every MWGS-derivative step. Measured on
# the 4dDRCM (kernel vs reference, relative to the norm of each array): <= 1e-12 at the
# truth (0.01, 0.3) and at (0.9, 5); at theta0 = (1e-4, 1e-4), where dg/dsigma is a small
# difference of large terms and cond(W) ~ 1e8, dg up to 9e-11 and deps up to 1.4e-10.
# Both are float64 roundings of the same formulas (RTOL_FD_THETA0 documents the same
# noise floor), so derivatives are compared to 1e-9, values to RTOL_EXACT_ALGEBRA.
RTOL_DERIV = 1e-9
_DERIV_FIELDS = ("dg", "db", "dd_B")


def _close(name, a, b, rtol):
    if a is None or b is None:
        assert a is None and b is None, name
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, name
    fa, fb = np.isfinite(a), np.isfinite(b)
    assert np.array_equal(fa, fb), f"{name}: NaN pattern differs"
    if not fa.any():
        return
    scale = max(np.max(np.abs(a[fa])), 1e-300)
    err = np.max(np.abs(a[fa] - b[fb])) / scale
    assert err <= rtol, f"{name}: relative difference {err:.3g} > {rtol:g}"


def assert_runs_equal(ref, fast):
    for name in ref._fields:
        rtol = RTOL_DERIV if name in _DERIV_FIELDS else RTOL_EXACT_ALGEBRA
        _close(name, getattr(ref, name), getattr(fast, name), rtol)


def _drcm4_series(seed, N, gaps):
    model = aqf.Drcm4(u_star=36.0)
    z = aqf.simulate(model, (0.01, 0.3), N, seed=seed)
    for a, b in gaps:
        z[a:b] = np.nan
    return model, z


@pytest.fixture(scope="module", autouse=True)
def _warm():
    aqf.warmup()


# ---------------------------------------------------------------------------------------
# 4dDRCM (the specialised kernels)
# ---------------------------------------------------------------------------------------
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    log_lam=st.floats(np.log(1e-4), np.log(0.5)),
    log_sig=st.floats(np.log(1e-3), np.log(3.0)),
    gap_start=st.integers(0, 100),
    gap_len=st.integers(0, 40),
    head_gap=st.booleans(),
    prior=st.sampled_from(["paper", "auto", "diffuse"]),
)
def test_drcm4_kernel_equals_reference(seed, log_lam, log_sig, gap_start, gap_len, head_gap, prior):
    gaps = [(gap_start, gap_start + gap_len)]
    if head_gap:
        gaps.append((0, 3))
    model, z = _drcm4_series(seed, 120, gaps)
    if prior != "paper":
        model = aqf.Drcm4(u_star=36.0, prior=prior)
    pb = prepare(model, z)
    S = pb.model.system(np.exp([log_lam, log_sig]))
    for sens in (True, False):
        ref = ud_filter(S, pb.z, sensitivities=sens)
        fast = _kernels.ud_filter_fast(S, pb.z, sensitivities=sens)
        assert_runs_equal(ref, fast)


def test_drcm4_at_theta0_and_likelihood_and_aqf():
    model, z = _drcm4_series(7, 300, [(0, 1), (100, 130), (299, 300)])
    pb = prepare(model, z)
    for theta in (np.array([1e-4, 1e-4]), np.array([0.01, 0.3]), np.array([0.9, 5.0])):
        S = pb.model.system(theta)
        ref = ud_filter(S, pb.z)
        fast = _kernels.ud_filter_fast(S, pb.z)
        assert_runs_equal(ref, fast)
        ll_r, ll_f = loglikelihood_from_run(ref), loglikelihood_from_run(fast)
        assert ll_f.n_obs == ll_r.n_obs
        assert abs(ll_f.value - ll_r.value) <= RTOL_EXACT_ALGEBRA * abs(ll_r.value)
        np.testing.assert_allclose(ll_f.gradient, ll_r.gradient, rtol=RTOL_DERIV, atol=0)
        for burn_in in (0, 5):
            with backend.use_reference():
                a = residuals_from_run(pb, S, ref, burn_in=burn_in)  # numpy assembly
            b = residuals_from_run(pb, S, fast, burn_in=burn_in)  # compiled assembly
            assert a.n_windows == b.n_windows
            _close("eps", a.eps, b.eps, 1e-11)  # eps = zwin - W g: cond(W) up to ~1e8
            _close("deps", a.deps, b.deps, RTOL_DERIV)


def test_public_functions_use_the_kernel():
    """aqf.loglikelihood / aqf_value_and_gradient / aqf_residuals equal the numpy path."""
    model, z = _drcm4_series(3, 288, [(10, 20)])
    theta = np.array([0.02, 0.25])
    fast_ll = aqf.loglikelihood(model, theta, z)
    fast_j = aqf.aqf_value_and_gradient(model, theta, z)
    fast_r = aqf.aqf_residuals(model, theta, z, jacobian=False, burn_in=3)
    with backend.use_reference():
        ref_ll = aqf.loglikelihood(model, theta, z)
        ref_j = aqf.aqf_value_and_gradient(model, theta, z)
        ref_r = aqf.aqf_residuals(model, theta, z, jacobian=False, burn_in=3)
    assert ref_r.deps is None and fast_r.deps is None and ref_r.n_windows == fast_r.n_windows
    _close("eps", ref_r.eps, fast_r.eps, 1e-11)
    assert abs(fast_ll.value - ref_ll.value) <= RTOL_EXACT_ALGEBRA * abs(ref_ll.value)
    np.testing.assert_allclose(fast_ll.gradient, ref_ll.gradient, rtol=RTOL_DERIV)
    assert abs(fast_j[0] - ref_j[0]) <= 1e-11 * abs(ref_j[0])
    np.testing.assert_allclose(fast_j[1], ref_j[1], rtol=1e-9)


# ---------------------------------------------------------------------------------------
# Random LQG families (the generic kernel), all sizes
# ---------------------------------------------------------------------------------------
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 5),
    m=st.integers(1, 3),
    q=st.integers(1, 3),
    p=st.integers(1, 3),
    N=st.integers(1, 60),
    missing=st.sampled_from(["none", "rows", "head", "partial"]),
)
def test_random_system_kernel_equals_reference(seed, n, m, q, p, N, missing):
    rng = np.random.default_rng(seed)
    fam = random_family(rng, n, m, q, p)
    S = fam.system(0.1 * rng.standard_normal(p))
    z = simulate_system(rng, S, N)
    if missing == "rows":
        z[rng.random(N) < 0.3] = np.nan
    elif missing == "head":
        z[: max(1, N // 3)] = np.nan
    elif missing == "partial" and m > 1:
        z[rng.random((N, m)) < 0.2] = np.nan  # the kernel hands this to the reference
    assert _kernels.kernel_covers(z) == (missing != "partial" or m == 1 or np.all(np.isfinite(z) == np.isfinite(z[:, :1])))
    for sens in (True, False):
        ref = ud_filter(S, z, sensitivities=sens)
        fast = _kernels.ud_filter_fast(S, z, sensitivities=sens)
        assert_runs_equal(ref, fast)


def test_semidefinite_Q_and_errors_match_the_reference():
    rng = np.random.default_rng(11)
    fam = random_family(rng, 3, 2, 2, 2)
    S = fam.system(np.zeros(2))
    z = simulate_system(rng, S, 30)
    # Q singular (rank 1) is allowed
    v = rng.standard_normal(2)
    S1 = type(S)(**{**S.__dict__, "Q": np.outer(v, v), "dQ": np.zeros((2, 2, 2))})
    assert_runs_equal(ud_filter(S1, z), _kernels.ud_filter_fast(S1, z))
    # Pi0 not positive definite: the same error as the reference
    S2 = type(S)(**{**S.__dict__, "Pi0": -np.eye(3)})
    with pytest.raises(NotPositiveDefiniteError) as e_ref:
        ud_filter(S2, z)
    with pytest.raises(NotPositiveDefiniteError) as e_fast:
        _kernels.ud_filter_fast(S2, z)
    assert str(e_ref.value) == str(e_fast.value)
    S3 = type(S)(**{**S.__dict__, "R": np.zeros((2, 2))})
    with pytest.raises(NotPositiveDefiniteError):
        _kernels.ud_filter_fast(S3, z)


def test_warmup_is_cheap_once_compiled():
    from aqf.warmup import warmup

    assert aqf.warmup() >= 0.0
    assert aqf.warmup(all_sizes=True) >= 0.0
    assert "warmup" in aqf.__all__ and aqf.warmup is warmup


def test_a_smoothed_estimate_needs_no_kernel_beyond_the_warmup():
    """estimate(smooth=True) after aqf.warmup: no kernel compiles a further specialisation
    (a worker, and the image, would otherwise compile at its first job)."""
    from aqf import smoother

    aqf.warmup()
    kernels = (smoother._smoother_kernel, smoother._functional_variance_kernel, _kernels._filter_kernel_4112,
               _kernels._filter_kernel_411)
    before = [len(k.signatures) for k in kernels]
    z = aqf.simulate(aqf.Drcm4(tau=5.0, period=1440.0, R=0.125**2, u_star=36.0), theta=(0.01, 0.3), n=576, seed=3)
    z[100:110] = np.nan
    aqf.estimate(aqf.Drcm4(tau=5.0, period=1440.0, R=0.125**2), (0.01, 0.3), z, smooth=True, tau=5.0)
    assert [len(k.signatures) for k in kernels] == before


def test_a_fit_needs_no_kernel_beyond_the_warmup():
    """identify (both methods, a gap, R known and estimated) after aqf.warmup: the filter, the
    lockstep search and the observability check compile no further specialisation."""
    from aqf import _lockstep

    aqf.warmup()
    kernels = (_kernels._filter_kernel_4112, _kernels._filter_kernel_411, _kernels._staircase,
               _kernels._window_residuals, _lockstep._lanes_411, _lockstep._full_lanes_2, _lockstep._full_lanes_3)
    before = [len(k.signatures) for k in kernels]
    z = aqf.simulate(aqf.Drcm4(u_star=36.0), theta=(0.01, 0.3), n=288, seed=4)
    z[100:110] = np.nan
    for method in ("aqf", "mle"):
        aqf.identify(aqf.Drcm4(), z, method=method)
    aqf.identify(aqf.Drcm4(R="estimate"), z)
    assert [len(k.signatures) for k in kernels] == before


def test_cache_dir_fallback_when_nothing_is_writable(monkeypatch):
    """A read-only package dir and no writable user cache: the numba cache goes to the temp dir."""
    from numba.core import config

    monkeypatch.setattr(config, "CACHE_DIR", "")
    monkeypatch.setattr(_kernels, "_writable_dir", lambda path: False)
    _kernels._ensure_cache_dir()
    assert config.CACHE_DIR.startswith(__import__("tempfile").gettempdir())
    assert "aqf-numba-cache" in config.CACHE_DIR
    # an explicit NUMBA_CACHE_DIR is left alone
    monkeypatch.setattr(config, "CACHE_DIR", "/somewhere/else")
    _kernels._ensure_cache_dir()
    assert config.CACHE_DIR == "/somewhere/else"


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    indices=st.lists(st.integers(1, 3), min_size=1, max_size=3),
    p=st.integers(0, 2),
    N=st.integers(4, 40),
    burn_in=st.integers(0, 6),
)
def test_window_residuals_kernel_equals_reference(seed, indices, p, N, burn_in):
    """The compiled eq. 15 / 21 assembly for any observability structure (m outputs)."""
    from aqf.observability import observability_matrix, observability_structure

    rng = np.random.default_rng(seed)
    structure = observability_structure(tuple(indices))
    n, m = sum(indices), len(indices)
    if N < structure.s:
        return
    Phi, H = rng.standard_normal((n, n)), rng.standard_normal((m, n))
    dPhi, dH = rng.standard_normal((max(p, 1), n, n))[:p], rng.standard_normal((max(p, 1), m, n))[:p]
    z = rng.standard_normal((N, m))
    z[rng.random((N, m)) < 0.2] = np.nan
    g = rng.standard_normal((N + 1, n))
    dg = rng.standard_normal((p, N + 1, n)) if p else None
    W = observability_matrix(Phi, H, structure)
    S = type("S", (), {"Phi": Phi, "H": H, "dPhi": dPhi, "dH": dH})()
    eps, deps, present = _kernels.window_residuals(z, structure, g, dg, W, burn_in, system=S)
    eps_ref, deps_ref, present_ref = window_residuals_reference(z, structure, g, dg, W, burn_in, system=S)
    T = N - structure.s + 1
    assert eps.shape == (T, n) and present == present_ref
    _close("eps", eps_ref, eps, RTOL_EXACT_ALGEBRA)
    assert np.all(np.isnan(eps[:burn_in]))
    if p:
        assert deps.shape == (p, T, n)
        _close("deps", deps_ref, deps, RTOL_EXACT_ALGEBRA)
    else:
        assert deps is None and deps_ref is None


# ---------------------------------------------------------------------------------------
# The switch (aqf.backend)
# ---------------------------------------------------------------------------------------
def _forbid(monkeypatch, *targets):
    def boom(*args, **kwargs):
        raise AssertionError("the other backend ran")

    for module, name in targets:
        monkeypatch.setattr(module, name, boom)


class _process_wide:
    """set_backend for the block, then back to the kernels."""

    def __init__(self, name):
        self.name = name

    def __enter__(self):
        backend.set_backend(self.name)

    def __exit__(self, *exc):
        backend.set_backend("kernels")


def _sequential_aqf(res):
    """J and dJ of the residuals summed one term after another over the present components (t, then r)."""
    ss, grad = 0.0, [0.0] * res.deps.shape[0]
    for t, r in zip(*np.nonzero(np.isfinite(res.eps))):
        e = float(res.eps[t, r])
        ss += e * e
        for i in range(len(grad)):
            grad[i] += e * float(res.deps[i, t, r])
    return ss / (2.0 * res.n_windows), np.array(grad) / res.n_windows


def _sequential_loglikelihood(run):
    """log L and its gradient from a filter pass, the terms of loglikelihood_from_run summed one after another."""
    ll, grad, n_obs = 0.0, [0.0] * run.db.shape[0], 0
    for t in np.nonzero(np.isfinite(run.b[:, 0]))[0]:
        b, D = float(run.b[t, 0]), float(run.d_B[t, 0])
        n_obs += 1
        ll += functional._LOG_2PI + math.log(D) + D * b * b
        for i in range(len(grad)):
            db, dD = float(run.db[i, t, 0]), float(run.dd_B[i, t, 0])
            grad[i] += dD / D + 2.0 * D * b * db + b * b * dD
    return -0.5 * ll, -0.5 * np.array(grad), n_obs


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    log_lam=st.floats(np.log(1e-4), np.log(0.9)), log_sig=st.floats(np.log(1e-4), np.log(5.0)),
    gaps=st.booleans(), burn_in=st.integers(0, 8), noisy=st.booleans(), prior=st.sampled_from(["paper", "auto"]),
)
def test_one_call_public_pass_is_the_wrappers_summed_in_order(log_lam, log_sig, gaps, burn_in, noisy, prior):
    """aqf_value_and_gradient, aqf_value and loglikelihood of a 4dDRCM-size model run the
    filter, windows and sums in one compiled call (aqf._kernels.public_aqf_pass): the
    wrappers' eps, deps and innovations summed sequentially bit for bit, and the numpy
    (BLAS) sums of AqfResiduals and loglikelihood_from_run to the rounding of the sums."""
    model, z = _drcm4_series(11, 288, [(40, 60), (100, 102)] if gaps else [])
    model = aqf.Drcm4(u_star=36.0, prior=prior, R="estimate" if noisy else aqf.models.drcm4.R_PAPER)
    theta = np.exp([log_lam, log_sig] + ([np.log(0.02)] if noisy else []))
    res = aqf.aqf_residuals(model, theta, z, burn_in=burn_in)
    J, G = aqf.aqf_value_and_gradient(model, theta, z, burn_in=burn_in)
    Js, Gs = _sequential_aqf(res)
    assert J == Js and np.array_equal(G, Gs)
    assert aqf.aqf_value(model, theta, z, burn_in=burn_in) == J
    Jn, Gn = res.value_and_gradient()
    e, de = res._present()
    assert abs(J - Jn) <= RTOL_EXACT_ALGEBRA * Jn
    assert np.all(np.abs(G - Gn) <= RTOL_EXACT_ALGEBRA * np.array([np.abs(e * d).sum() for d in de]) / res.n_windows)

    ll = aqf.loglikelihood(model, theta, z)
    problem = functional._as_problem(model, z, purpose="likelihood")
    run = _kernels.ud_filter_fast(problem.model.system(theta), problem.z)
    value, grad, n_obs = _sequential_loglikelihood(run)
    assert ll.value == value and np.array_equal(ll.gradient, grad) and ll.n_obs == n_obs
    assert aqf.loglikelihood(model, theta, z, gradient=False) == (value, None, n_obs)
    ref = loglikelihood_from_run(run)
    terms = np.abs(functional._LOG_2PI + np.log(run.d_B)) + run.d_B * run.b**2
    assert abs(ll.value - ref.value) <= RTOL_EXACT_ALGEBRA * 0.5 * np.nansum(terms)
    scale = [np.nansum(np.abs(dD / run.d_B) + np.abs(2.0 * run.d_B * run.b * db) + np.abs(run.b**2 * dD))
             for db, dD in zip(run.db, run.dd_B)]  # fmt: skip
    assert np.all(np.abs(ll.gradient - ref.gradient) <= RTOL_EXACT_ALGEBRA * 0.5 * np.array(scale))


def test_the_public_calls_need_no_kernel_beyond_the_warmup():
    aqf.warmup()
    kernels = (_kernels._public_aqf_pass, _kernels._public_loglikelihood_pass)
    before = [len(k.signatures) for k in kernels]
    model, z = _drcm4_series(4, 200, [(30, 35)])
    for m, theta in ((model, (0.01, 0.3)), (aqf.Drcm4(R="estimate"), (0.01, 0.3, 0.02))):
        aqf.aqf_value_and_gradient(m, theta, z, burn_in=2)
        aqf.aqf_value(m, theta, z)
        aqf.loglikelihood(m, theta, z)
        aqf.loglikelihood(m, theta, z, gradient=False)
    assert [len(k.signatures) for k in kernels] == before


_KERNEL_FUNCTIONS = ((_kernels, "ud_filter_fast"), (_kernels, "window_residuals"))
_REFERENCE_FUNCTIONS = ((functional, "ud_filter"), (functional, "window_residuals_reference"))


@pytest.mark.parametrize("how", ["context", "process"])
def test_reference_backend_runs_no_kernel(monkeypatch, how):
    """Under the reference, every filter pass and window assembly (the AQF, the
    likelihood, identify, estimate) stays in numpy."""
    model, z = _drcm4_series(5, 144, [(30, 40)])
    _forbid(monkeypatch, *_KERNEL_FUNCTIONS)
    with backend.use_reference() if how == "context" else _process_wide("reference"):
        assert backend.get_backend() == "reference"
        aqf.aqf_value_and_gradient(model, (0.01, 0.3), z)
        aqf.loglikelihood(model, (0.01, 0.3), z)
        fit = aqf.identify(model, z, (1e-4, 1e-4), method="aqf")
        aqf.estimate(model, fit.theta, z)
    assert backend.get_backend() == "kernels"


def test_kernel_backend_runs_no_reference(monkeypatch):
    model, z = _drcm4_series(5, 144, [(30, 40)])
    _forbid(monkeypatch, *_REFERENCE_FUNCTIONS)
    assert backend.get_backend() == "kernels"  # the default
    aqf.aqf_value_and_gradient(model, (0.01, 0.3), z)
    aqf.loglikelihood(model, (0.01, 0.3), z)


def test_switch_restores_on_error_nests_and_stays_in_its_thread():
    import threading

    with pytest.raises(RuntimeError):
        with backend.use_reference():
            raise RuntimeError
    assert backend.get_backend() == "kernels"
    seen = []
    with backend.use_reference():
        with backend.use_backend("kernels"):
            assert backend.get_backend() == "kernels"
        assert backend.uses_reference()
        other = threading.Thread(target=lambda: seen.append(backend.get_backend()))
        other.start()
        other.join()
    assert seen == ["kernels"]  # another thread keeps the process-wide default


@pytest.mark.parametrize("call", [backend.set_backend, lambda name: backend.use_backend(name).__enter__()])
def test_unknown_backend_is_an_input_error(call):
    with pytest.raises(InputError) as e:
        call("cuda")
    assert e.value.field == "backend" and "reference" in str(e.value)
    assert backend.get_backend() == "kernels"
