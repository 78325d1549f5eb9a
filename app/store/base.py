"""The store interface: the routes and the executors only know this."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, Literal, NamedTuple, get_args

#: The life of a job: queued -> running -> succeeded | failed; queued or running -> canceled.
JobStatus = Literal["queued", "running", "succeeded", "failed", "canceled"]
JOB_STATUSES: tuple[str, ...] = get_args(JobStatus)
CANCELABLE_STATUSES: tuple[str, ...] = ("queued", "running")
#: How a run ends (what :meth:`JobStore.finish_job` writes).
RUN_OUTCOMES: tuple[str, ...] = ("succeeded", "failed")
FINISHED_STATUSES: tuple[str, ...] = RUN_OUTCOMES + ("canceled",)


class InvalidCursor(ValueError):
    """A page cursor that no page of :meth:`JobStore.list_jobs` handed out."""


class Claim(NamedTuple):
    """A job claimed by :meth:`JobStore.claim`, with what its worker reads to run it."""

    job_id: str
    series_id: str
    config_id: str


class NewJob(NamedTuple):
    """A job of :meth:`JobStore.create_submission`: its series and its config, each the id of a
    stored record or the index of a new one in that submission, and the URL of its webhook."""

    series: str | int
    config: str | int
    callback_url: str | None = None


class Outcome(NamedTuple):
    """How a run ended, as :meth:`JobStore.finish_jobs` writes it (see :meth:`JobStore.finish_job`)."""

    job_id: str
    status: str
    result: dict[str, Any] | None = None
    arrays: dict[str, Any] | None = None
    error: dict[str, Any] | None = None


class JobStore(ABC):
    """Records are plain dicts. Timestamps are timezone-aware UTC datetimes.

    A job record: ``id, owner, status, series_id, config_id, batch_id, created_at, started_at,
    finished_at, attempts, error`` (problem document or None) and the lease fields
    ``worker_id`` (the holder while running; the finisher afterwards), ``lease_expires_at``,
    ``heartbeat_at``, ``not_before`` (earliest next claim, retry backoff), ``dispatched_at``
    (last hand-over to the executor) and ``failure_reason`` (why the last attempt was lost).

    Tenancy: every record has an ``owner`` (the tenant). A read given ``owner`` sees only that
    tenant's records (another's id is "not found"); ``owner=None`` reads across tenants and is
    for the executor and the CLI only. The routes reach the store through
    :class:`app.store.tenant.TenantStore`, which always passes the owner.
    """

    @abstractmethod
    def initialize(self) -> None:
        """Create the tables (idempotent)."""

    @abstractmethod
    def ping(self) -> bool: ...

    @abstractmethod
    def dispose(self) -> None: ...

    # series / configs
    @abstractmethod
    def create_series(self, payloads: list[dict[str, Any]], owner: str | None = None) -> list[dict[str, Any]]: ...

    @abstractmethod
    def get_series(self, series_id: str, owner: str | None = None) -> dict[str, Any] | None: ...

    @abstractmethod
    def create_config(self, payload: dict[str, Any], owner: str | None = None) -> dict[str, Any]: ...

    @abstractmethod
    def get_config(self, config_id: str, owner: str | None = None) -> dict[str, Any] | None: ...

    # jobs
    @abstractmethod
    def create_jobs(self, specs: list[tuple[str, str]], batch: bool = False,
                    owner: str | None = None) -> tuple[str | None, list[dict[str, Any]]]:
        """Persist jobs (status queued) for ``(series_id, config_id)`` pairs, in one transaction.

        With ``batch=True`` a batch record is created too; returns ``(batch_id, jobs)``.
        """

    @abstractmethod
    def create_submission(self, series: list[dict[str, Any]], configs: list[dict[str, Any]], jobs: list[NewJob], *,
                          batch: bool, batch_callback_url: str | None = None,
                          owner: str | None = None) -> tuple[str | None, list[dict[str, Any]]]:
        """Persist a submission in one transaction: the new ``series`` and ``configs``, one queued
        job per :class:`NewJob`, with ``batch`` a batch record, and the webhooks of the jobs (and
        of the batch) that give a URL. Either all of it is stored or, on an error, none of it.

        Returns ``(batch_id, jobs)`` as :meth:`create_jobs` does.
        """

    @abstractmethod
    def get_job(self, job_id: str, owner: str | None = None) -> dict[str, Any] | None: ...

    @abstractmethod
    def list_jobs(self, *, status: str | None = None, batch_id: str | None = None, limit: int = 50,
                  cursor: str | None = None, owner: str | None = None) -> tuple[list[dict[str, Any]], str | None]:
        """One page of jobs, oldest first, and the cursor of the next page (None on the last).

        Raises :class:`InvalidCursor` for a cursor that is not the ``next_cursor`` of a page.
        """

    # ------------------------------------------------------------------ leases
    # A job moves through these states; every arrow is one conditional UPDATE, so two
    # processes racing for the same job can never both win:
    #
    #   queued --claim(worker)--> running        (lease: worker_id, lease_expires_at, attempts+1;
    #                                             only when not_before has passed)
    #   running --renew_leases(worker)--> running  (lease_expires_at pushed on; the holder only)
    #   running --finish_jobs(worker)--> succeeded | failed  (the holder only; a replay by the
    #                                             same holder answers True and writes nothing)
    #   queued | running --cancel_job--> canceled  (one update for both)
    #   running --release_job(worker, reason)--> queued (backoff in not_before) | failed
    #                                            (attempts exhausted): the holder saw its own
    #                                            process die
    #   running, lease expired --requeue_expired--> queued (backoff) | failed: whoever sees it
    #   running --release_leases(worker)--> queued  (graceful shutdown; the attempt is given back)
    #
    # A job therefore runs at most once at a time, is completed at most once, and never stays
    # running without a live holder for longer than one lease.

    @abstractmethod
    def reopen_arguments(self) -> dict[str, Any]:
        """Keyword arguments of a store on the same database, for another process to open."""

    @abstractmethod
    def claim(self, job_ids: list[str], worker_id: str, lease_seconds: float) -> list[Claim]:
        """queued -> running under a lease held by ``worker_id``, in one transaction; the jobs
        actually claimed (in the order of ``job_ids``) with their series and config ids.

        A job is claimable when it is queued and its ``not_before`` (retry backoff) has
        passed; ``attempts`` grows by one, ``started_at`` is set.
        """

    def claim_jobs(self, job_ids: list[str], worker_id: str, lease_seconds: float) -> list[str]:
        """:meth:`claim`, the ids only."""
        return [c.job_id for c in self.claim(job_ids, worker_id, lease_seconds)]

    @abstractmethod
    def renew_leases(self, worker_id: str, lease_seconds: float) -> set[str]:
        """Extend every lease ``worker_id`` holds; the ids of the jobs it still holds.

        A job missing from the answer was canceled (or expired and taken away): its holder
        must stop working on it.
        """

    def finish_job(self, job_id: str, status: str, *, worker_id: str, result: dict[str, Any] | None = None,
                   arrays: dict[str, Any] | None = None, error: dict[str, Any] | None = None) -> bool:
        """running -> succeeded/failed, with the result (summary + per-sample arrays) or error.

        Only the lease holder ``worker_id`` can finish a job, and only while it is running;
        finishing again with the same status by the same holder is answered True without a
        second write (a retried completion whose first answer was lost). Anything else
        (canceled, expired and re-queued, another holder) is False: the outcome is discarded.
        """
        return self.finish_jobs([Outcome(job_id, status, result, arrays, error)], worker_id=worker_id)[0]

    @abstractmethod
    def finish_jobs(self, outcomes: list[Outcome], *, worker_id: str) -> list[bool]:
        """:meth:`finish_job` of each outcome, all in one transaction: one answer per outcome.

        An error (e.g. a result the store cannot hold) writes none of them.
        """

    @abstractmethod
    def cancel_job(self, job_id: str) -> str | None:
        """queued/running -> canceled in one conditional update.

        Returns the status the job had (``queued`` or ``running``), or None if it had
        already finished (or does not exist).
        """

    @abstractmethod
    def release_job(self, job_id: str, worker_id: str, reason: str, *, max_attempts: int,
                    backoff_seconds: float, error: dict[str, Any]) -> str | None:
        """The holder lost the attempt (its process died): re-queue or fail the job.

        With ``attempts < max_attempts`` the job goes back to queued, claimable after
        ``backoff_seconds * 2**(attempts - 1)``; otherwise it is failed with ``error``.
        ``reason`` (no data in it) is kept in ``failure_reason``. Returns the new status or
        None if ``worker_id`` did not hold the job.
        """

    @abstractmethod
    def requeue_expired(self, *, max_attempts: int, backoff_seconds: float,
                        error: dict[str, Any]) -> tuple[list[str], list[str]]:
        """Every running job whose lease expired: re-queued or failed as in ``release_job``.

        Anyone may call it (API replicas, workers). Returns ``(requeued_ids, failed_ids)``.
        """

    @abstractmethod
    def release_leases(self, worker_id: str) -> list[str]:
        """Graceful shutdown: the jobs ``worker_id`` runs go back to queued, attempt returned."""

    @abstractmethod
    def dispatchable_jobs(self, *, stale_seconds: float | None, limit: int = 1000) -> list[str]:
        """Queued jobs due to be handed to an executor, oldest first.

        Due means ``not_before`` has passed and, without ``stale_seconds``, the job was not
        dispatched since it was queued (``dispatched_at`` is null: a retry, or a hand-over
        that failed); with ``stale_seconds``, it was dispatched longer ago than that (its
        message may be lost, e.g. by a broker that restarted empty).
        """

    @abstractmethod
    def set_dispatched(self, job_ids: list[str], dispatched: bool = True) -> None:
        """Record that the jobs were handed to the executor (or that handing them failed)."""

    @abstractmethod
    def get_result(self, job_id: str) -> dict[str, Any] | None:
        """The stored result summary (without the per-sample arrays)."""

    @abstractmethod
    def get_results(self, job_ids: list[str], owner: str | None = None) -> dict[str, dict[str, Any]]:
        """The stored result summaries of the jobs ``job_ids`` (of ``owner``) that have one, by job id, in one query."""

    @abstractmethod
    def get_series_many(self, series_ids: list[str], owner: str | None = None) -> dict[str, dict[str, Any]]:
        """The series ``series_ids`` (of ``owner``) by id, as :meth:`get_series` gives each, in one query."""

    @abstractmethod
    def get_result_arrays(self, job_id: str) -> dict[str, Any] | None:
        """The per-sample arrays of a result as float64 numpy arrays (NaN for missing)."""

    # webhooks: target is "job:<id>" or "batch:<id>"
    @abstractmethod
    def set_webhook(self, target: str, url: str) -> None:
        """Register the callback of a job or batch (state pending, no attempt)."""

    @abstractmethod
    def claim_webhook(self, target: str) -> str | None:
        """pending -> sending, atomically; the URL when this call claimed it, else None (sent once)."""

    @abstractmethod
    def record_webhook(self, target: str, attempts: list[dict[str, Any]], *, done: bool) -> None:
        """Store the delivery attempts so far; ``done`` when no attempt follows (state done)."""

    @abstractmethod
    def get_webhook(self, target: str) -> dict[str, Any] | None:
        """{"url", "state", "attempts"} or None."""

    @abstractmethod
    def pending_webhooks(self, job_ids: list[str]) -> list[dict[str, Any]]:
        """The jobs of ``job_ids`` with a webhook still pending, theirs or their batch's, in one
        query: ``{"id", "status", "batch_id", "error", "job_hook", "batch_hook"}`` (the hooks
        as booleans: pending or not); jobs with neither are left out."""

    # batches
    @abstractmethod
    def get_batch(self, batch_id: str, owner: str | None = None) -> dict[str, Any] | None:
        """The batch record with ``counts`` per status (every one of :data:`JOB_STATUSES`) and ``total``."""

    @abstractmethod
    def count_jobs(self, *, status: str, owner: str | None = None) -> int: ...

    # erasure and retention
    @abstractmethod
    def delete_series(self, series_id: str, owner: str | None = None) -> list[str] | None:
        """Delete a series with its jobs, their results and whatever else is derived from them.

        Returns the ids of the deleted jobs (the caller cancels the ones still running), or
        None when there is no such series (of ``owner``).
        """

    @abstractmethod
    def purge_before(self, cutoff: Any) -> int:
        """Delete the series created before ``cutoff`` as :meth:`delete_series` does; expired idempotency records."""

    # API keys: ``id`` (public part of the key), ``name``, ``tenant``, ``secret_sha256``, ``created_at``, ``revoked_at``
    @abstractmethod
    def create_api_key(self, key_id: str, *, name: str, tenant: str, secret_sha256: str) -> dict[str, Any]: ...

    @abstractmethod
    def get_api_key(self, key_id: str) -> dict[str, Any] | None: ...

    @abstractmethod
    def list_api_keys(self) -> list[dict[str, Any]]: ...

    @abstractmethod
    def revoke_api_key(self, key_id: str) -> bool:
        """Revoke an active key at once; False when there is no such active key."""

    @abstractmethod
    def count_active_api_keys(self) -> int: ...

    # idempotency records (per owner and Idempotency-Key)
    @abstractmethod
    def begin_idempotent(self, owner: str, key: str, fingerprint: str,
                         ttl_seconds: float) -> dict[str, Any] | None:
        """Claim the key for a first request (returns None), or return the record already there."""

    @abstractmethod
    def finish_idempotent(self, owner: str, key: str, *, status: int, headers: dict[str, str],
                          body: bytes) -> None: ...

    @abstractmethod
    def drop_idempotent(self, owner: str, key: str) -> None: ...
