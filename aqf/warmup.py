"""Compile or load the kernels before the first request: :func:`warmup` (``aqf.warmup``).

numba compiles :mod:`aqf._kernels` on the first call on a machine (~20 s) and loads the
cached machine code on later ones (a fraction of a second, docs/performance.md). A
worker process calls :func:`warmup` when it starts (the service's executors, the Docker
image build, ``aqf.identify_many``'s workers when not forked from a parent that has
called it) so that no fit pays either latency.
"""

from __future__ import annotations

import time

import numpy as np

from ._kernels import (
    kernel_inputs, pack_observability, pack_system, public_aqf_pass, public_loglikelihood_pass, staircase,
    ud_filter_fast, window_residuals,
)
from ._lockstep import OBJECTIVES, lockstep_full, lockstep_values
from .observability import _RANK_RTOL, observability_structure
from .smoother import linear_functional_variance, ud_rts_smoother

__all__ = ["warmup"]


def warmup(all_sizes: bool = False) -> float:
    """Compile (first run on a machine) or load from the cache (later runs) the kernels.

    Covers everything the 4dDRCM uses (filter, AQF windows, smoother, R estimated, the
    lockstep start search of :mod:`aqf._lockstep`); ``all_sizes`` also the generic-size filter kernels
    (other model families, ~10-20 s more on a cold cache). Returns the seconds it took.
    Workers call this when they start so that no request pays the latency (see
    docs/performance.md for cold-compile and cache-load times).
    """
    t0 = time.perf_counter()
    from .models import Drcm4

    model = Drcm4(prior="explicit", x0bar=np.array([0.5, -0.5, 0.0, 36.0]), Pi0=np.diag([0.5, 0.5, 1.0, 1.0]))
    S = model.system(np.array([0.01, 0.3]))
    z = np.full((12, 1), 36.0)
    z[3] = np.nan
    structure = observability_structure((4,))
    staircase(S.Phi, S.H, structure.rows, 1e-13)  # the observability check of every theta
    for sens in (True, False):
        run = ud_filter_fast(S, z, sensitivities=sens)
        W = np.ones((4, 4))
        window_residuals(z, structure, run.g, run.dg, W, 1, system=S)
    # the public value/gradient calls (aqf.aqf_value_and_gradient, aqf_value, loglikelihood): one call each
    packed, observed = pack_system(kernel_inputs(S)), pack_observability(W, np.ones((2, 4, 4)))
    for sens in (True, False):
        public_aqf_pass(packed, observed, z, structure.rows, 1, sens)
        public_loglikelihood_pass(packed, z, sens)
    smoothed = ud_rts_smoother(S, run, z, compiled=True)  # estimate(smooth=True): the per-day answers
    # the variance of a day's average, with the model's read-only readout weights as estimate
    # passes them (linear_functional_variance hands the kernel writeable copies: one version)
    linear_functional_variance(smoothed, np.full(12, 1.0 / 12), model.readout.daily_mean, compiled=True)
    # the same with the measurement noise as a third parameter (its own constant-size kernel)
    noisy = Drcm4(R="estimate", prior="explicit", x0bar=model.x0bar, Pi0=model.Pi0)
    noisy_S = noisy.system(np.array([0.01, 0.3, 0.125**2]))
    ud_filter_fast(noisy_S, z, sensitivities=True)
    # the full passes of identify (Objective.evaluate, evaluate_many): one kernel per p
    for system in (S, noisy_S):
        lanes = np.stack([pack_system(kernel_inputs(system))] * 2)
        lockstep_full(lanes, np.stack([z, z]), structure.rows, objective="aqf", burn_in=1, rtol=_RANK_RTOL)
    # the start search of identify: the candidates as lanes of one call (every objective)
    for kind in OBJECTIVES:
        lockstep_values([S, S], np.stack([z, z]), structure.rows, objective=kind, burn_in=1)
    if all_sizes:
        from .lqg import LqgSystem

        S3 = LqgSystem(
            Phi=0.5 * np.eye(2), Gamma=np.eye(2), H=np.eye(2), Q=np.eye(2), R=np.eye(2),
            x0bar=np.zeros(2), Pi0=np.eye(2), dPhi=np.zeros((1, 2, 2)), dGamma=np.zeros((1, 2, 2)),
            dH=np.zeros((1, 2, 2)), dQ=np.zeros((1, 2, 2)), dR=np.zeros((1, 2, 2)),
            dx0bar=np.zeros((1, 2)), dPi0=np.zeros((1, 2, 2)),
        )
        for sens in (True, False):
            ud_filter_fast(S3, np.zeros((3, 2)), sensitivities=sens)
        lockstep_values([S3], np.zeros((1, 3, 2)), observability_structure((1, 1)).rows, objective="aqf")
    return time.perf_counter() - t0
