"""Webhooks of finished jobs and batches: what is sent, when, and where the attempts are kept.

A job submitted with ``callback_url`` gets one ``job.finished`` delivery when it has
succeeded or failed (a cancel is the caller's own act: no event); a batch with ``callback_url`` gets one ``batch.finished``
when its last job finishes. The body is the status document (ids, status, counts, links,
the failure's title), never measurement values or results. Deliveries are signed with the
service's secret (``AQF_WEBHOOK_SECRET``, a ``whsec_`` Standard Webhooks secret, one for
the service until tenants have their own) and retried as :func:`app.webhooks.deliver`
does; every attempt is stored and shown on the job or batch as ``webhook``.
"""

from __future__ import annotations

import logging
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable

from ..problems import field_error, invalid
from ..settings import Settings
from ..store.base import FINISHED_STATUSES, JobStore
from ..webhooks import WebhookError, check_callback_url, deliver

__all__ = ["Notifier", "check_callback", "notify_finished"]

log = logging.getLogger("app.webhooks")


def check_callback(url: str | None, settings: Settings, *, field: str = "callback_url") -> str | None:
    """The callback URL of a submission, or a 422 naming ``field`` (no secret, bad or private URL)."""
    if url is None:
        return None
    if not settings.webhook_secret:
        raise invalid([field_error(field, "webhooks are not enabled on this service (no AQF_WEBHOOK_SECRET)")])
    try:
        check_callback_url(url, allow_private=settings.webhook_allow_private)
    except WebhookError as e:
        raise invalid([field_error(field, str(e))]) from None
    return url


def _send(store: JobStore, settings: Settings, target: str, url: str, payload: dict[str, Any]) -> None:
    """Deliver and store the attempts after each one (visible while retries wait)."""
    attempts = deliver(url, payload, secret=settings.webhook_secret or "",
                       message_id=f"msg_{target.replace(':', '_')}", max_attempts=settings.webhook_max_attempts,
                       base_delay=settings.webhook_base_delay_seconds, allow_private=settings.webhook_allow_private,
                       on_attempt=lambda so_far: store.record_webhook(target, so_far, done=False))
    store.record_webhook(target, attempts, done=True)


def _job_payload(job: dict[str, Any]) -> dict[str, Any]:
    error = job.get("error") or {}
    return {"type": "job.finished",
            "data": {"id": job["id"], "status": job["status"], "batch_id": job.get("batch_id"),
                     "error": error.get("title"),
                     "links": {"self": f"/v1/jobs/{job['id']}", "result": f"/v1/jobs/{job['id']}/result",
                               "report": f"/v1/jobs/{job['id']}/report"}}}


def _batch_payload(batch: dict[str, Any]) -> dict[str, Any]:
    return {"type": "batch.finished",
            "data": {"id": batch["id"], "total": batch["total"], "counts": batch["counts"],
                     "links": {"self": f"/v1/batches/{batch['id']}",
                               "results": f"/v1/batches/{batch['id']}/results.csv",
                               "report": f"/v1/batches/{batch['id']}/report"}}}


def notify_finished(store: JobStore, settings: Settings, job_ids: list[str],
                    deliver_each: Callable[[Callable[[], None]], None] = lambda send: send()) -> None:
    """Deliver the webhooks of the finished jobs ``job_ids``: each job's, and each batch's whose
    last job is among them (each at most once).

    One store query finds the jobs with a webhook still pending, theirs or their batch's
    (:meth:`~app.store.base.JobStore.pending_webhooks`); only those are claimed and sent, and
    a batch is counted only when it has a pending callback. ``deliver_each(send)`` runs each
    delivery (a thread of the notifier's pool: a delivery may wait minutes between retries).
    """
    rows = store.pending_webhooks(job_ids) if job_ids else []
    for job in rows:
        if job["job_hook"]:
            deliver_each(lambda job=job: _claim_and_send(store, settings, f"job:{job['id']}", _job_payload(job)))
    for batch_id in dict.fromkeys(job["batch_id"] for job in rows if job["batch_hook"]):
        batch = store.get_batch(batch_id)
        if batch is not None and sum(batch["counts"][s] for s in FINISHED_STATUSES) == batch["total"]:
            deliver_each(lambda batch=batch: _claim_and_send(store, settings, f"batch:{batch['id']}",
                                                             _batch_payload(batch)))


def _claim_and_send(store: JobStore, settings: Settings, target: str, payload: dict[str, Any]) -> None:
    url = store.claim_webhook(target)
    if url is not None:
        _send(store, settings, target, url, payload)


class Notifier:
    """Runs :func:`notify_finished` off the executor's thread, each delivery in a thread of its pool."""

    def __init__(self, store: JobStore, settings: Settings, threads: int = 4):
        self.store, self.settings = store, settings
        self._pool = ThreadPoolExecutor(threads, thread_name_prefix="aqf-webhook")

    def notify(self, job_ids: list[str]) -> None:
        """The jobs ``job_ids`` have finished (one store query for them all)."""
        if job_ids:
            self._pool.submit(self._guarded, "jobs", lambda: notify_finished(self.store, self.settings, list(job_ids),
                                                                             self._deliver))

    def _deliver(self, send: Callable[[], None]) -> None:
        self._pool.submit(self._guarded, "delivery", send)

    @staticmethod
    def _guarded(what: str, call: Callable[[], None]) -> None:
        try:
            call()
        except Exception as e:  # a store or network failure must not take the executor down
            log.error("webhook %s not delivered: %s", what, type(e).__name__)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
