"""The store interface: the routes and the executors only know this."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, Literal, get_args

#: The life of a job: queued -> running -> succeeded | failed; queued or running -> canceled.
JobStatus = Literal["queued", "running", "succeeded", "failed", "canceled"]
JOB_STATUSES: tuple[str, ...] = get_args(JobStatus)
CANCELABLE_STATUSES: tuple[str, ...] = ("queued", "running")
#: How a run ends (what :meth:`JobStore.finish_job` writes).
RUN_OUTCOMES: tuple[str, ...] = ("succeeded", "failed")
FINISHED_STATUSES: tuple[str, ...] = RUN_OUTCOMES + ("canceled",)


class InvalidCursor(ValueError):
    """A page cursor that no page of :meth:`JobStore.list_jobs` handed out."""


class JobStore(ABC):
    """Records are plain dicts. Timestamps are timezone-aware UTC datetimes.

    A job record: ``id, owner, status, series_id, config_id, batch_id, created_at, started_at,
    finished_at, attempts, error`` (problem document or None).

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
    def get_job(self, job_id: str, owner: str | None = None) -> dict[str, Any] | None: ...

    @abstractmethod
    def list_jobs(self, *, status: str | None = None, batch_id: str | None = None, limit: int = 50,
                  cursor: str | None = None, owner: str | None = None) -> tuple[list[dict[str, Any]], str | None]:
        """One page of jobs, oldest first, and the cursor of the next page (None on the last).

        Raises :class:`InvalidCursor` for a cursor that is not the ``next_cursor`` of a page.
        """

    @abstractmethod
    def claim_job(self, job_id: str) -> bool:
        """queued -> running (sets started_at, attempts += 1); False if the job is not queued."""

    @abstractmethod
    def finish_job(self, job_id: str, status: str, *, result: dict[str, Any] | None = None,
                   error: dict[str, Any] | None = None) -> bool:
        """running -> succeeded/failed (with result or error); False if the job is not running.

        A canceled job is therefore never marked succeeded.
        """

    @abstractmethod
    def cancel_job(self, job_id: str) -> str | None:
        """queued/running -> canceled. Returns the previous status, or None if it was not cancelable."""

    @abstractmethod
    def requeue_unfinished(self) -> list[str]:
        """running -> queued (a previous process died); returns the ids of all queued jobs, oldest first."""

    @abstractmethod
    def get_result(self, job_id: str) -> dict[str, Any] | None: ...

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
