"""The executor interface: routes submit and cancel job ids, nothing more."""

from __future__ import annotations

from abc import ABC, abstractmethod


class ExecutorUnavailable(Exception):
    """The executor cannot take jobs now (its broker is down): nothing was created; retry later."""

    def __init__(self, detail: str, retry_after: int = 5):
        super().__init__(detail)
        self.detail = detail
        self.retry_after = retry_after


class Executor(ABC):
    """Runs persisted jobs. The job record in the store is the source of truth.

    ``submit`` is called after the job was committed as ``queued``. An executor moves it to
    ``running`` under a lease (``store.claim_jobs``), keeps the lease alive
    (``store.renew_leases``) and moves it to ``succeeded``/``failed`` as the holder
    (``store.finish_job``); ``cancel`` is called after the route has set ``canceled`` in the
    store and must stop the computation if it can (its result would be discarded by
    ``finish_job`` anyway). A holder that misses a job in its renewal stops it too, so a
    cancel through any API replica reaches the process running the job.
    """

    @abstractmethod
    def start(self) -> None: ...

    @abstractmethod
    def submit(self, job_id: str) -> None: ...

    def submit_many(self, job_ids: list[str]) -> None:
        """Submit several jobs (a batch); an executor may send them together."""
        for job_id in job_ids:
            self.submit(job_id)

    def ensure_available(self) -> None:
        """Raise :class:`ExecutorUnavailable` when a job submitted now could not be handed over.

        Called before anything is created, so that a refused submission leaves nothing behind.
        """

    @abstractmethod
    def cancel(self, job_id: str) -> None: ...

    @abstractmethod
    def shutdown(self) -> None:
        """Stop; the jobs it was running go back to the queue (or their leases expire)."""

    def healthy(self) -> bool:
        return True
