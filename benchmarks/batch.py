"""Target lines of ``aqf.identify_many``: throughput, capacity, per core, against one by one.

    python -m benchmarks.run --check

``identify_many`` fits ``settings.n_subjects`` one-day subjects (4dDRCM, tau = 5 min,
theta_true = (0.01, 0.3), prior "paper", theta0 = (1e-4, 1e-4)) on ``settings.n_jobs``
worker processes. The wall-clock rate is what an idle machine shows; on a shared one the
CPU seconds of the joined workers (``RUSAGE_CHILDREN``, the pool start and each
worker's warmup included) give the capacity ``n_jobs / CPU per fit`` and the rate per
core, which other processes inflate less. The same series fitted one by one in this
process (``time.thread_time``, BLAS one thread) is the peer of the last line: the CPU a
fit costs in the batch against the CPU of ``aqf.identify`` alone.
"""

from __future__ import annotations

import resource
import time

import numpy as np

import aqf

from .check import Settings, Target, at_least
from .speed import SEED, THETA0, THETA_TRUE

#: subject-days per second on 2 cores that identify_many must reach (wall and capacity),
#: and per core.
RATE = 600.0
RATE_PER_CORE = 300.0
#: one-by-one fits timed in this process for the CPU comparison (the first ones of the batch).
_SERIAL = 100


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def targets(settings: Settings) -> list[Target]:
    """The suite of :data:`benchmarks.run.CHECK_SUITES` for the batch."""
    model = aqf.Drcm4(u_star=36.0)
    K, J = settings.n_subjects, settings.n_jobs
    series = [aqf.simulate(model, THETA_TRUE, 288, seed=SEED + 1 + i) for i in range(K)]
    aqf.warmup()
    c0, t0 = _children_cpu(), time.perf_counter()
    fits = aqf.identify_many(model, series, THETA0, n_jobs=J)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
    cpu_fit = cpu / K
    one = series[: min(_SERIAL, K)]
    aqf.identify(model, one[0], THETA0)
    t0 = time.thread_time()
    for z in one:
        aqf.identify(model, z, THETA0)
    serial_fit = (time.thread_time() - t0) / len(one)
    passes = float(np.mean([f.n_evaluations for f in fits]))
    how = f"{K} one-day subjects, n_jobs = {J}, {passes:.1f} passes per fit on average"
    return [
        at_least(
            f"identify_many throughput (wall), n_jobs = {J}", K / wall, RATE,
            f"{how}; wall {wall:.2f} s incl. pool start; only an idle machine shows this rate", unit="/s",
        ),
        at_least(
            f"identify_many capacity: n_jobs / worker CPU per fit, n_jobs = {J}", J / cpu_fit, RATE,
            f"worker CPU {cpu_fit * 1e3:.2f} ms per fit (RUSAGE_CHILDREN, warmup and pool start included)", unit="/s",
        ),
        at_least(
            "identify_many per core: 1 / worker CPU per fit", 1.0 / cpu_fit, RATE_PER_CORE,
            f"{cpu_fit * 1e3:.2f} ms of worker CPU per fit", unit="/s",
        ),
        at_least(
            "identify_many speed-up: one-by-one identify CPU / worker CPU per fit", serial_fit / cpu_fit, 1.0,
            f"{serial_fit * 1e3:.2f} ms per fit one by one in this process ({len(one)} of the series) vs "
            f"{cpu_fit * 1e3:.2f} ms in the workers; the workers run identify per subject (no lockstep path)",
        ),
    ]
