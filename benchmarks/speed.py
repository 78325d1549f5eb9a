"""Target lines of one subject's calls: the public value/gradient, a fit, cost in N, memory.

    python -m benchmarks.run --check

Each ratio is measured side by side (:func:`side_by_side`: the repetitions of both sides
interleave, the best of each is kept), so a load that comes and goes inflates both, and
in CPU seconds of the calling thread (``time.thread_time``), which other processes on a
shared machine inflate less than the wall clock (every side runs in this one thread:
BLAS is limited to one thread by the benchmark).
"""

from __future__ import annotations

import gc
import time
import tracemalloc

import numpy as np

import aqf
from aqf import _kernels

from .check import Settings, Target, at_most, fmt_t

THETA_TRUE = np.array([0.01, 0.3])
THETA0 = (1e-4, 1e-4)
SEED = 20260101
#: statsmodels' default L-BFGS is unbounded and walks into lambda < 0 (NaN likelihood)
#: even from the truth; the same bounds as aqf's default_bounds() keep it in the domain.
SM_BOUNDS = [(1e-6, 1.0), (1e-6, 10.0)]


def side_by_side(fns, *, min_time: float, repeats: int) -> list[float]:
    """Best mean CPU time per call of each of ``fns``, their timing loops interleaved."""
    loops = []
    for fn in fns:
        fn()
        t0 = time.thread_time()
        fn()
        loops.append(max(1, int(min_time / max(time.thread_time() - t0, 1e-7))))
    best = [float("inf")] * len(fns)
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            gc.collect()
            t0 = time.thread_time()
            for _ in range(loops[k]):
                fn()
            best[k] = min(best[k], (time.thread_time() - t0) / loops[k])
    return best


def raw_kernel(model, theta, z):
    """The compiled work of one AQF value+gradient pass and nothing else: the 4dDRCM
    filter kernel with sensitivities and the window-residual kernel, on arrays built once."""
    problem = aqf.prepare(model, z)
    S = problem.model.system(np.asarray(theta, dtype=float))
    f64 = _kernels._f64
    mats = tuple(f64(a) for a in (
        S.Phi, S.Gamma, S.H, S.Q, S.R, S.x0bar, S.Pi0, S.dPhi, S.dGamma, S.dH, S.dQ, S.dR, S.dx0bar, S.dPi0,
    ))
    zc = f64(problem.z)
    N, n, p = zc.shape[0], 4, S.p
    outs = (
        np.empty((N + 1, n)), np.empty((N + 1, n, n)), np.empty((N + 1, n)), np.empty((N, 1)), np.empty((N, 1)),
        np.empty((N, 1, 1)), np.empty((p, N + 1, n)), np.empty((p, N, 1)), np.empty((p, N, 1)),
    )
    rows_j, rows_k, s = _kernels._rows_arrays(problem.structure.rows)
    T = N - s + 1
    W = aqf.observability.observability_matrix(S.Phi, S.H, problem.structure)
    dW = np.empty((p, n, n))
    eps, deps = np.empty((T, n)), np.empty((p, T, n))
    g, dg = outs[0], outs[6]

    def run():
        _kernels._filter_kernel_4112(*mats, zc, *outs)
        _kernels._observability_derivative(mats[0], W, mats[7], mats[9], rows_j, rows_k, dW)
        _kernels._window_residuals(zc, rows_j, rows_k, g, dg, W, dW, 0, eps, deps)

    return run


def _one_subject(settings: Settings) -> list[Target]:
    from .run import statsmodels_peer

    model = aqf.Drcm4(u_star=36.0)
    z = aqf.simulate(model, THETA_TRUE, 288, seed=SEED)
    theta = THETA_TRUE.copy()
    mod = statsmodels_peer(aqf.prepare(model, z))
    kw = dict(min_time=settings.min_time, repeats=settings.repeats)
    t_pub, t_raw, t_sm, t_ll = side_by_side(
        [
            lambda: aqf.aqf_value_and_gradient(model, theta, z),
            raw_kernel(model, theta, z),
            lambda: mod.loglike(theta),
            lambda: aqf.loglikelihood(model, theta, z),
        ],
        **kw,
    )
    fit = aqf.identify(model, z, THETA0)
    res_sm = mod.fit(start_params=THETA_TRUE, disp=False, bounds=SM_BOUNDS)
    t_fit, t_sm_fit = side_by_side(
        [
            lambda: aqf.identify(model, z, THETA0),
            lambda: mod.fit(start_params=THETA_TRUE, disp=False, bounds=SM_BOUNDS),
        ],
        min_time=settings.min_time, repeats=max(3, settings.repeats // 2),
    )
    return [
        at_most(
            "public aqf_value_and_gradient / sm loglike (value only), N = 288", t_pub / t_sm, 0.8,
            f"{fmt_t(t_pub)} vs {fmt_t(t_sm)}; aqf_value_and_gradient(model, theta, z)",
        ),
        at_most(
            "public aqf_value_and_gradient / raw kernel, N = 288", t_pub / t_raw, 1.1,
            f"{fmt_t(t_pub)} vs {fmt_t(t_raw)} (filter + window kernels on prebuilt arrays)",
        ),
        at_most(
            "public loglikelihood (value+gradient) / sm loglike (value only), N = 288", t_ll / t_sm, 0.8,
            f"{fmt_t(t_ll)} vs {fmt_t(t_sm)}",
        ),
        at_most(
            "AQF fit from theta0 / sm fit() from the truth, N = 288", t_fit / t_sm_fit, 1 / 6,
            f"{fmt_t(t_fit)} ({fit.n_evaluations} passes, {fit.n_search_evaluations} search) vs "
            f"{fmt_t(t_sm_fit)} ({res_sm.mle_retvals.get('fcalls', '?')} loglike calls); limit 1/6",
        ),
    ]


def _scaling(settings: Settings) -> list[Target]:
    """Per-sample cost at 30 days against 1 day, and the peak memory of a fit."""
    model = aqf.Drcm4(u_star=36.0)
    zs = {days: aqf.simulate(model, THETA_TRUE, 288 * days, seed=SEED + 7) for days in (1, 30)}
    kw = dict(min_time=settings.min_time, repeats=settings.repeats)
    t_vg = dict(zip(zs, side_by_side([lambda z=z: aqf.aqf_value_and_gradient(model, THETA_TRUE, z) for z in zs.values()], **kw)))
    fits = {d: aqf.identify(model, z, THETA0) for d, z in zs.items()}
    t_fit = dict(zip(zs, side_by_side(
        [lambda z=z: aqf.identify(model, z, THETA0) for z in zs.values()],
        min_time=settings.min_time, repeats=max(2, settings.repeats // 2),
    )))
    per_pass = {d: t_fit[d] / (fits[d].n_evaluations * 288 * d) for d in zs}
    gc.collect()
    tracemalloc.start()
    aqf.identify(model, zs[30], THETA0)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    N30 = 288 * 30
    return [
        at_most(
            "value+gradient per sample, 30 days / 1 day", (t_vg[30] / N30) / (t_vg[1] / 288), 1.3,
            f"{t_vg[30] / N30 * 1e6:.2f} us vs {t_vg[1] / 288 * 1e6:.2f} us per sample",
        ),
        at_most(
            "AQF fit per sample and pass, 30 days / 1 day", per_pass[30] / per_pass[1], 1.3,
            f"{fmt_t(t_fit[30])} ({fits[30].n_evaluations} passes) vs {fmt_t(t_fit[1])} ({fits[1].n_evaluations} passes)",
        ),
        at_most(
            "peak memory of a 30-day AQF fit per sample (tracemalloc)", peak / N30 / 1e3, 2.0,
            f"{peak / 1e6:.2f} MB for {N30} samples", unit="kB",
        ),
    ]


def targets(settings: Settings) -> list[Target]:
    """The suite of :data:`benchmarks.run.CHECK_SUITES` for one subject's calls."""
    return _one_subject(settings) + _scaling(settings)
