"""The store as one tenant sees it: every read filtered by the owner, every record created with it.

The routes never hold the store itself: they get a :class:`TenantStore` for the tenant of the
request's key (:mod:`app.api.security`), so a route cannot forget the owner. Another tenant's
id is simply not found.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .base import JobStore, NewJob


@dataclass(frozen=True)
class TenantStore:
    store: JobStore
    owner: str

    def create_series(self, payloads: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return self.store.create_series(payloads, owner=self.owner)

    def get_series(self, series_id: str) -> dict[str, Any] | None:
        return self.store.get_series(series_id, owner=self.owner)

    def delete_series(self, series_id: str) -> list[str] | None:
        return self.store.delete_series(series_id, owner=self.owner)

    def create_config(self, payload: dict[str, Any]) -> dict[str, Any]:
        return self.store.create_config(payload, owner=self.owner)

    def get_config(self, config_id: str) -> dict[str, Any] | None:
        return self.store.get_config(config_id, owner=self.owner)

    def create_jobs(self, specs: list[tuple[str, str]], batch: bool = False) -> tuple[str | None, list[dict[str, Any]]]:
        return self.store.create_jobs(specs, batch=batch, owner=self.owner)

    def create_submission(self, series: list[dict[str, Any]], configs: list[dict[str, Any]], jobs: list[NewJob], *,
                          batch: bool, batch_callback_url: str | None = None
                          ) -> tuple[str | None, list[dict[str, Any]]]:
        return self.store.create_submission(series, configs, jobs, batch=batch, batch_callback_url=batch_callback_url,
                                            owner=self.owner)

    def get_job(self, job_id: str) -> dict[str, Any] | None:
        return self.store.get_job(job_id, owner=self.owner)

    def list_jobs(self, **kw: Any) -> tuple[list[dict[str, Any]], str | None]:
        return self.store.list_jobs(**kw, owner=self.owner)

    def count_jobs(self, *, status: str) -> int:
        return self.store.count_jobs(status=status, owner=self.owner)

    def cancel_job(self, job_id: str) -> str | None:
        """Cancel a job of this tenant (None when it is not one, or not cancelable)."""
        if self.get_job(job_id) is None:
            return None
        return self.store.cancel_job(job_id)

    def get_result(self, job_id: str) -> dict[str, Any] | None:
        if self.get_job(job_id) is None:
            return None
        return self.store.get_result(job_id)

    def get_results(self, job_ids: list[str]) -> dict[str, dict[str, Any]]:
        return self.store.get_results(job_ids, owner=self.owner)

    def get_series_many(self, series_ids: list[str]) -> dict[str, dict[str, Any]]:
        return self.store.get_series_many(series_ids, owner=self.owner)

    def get_result_arrays(self, job_id: str) -> dict[str, Any] | None:
        if self.get_job(job_id) is None:
            return None
        return self.store.get_result_arrays(job_id)

    def get_batch(self, batch_id: str) -> dict[str, Any] | None:
        return self.store.get_batch(batch_id, owner=self.owner)

    # webhooks: keyed "job:<id>" / "batch:<id>"; the routes reach them through a record of this tenant
    def set_webhook(self, target: str, url: str) -> None:
        self.store.set_webhook(target, url)

    def get_webhook(self, target: str) -> dict[str, Any] | None:
        return self.store.get_webhook(target)
