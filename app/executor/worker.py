"""What every executor's worker does with one job, whoever hands it over.

The local pool (a pipe from the dispatcher) and the Celery task (a message from the broker)
run the same job function through :func:`compute`, read a job's inputs through
:func:`job_inputs` and name a lost attempt through the same problem documents, so a job's
result does not depend on the executor that ran it.
"""

from __future__ import annotations

import importlib
import logging
import os
import secrets
import signal
import socket
import time
from dataclasses import dataclass
from typing import Any, Callable

from ..problems import TYPE_BASE, field_error, problem_document
from ..store.base import Claim, Outcome

DEFAULT_JOB_FUNCTION = "app.domain.jobs:run_job_stored"

log = logging.getLogger("app.executor")


@dataclass(frozen=True)
class LeasePolicy:
    """Lease and retry timings, from the settings (``AQF_LEASE_SECONDS`` and friends)."""

    lease_seconds: float = 30.0
    max_attempts: int = 3
    backoff_seconds: float = 5.0

    @property
    def heartbeat_seconds(self) -> float:
        """Three heartbeats per lease: one lost renewal (a slow store) does not lose the job."""
        return self.lease_seconds / 3.0

    @classmethod
    def from_settings(cls, settings: Any) -> "LeasePolicy":
        return cls(settings.lease_seconds, settings.max_attempts, settings.retry_backoff_seconds)

    def retry_kwargs(self, job_id: str | None = None) -> dict[str, Any]:
        """The keyword arguments of ``store.release_job`` / ``store.requeue_expired``."""
        return {"max_attempts": self.max_attempts, "backoff_seconds": self.backoff_seconds,
                "error": attempts_exhausted_problem(self.max_attempts, job_id)}


def worker_identity(role: str = "worker") -> str:
    """``host:pid:role:random``: unique per process start, readable in the store."""
    return f"{socket.gethostname()[:60]}:{os.getpid()}:{role}:{secrets.token_hex(4)}"


def import_string(path: str) -> Callable[..., Any]:
    module, _, name = path.partition(":")
    return getattr(importlib.import_module(module), name)


def warmup() -> None:
    """One BLAS thread per process (the pool already uses every core) and compiled kernels."""
    try:
        from aqf.batch import _limit_blas_threads

        _limit_blas_threads()
        import aqf

        aqf.warmup()
    except Exception:  # a failing warm-up must not kill the worker; the job reports the real error
        pass


def compute(fn: Callable[..., Any], series: dict[str, Any], config: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """Run the job: ``(status, keyword arguments of store.finish_job)``.

    ``("succeeded", {"result": summary, "arrays": per-sample arrays})`` or ``("failed",
    {"error": problem document})``: an exception of the job is its answer.
    """
    from app.domain.results import failure_document, split_result

    try:
        result = fn(series, config)
    except Exception as e:  # noqa: BLE001 - every failure becomes a problem document
        return "failed", {"error": failure_document(e)}
    summary, arrays = split_result(result, series)
    return "succeeded", {"result": summary, "arrays": arrays}


class ConfigCache:
    """The model configs a worker has read, by id: a config is never changed or deleted, and
    the jobs of a batch share one, so each is read from the store once (a round trip per job
    less). Bounded: emptied when full."""

    def __init__(self, size: int = 256):
        self.size, self._configs = size, {}

    def get(self, store: Any, config_id: str) -> dict[str, Any] | None:
        config = self._configs.get(config_id)
        if config is None:
            config = store.get_config(config_id)
            if config is not None:
                if len(self._configs) >= self.size:
                    self._configs.clear()
                self._configs[config_id] = config
        return config


def job_inputs(store: Any, claim: Claim,
               configs: ConfigCache) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """The plain series payload and config of a claimed job, or None if either is gone."""
    series = store.get_series(claim.series_id)
    config = configs.get(store, claim.config_id)
    if series is None or config is None:
        return None
    return {k: v for k, v in series.items() if k not in ("id", "owner", "created_at")}, config["config"]


def run_claimed(fn: Callable[..., Any], store: Any, configs: ConfigCache, claim: Claim,
                running: Callable[[str | None], None] = lambda job_id: None) -> tuple[str, dict[str, Any]]:
    """Read a claimed job's inputs (through a short store outage) and run it: :func:`compute`'s
    answer, with the job's URL on a problem document. ``running`` is told the job's id while
    the job function runs (None after)."""
    inputs = retrying(lambda: job_inputs(store, claim, configs))
    if inputs is None:
        return "failed", {"error": inputs_missing_problem(claim.job_id)}
    running(claim.job_id)
    try:
        status, outcome = compute(fn, *inputs)
    finally:
        running(None)
    return status, with_instance(outcome, claim.job_id)


def inputs_missing_problem(job_id: str) -> dict[str, Any]:
    return problem_document(500, "the job's series or config is gone", errors=[field_error("job", "inputs missing")],
                            instance=f"/v1/jobs/{job_id}")


def attempts_exhausted_problem(max_attempts: int, job_id: str | None = None) -> dict[str, Any]:
    return problem_document(
        500, f"the process running the job was lost on each of {max_attempts} attempt(s) (AQF_MAX_ATTEMPTS): "
             "a crash, an out-of-memory kill or a lost machine, not an error in the data",
        type_=TYPE_BASE + "worker-crashed", title="Worker crashed", errors=[field_error("job", "worker lost")],
        instance=None if job_id is None else f"/v1/jobs/{job_id}")


def timeout_problem(job_id: str, seconds: float) -> dict[str, Any]:
    return problem_document(504, f"the job exceeded the time limit of {seconds:g} s (AQF_JOB_TIMEOUT_SECONDS)",
                            type_=TYPE_BASE + "job-timeout", title="Job timed out",
                            errors=[field_error("job", "time limit exceeded")], instance=f"/v1/jobs/{job_id}")


def unstorable_problem(job_id: str, why: str) -> dict[str, Any]:
    return problem_document(500, f"the result could not be stored ({why})", type_=TYPE_BASE + "computation-failed",
                            errors=[field_error("job", "result not storable")], instance=f"/v1/jobs/{job_id}")


def is_data_error(e: BaseException) -> bool:
    """The data, not the store, is the problem (e.g. a value JSON cannot hold)."""
    from sqlalchemy.exc import DataError, StatementError

    if isinstance(e, (TypeError, ValueError, DataError)):
        return True
    return isinstance(e, StatementError) and isinstance(e.orig, (TypeError, ValueError))


def write_outcomes(store: Any, outcomes: list[Outcome], *, worker_id: str,
                   attempt: Callable[[Callable[[], Any]], Any] = lambda call: call()) -> list[bool]:
    """Complete finished jobs as the lease holder, the writers' one way (local and Celery):
    ``store.finish_jobs`` of them all in one transaction; when the store refuses that for its
    data (a result it cannot hold, :func:`is_data_error`), one by one (:func:`write_outcome`),
    so that such a result fails only its own job. ``attempt(call)`` makes each store call
    (e.g. retried through a short outage); any other error is raised. Whether each outcome is
    the job's now, as ``finish_jobs`` answers."""
    try:
        return attempt(lambda: store.finish_jobs(outcomes, worker_id=worker_id))
    except Exception as e:  # noqa: BLE001
        if not is_data_error(e):
            raise
    return [write_outcome(store, o, worker_id=worker_id, attempt=attempt) for o in outcomes]


def write_outcome(store: Any, outcome: Outcome, *, worker_id: str,
                  attempt: Callable[[Callable[[], Any]], Any] = lambda call: call()) -> bool:
    """Complete one job as the lease holder; a result the store cannot hold fails the job instead."""
    try:
        return attempt(lambda: store.finish_jobs([outcome], worker_id=worker_id)[0])
    except Exception as e:  # noqa: BLE001
        if outcome.status != "succeeded" or not is_data_error(e):
            raise
        log.error("job %s: result not storable (%s); failing it", outcome.job_id, type(e).__name__)
        failed = Outcome(outcome.job_id, "failed", error=unstorable_problem(outcome.job_id, type(e).__name__))
        return attempt(lambda: store.finish_jobs([failed], worker_id=worker_id)[0])


def with_instance(outcome: dict[str, Any], job_id: str) -> dict[str, Any]:
    """The outcome of :func:`compute` with the job's URL on its problem document."""
    problem = outcome.get("error")
    if isinstance(problem, dict):
        problem["instance"] = problem.get("instance") or f"/v1/jobs/{job_id}"
    return outcome


def worker_main(conn: Any, job_function: str, store_arguments: dict[str, Any]) -> None:
    """The local pool's worker process: claimed jobs (:class:`~app.store.base.Claim`) over a
    pipe, answers back.

    The worker reads a job's series and config from the store itself (its own connection),
    so the dispatcher's only store work per job is its share of a claim; the answers go back
    to the parent, which writes them as the lease holder.
    """
    from ..store.sql import SqlStore

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's business
    fn = import_string(job_function)
    warmup()
    store, configs = SqlStore(**store_arguments), ConfigCache()
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return  # the parent is gone
        if msg is None:
            return
        claim = Claim(*msg)
        status, outcome = run_claimed(fn, store, configs, claim)
        try:
            conn.send((status, claim.job_id, outcome))
        except (BrokenPipeError, OSError):
            return


def retrying(call: Callable[[], Any], attempts: int = 40, data_errors: bool = False) -> Any:
    """A store call retried through a short outage (about 20 s), then its error raised.

    With ``data_errors`` an error of the data (:func:`is_data_error`) is raised at once:
    trying again cannot help. (A BaseException, such as a worker's abandon signal, passes.)
    """
    for i in range(attempts):
        try:
            return call()
        except Exception as e:  # noqa: BLE001
            if (data_errors and is_data_error(e)) or i == attempts - 1:
                raise
            time.sleep(0.5)


