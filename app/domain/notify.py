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
from typing import Any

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


def notify_finished(store: JobStore, settings: Settings, job_id: str) -> None:
    """Deliver the job's webhook and, if this job finished its batch, the batch's (each at most once)."""
    job = store.get_job(job_id)
    if job is None:
        return
    url = store.claim_webhook(f"job:{job_id}")
    if url is not None:
        _send(store, settings, f"job:{job_id}", url, _job_payload(job))
    batch_hook = store.get_webhook(f"batch:{job['batch_id']}") if job.get("batch_id") else None
    if batch_hook is not None and batch_hook["state"] == "pending":  # counting the batch only when it has a callback
        batch = store.get_batch(job["batch_id"])
        if batch is not None and sum(batch["counts"][s] for s in FINISHED_STATUSES) == batch["total"]:
            url = store.claim_webhook(f"batch:{batch['id']}")
            if url is not None:
                _send(store, settings, f"batch:{batch['id']}", url, _batch_payload(batch))


class Notifier:
    """Runs :func:`notify_finished` off the executor's thread: a delivery may wait minutes between retries."""

    def __init__(self, store: JobStore, settings: Settings, threads: int = 4):
        self.store, self.settings = store, settings
        self._pool = ThreadPoolExecutor(threads, thread_name_prefix="aqf-webhook")

    def notify(self, job_id: str) -> None:
        self._pool.submit(self._deliver, job_id)

    def _deliver(self, job_id: str) -> None:
        try:
            notify_finished(self.store, self.settings, job_id)
        except Exception as e:  # a store or network failure must not take the executor down
            log.error("webhook of job %s not delivered: %s", job_id, type(e).__name__)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
