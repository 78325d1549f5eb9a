"""Batch identification: many subject-days on all cores of one machine.

``identify_many(model, [z1, z2, ...])`` fits every series in a process pool (one process
per core by default), in chunks of consecutive series per task to amortise the
inter-process traffic, and returns the results in the order of the input.

The subjects of a chunk run in lockstep (:mod:`aqf._lockstep_driver`): each runs the
unchanged :func:`aqf.identify` in a greenlet of its own, and whenever all of them wait on
a filter pass, the chunk's value-only search lanes go into one compiled
:func:`aqf._lockstep.lockstep_values` call (the series of the same length together) and
its full passes into one :func:`aqf.objective.evaluate_many`. A lane's value does not
depend on the other lanes of the call and each full pass is the subject's own, so each
fit is the same sequence of floating-point operations as a one-by-one call in this
process (same code, same compiled kernels, single-threaded BLAS in the workers): the
results are equal bit for bit and do not depend on ``n_jobs``, the chunking or
``lockstep`` (tests/test_batch.py, tests/test_lockstep_fits.py). The lockstep halves
the CPU of the compiled search lanes, and :func:`aqf.objective.evaluate_many` runs the
full passes of a round as lanes of one compiled call: in groups of 64 a fit cost 2.82 ms
of CPU against 3.90 ms one by one (1.38x, ``python -m benchmarks.lockstep_fits``,
docs/performance.md).

The pool forks from this process where the platform allows, after :func:`aqf.warmup` has
compiled or loaded the kernels here, so the workers inherit them and skip their own
warmup; workers started by "spawn" or "forkserver" run :func:`aqf.warmup` as their
initializer. Either way no fit pays the kernel compile / cache-load latency.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import Executor, ProcessPoolExecutor
from functools import partial
from typing import Any, Iterable, Literal, Sequence

from ._lockstep_driver import outcome, run_in_lockstep
from .errors import InputError
from .identify import FitResult, identify

__all__ = ["identify_many"]

#: Subjects fitted in lockstep at once (a chunk holds several such groups). Each live fit
#: holds about 0.2 MB; at 64 a round of the local optimizers brings ~26 full passes and
#: the start search ~230 lanes to one call (4-lane vector blocks, aqf._lockstep). With
#: the full passes in compiled lanes, groups of 64 saved more CPU than groups of 8 (1.38x
#: against 1.29x one by one, docs/performance.md).
LOCKSTEP_GROUP = 64
#: Most tasks per worker by default: enough to balance the workers' loads.
_TASKS_PER_WORKER = 4


def _limit_blas_threads() -> None:
    """One BLAS thread per worker: the pool already uses every core."""
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    try:  # the library may already be loaded (fork): limit it at run time too
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:  # pragma: no cover - threadpoolctl is optional
        pass


def _init_worker(inherits_kernels: bool) -> None:
    """BLAS on one thread; the kernels compiled or loaded, unless forked from a parent that has them."""
    _limit_blas_threads()
    if not inherits_kernels:
        from .warmup import warmup

        warmup()


def _fit_chunk(args) -> list[tuple[str, Any]]:
    model, chunk, theta0, method, kwargs, lockstep = args
    fits = [partial(identify, model, z, theta0, method=method, **kwargs) for z in chunk]
    if lockstep:
        return [out for group in _chunks(fits, LOCKSTEP_GROUP) for out in run_in_lockstep(group)]
    return [outcome(fit)() for fit in fits]


def _chunks(items: list, size: int) -> list[list]:
    return [items[i : i + size] for i in range(0, len(items), size)]


def _default_chunksize(n: int, workers: int) -> int:
    """Series per task: up to :data:`_TASKS_PER_WORKER` tasks per worker, fewer when that
    leaves less than :data:`LOCKSTEP_GROUP` series per task."""
    tasks = min(_TASKS_PER_WORKER, max(1, -(-n // (workers * LOCKSTEP_GROUP))))
    return max(1, -(-n // (workers * tasks)))


def identify_many(
    model,
    series: Iterable[Sequence[float]],
    theta0=None,
    *,
    method: Literal["aqf", "mle"] = "aqf",
    n_jobs: int | None = None,
    chunksize: int | None = None,
    errors: Literal["raise", "return"] = "raise",
    executor: Executor | None = None,
    mp_context: str | None = None,
    lockstep: bool = True,
    **identify_kwargs,
) -> list[FitResult]:
    """Identify theta for every series (Algorithm 3 per subject-day), in parallel.

    Parameters
    ----------
    model : ParametrisedModel, e.g. :class:`aqf.Drcm4`; its prior is resolved per series.
    series : iterable of (N,) array_like, NaN for missing samples (lengths may differ), or
        pandas Series with a DatetimeIndex (see :func:`aqf.identify`).
    theta0, method, **identify_kwargs : passed to :func:`aqf.identify` for every series
        (theta0 None: ``model.default_theta0()``; ``tz=`` for naive timestamps).
    n_jobs : worker processes; default ``os.cpu_count()``. 1 (or a single series) fits in
        this process.
    chunksize : series per task; default len(series) / (4 n_jobs), or fewer tasks (at
        least one per worker) when that leaves less than :data:`LOCKSTEP_GROUP` per task.
    errors : "raise" re-raises the first failing series' error (in input order) after
        the batch; "return" puts the exception object in that series' place.
    executor : an existing executor to use (e.g. a long-lived pool whose workers were
        started with ``initializer=aqf.warmup``); ``n_jobs`` is then ignored.
    mp_context : start method of the pool ("fork", "forkserver", "spawn"); default "fork"
        where available (workers inherit the loaded kernels), else the platform default.
        Use "forkserver" from a multi-threaded parent.
    lockstep : True (default): the subjects of a chunk in lockstep (module docstring);
        False: ``aqf.identify`` one subject after the other. The results are the same bit
        for bit; a ``callback`` sees each subject's passes in order either way, the
        subjects of a chunk interleaved under lockstep.

    Returns
    -------
    list of FitResult, in the order of ``series``; equal to ``[identify(model, z, ...)
    for z in series]``.
    """
    if errors not in ("raise", "return"):
        raise InputError(f'errors must be "raise" or "return", got {errors!r}', field="errors")
    items = list(series)
    if n_jobs is None:
        n_jobs = os.cpu_count() or 1
    if not isinstance(n_jobs, int) or n_jobs < 1:
        raise InputError(f"n_jobs must be a positive integer, got {n_jobs!r}", field="n_jobs")
    if chunksize is not None and (not isinstance(chunksize, int) or chunksize < 1):
        raise InputError(f"chunksize must be a positive integer, got {chunksize!r}", field="chunksize")
    if not items:
        return []

    if executor is None and (n_jobs == 1 or len(items) == 1):
        raw = _fit_chunk((model, items, theta0, method, identify_kwargs, lockstep))
    else:
        workers = n_jobs if executor is None else max(1, getattr(executor, "_max_workers", n_jobs))
        size = chunksize or _default_chunksize(len(items), workers)
        tasks = [(model, c, theta0, method, identify_kwargs, lockstep) for c in _chunks(items, size)]
        if executor is not None:
            parts = list(executor.map(_fit_chunk, tasks))
        else:
            from .warmup import warmup

            warmup()  # compile or load once here, so that forked workers inherit the code
            if mp_context is None and "fork" in multiprocessing.get_all_start_methods():
                mp_context = "fork"
            ctx = multiprocessing.get_context(mp_context)
            forked = ctx.get_start_method() == "fork"
            with ProcessPoolExecutor(
                max_workers=min(n_jobs, len(tasks)), mp_context=ctx, initializer=_init_worker, initargs=(forked,)
            ) as ex:
                parts = list(ex.map(_fit_chunk, tasks))
        raw = [r for part in parts for r in part]

    results: list = []
    for status, value in raw:
        if status == "error" and errors == "raise":
            raise value
        results.append(value)
    return results
