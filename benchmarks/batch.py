"""Target lines of ``aqf.identify_many``: throughput, capacity, per core, lockstep against one by one.

    python -m benchmarks.run --check

``identify_many`` fits ``settings.n_subjects`` one-day subjects (4dDRCM, tau = 5 min,
theta_true = (0.01, 0.3), prior "paper", theta0 = (1e-4, 1e-4)) on ``settings.n_jobs``
worker processes, the subjects of each chunk in lockstep (:mod:`aqf._lockstep_driver`).
The wall-clock rate is what an idle machine shows; on a shared one the CPU seconds of the
joined workers (``RUSAGE_CHILDREN``, the pool start included) give the capacity
``n_jobs / CPU per fit`` and the rate per core, which other processes inflate less.

The lockstep path is compared with the one-by-one path twice, side by side in this run:

* the same pool with ``lockstep=False`` (``aqf.identify`` per subject in the workers) on
  the same series, the two batches run one after the other, twice, in the order
  A B B A: the CPU per fit of each is the smaller of its two;
* in this process (``time.thread_time``, BLAS one thread), on every
  ``n_subjects / _SAMPLE``-th series: ``identify_many(..., n_jobs=1)`` (those subjects in
  lockstep groups) against ``aqf.identify`` one by one, interleaved, best of
  :data:`_ROUNDS` each.

The last line is the worker CPU of the lockstep batch against ``aqf.identify`` alone.
"""

from __future__ import annotations

import resource
import time

import numpy as np

import aqf
from aqf.batch import LOCKSTEP_GROUP

from .check import Settings, Target, at_least
from .speed import SEED, THETA0, THETA_TRUE

#: subject-days per second on 2 cores that identify_many must reach (wall and capacity),
#: and per core.
RATE = 600.0
RATE_PER_CORE = 300.0
#: the subjects of the in-process comparison, evenly spaced over the batch (a fifth of the
#: 2000: the mean passes per fit of a sample of 100 differ from the batch's by up to 4 %).
_SAMPLE = 400
#: interleaved rounds of the in-process comparison.
_ROUNDS = 2


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _pool_batch(model, series, n_jobs: int, lockstep: bool) -> tuple[float, float, list]:
    """Wall seconds, worker CPU seconds and the fits of one identify_many batch."""
    c0, t0 = _children_cpu(), time.perf_counter()
    fits = aqf.identify_many(model, series, THETA0, n_jobs=n_jobs, lockstep=lockstep)
    return time.perf_counter() - t0, _children_cpu() - c0, fits


def _in_process(model, sample) -> tuple[float, float, float]:
    """CPU per fit in this process: the sample in lockstep chunks, and one by one; the
    sample's mean passes per fit."""
    lock, alone = [], []
    for _ in range(_ROUNDS):
        t0 = time.thread_time()
        aqf.identify_many(model, sample, THETA0, n_jobs=1)
        t1 = time.thread_time()
        fits = [aqf.identify(model, z, THETA0) for z in sample]
        t2 = time.thread_time()
        lock.append((t1 - t0) / len(sample))
        alone.append((t2 - t1) / len(sample))
    return min(lock), min(alone), float(np.mean([f.n_evaluations for f in fits]))


def targets(settings: Settings) -> list[Target]:
    """The suite of :data:`benchmarks.run.CHECK_SUITES` for the batch."""
    model = aqf.Drcm4(u_star=36.0)
    K, J = settings.n_subjects, settings.n_jobs
    series = [aqf.simulate(model, THETA_TRUE, 288, seed=SEED + 1 + i) for i in range(K)]
    aqf.warmup()
    runs = {True: [], False: []}
    for lockstep in (True, False, False, True):
        runs[lockstep].append(_pool_batch(model, series, J, lockstep))
    wall, cpu, fits = min(runs[True], key=lambda r: r[1])
    cpu_fit, cpu_alone_fit = cpu / K, min(r[1] for r in runs[False]) / K
    sample = series[:: max(1, K // _SAMPLE)]
    lock_here, alone_here, sample_passes = _in_process(model, sample)
    passes = float(np.mean([f.n_evaluations for f in fits]))
    how = f"{K} one-day subjects, n_jobs = {J}, {passes:.1f} passes per fit on average"
    return [
        at_least(
            f"identify_many throughput (wall), n_jobs = {J}", K / wall, RATE,
            f"{how}; wall {wall:.2f} s incl. pool start; only an idle machine shows this rate", unit="/s",
        ),
        at_least(
            f"identify_many capacity: n_jobs / worker CPU per fit, n_jobs = {J}", J / cpu_fit, RATE,
            f"worker CPU {cpu_fit * 1e3:.2f} ms per fit (RUSAGE_CHILDREN, pool start included; lockstep chunks)",
            unit="/s",
        ),
        at_least(
            "identify_many per core: 1 / worker CPU per fit", 1.0 / cpu_fit, RATE_PER_CORE,
            f"{cpu_fit * 1e3:.2f} ms of worker CPU per fit", unit="/s",
        ),
        at_least(
            "identify_many lockstep vs one-by-one workers: CPU per fit, lockstep=False / lockstep", cpu_alone_fit / cpu_fit,
            1.0, f"{cpu_alone_fit * 1e3:.2f} vs {cpu_fit * 1e3:.2f} ms of worker CPU per fit, the same {K} series, "
            "best of 2 batches each (A B B A)",
        ),  # fmt: skip
        at_least(
            "lockstep in one process: identify one by one / identify_many(n_jobs=1) CPU per fit", alone_here / lock_here,
            1.0, f"{alone_here * 1e3:.2f} vs {lock_here * 1e3:.2f} ms per fit on {len(sample)} of the series "
            f"(lockstep groups of {LOCKSTEP_GROUP}), best of {_ROUNDS} interleaved rounds",
        ),  # fmt: skip
        at_least(
            "identify_many speed-up: one-by-one identify CPU / worker CPU per fit", alone_here / cpu_fit, 1.0,
            f"{alone_here * 1e3:.2f} ms per fit one by one in this process ({len(sample)} of the series, evenly "
            f"spaced, {sample_passes:.1f} passes per fit) vs {cpu_fit * 1e3:.2f} ms in the lockstep workers",
        ),
    ]
