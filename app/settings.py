"""Service settings: one pydantic-settings class, read from ``AQF_*`` environment variables.

Nothing reads the environment at import time: call :func:`get_settings` (cached) or build
``Settings(...)`` explicitly (tests do).
"""

from __future__ import annotations

import os
from functools import lru_cache
from typing import TYPE_CHECKING, Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

if TYPE_CHECKING:
    from .domain.specs import Quotas


def _cpu_count() -> int:
    return max(1, os.cpu_count() or 1)


class Settings(BaseSettings):
    """All configuration of the service (environment prefix ``AQF_``)."""

    model_config = SettingsConfigDict(env_prefix="AQF_", extra="ignore")

    database_url: str = Field(
        default="sqlite:///./aqf-data/aqf.sqlite3",
        description="SQLAlchemy URL of the store; e.g. postgresql+psycopg://user@host:5432/db",
    )
    executor: Literal["local", "celery"] = Field(
        default="local", description="Job executor: 'local' process pool of this server, or 'celery' (workers started with 'aqf worker')"
    )
    workers: int = Field(default_factory=_cpu_count, ge=1, description="Local pool size")
    max_body_bytes: int = Field(default=10 * 1024 * 1024, ge=1, description="Request body limit")
    job_timeout_seconds: float = Field(default=600.0, gt=0, description="Wall-clock limit of a job")
    sampling_tolerance: float = Field(
        default=0.1,
        gt=0,
        lt=0.5,
        description="Allowed deviation of a timestamp from the regular grid, as a fraction of the interval",
    )
    page_size_max: int = Field(default=500, ge=1)
    webhook_secret: str | None = Field(
        default=None, description="Standard Webhooks secret (whsec_<base64>) signing every callback; "
                                  "callbacks are refused while it is unset")
    webhook_allow_private: bool = Field(
        default=False, description="Allow callbacks to loopback and private addresses (a receiver on the same host)")
    webhook_max_attempts: int = Field(default=5, ge=1, le=20, description="Delivery attempts per callback")
    webhook_base_delay_seconds: float = Field(
        default=2.0, gt=0, description="Wait before the first retry; doubled before each next one (cap 300 s)")
    # Leases and retries (every executor): see app/store/base.py for the state transitions.
    lease_seconds: float = Field(
        default=30.0, gt=0,
        description="How long a job's lease lasts without a heartbeat; heartbeats come every third of it. "
                    "A job whose holder died is re-queued this long after its last heartbeat",
    )
    max_attempts: int = Field(
        default=3, ge=1,
        description="Attempts of a job whose worker died (crash, OOM kill, lost machine) before it is failed; "
                    "a data or computation error fails at once",
    )
    retry_backoff_seconds: float = Field(
        default=5.0, ge=0,
        description="Delay before the second attempt; it doubles with every further attempt",
    )
    # The Celery executor
    broker_url: str = Field(
        default="redis://127.0.0.1:6379/0",
        description="Celery broker of AQF_EXECUTOR=celery: redis://host:6379/0 or amqp://user:pass@host:5672//",
    )
    chunk_size: int = Field(
        default=25, ge=1,
        description="Jobs of a batch per broker message (Celery executor): a message costs about as much as "
                    "a one-day fit, so a chunk keeps the broker's share small",
    )
    visibility_timeout_seconds: float = Field(
        default=3600.0, gt=0,
        description="Redis broker: an unacknowledged message is delivered again after this long. Longer than "
                    "any chunk runs; a lost worker's jobs come back sooner through their leases",
    )
    max_slots_per_series: int = Field(
        default=200_000, ge=1, description="Grid slots of one series at most (missing samples count)")
    max_slots_per_sample: float = Field(
        default=20.0, ge=1, allow_inf_nan=False,
        description="Grid slots per observed sample at most (refuses a few samples spread over a fine grid)")

    # who may call
    auth: Literal["keys", "disabled"] = Field(
        default="keys", description="'keys': every /v1 request needs `Authorization: Bearer <key>`; "
                                    "'disabled': one tenant, no keys (only when binding a loopback address)")
    allowed_hosts: list[str] = Field(
        default=["127.0.0.1", "localhost", "::1"],
        description="Host header values answered (port ignored; '*' = any); others get 400 (DNS rebinding)")
    cors_origins: list[str] = Field(default=[], description="Origins allowed by CORS; empty = CORS off")

    # quotas per tenant
    quota_queued_jobs: int = Field(default=1000, ge=1, description="Queued jobs of one tenant at most")
    quota_samples_per_series: int = Field(default=200_000, ge=1, description="Samples of one series at most")
    quota_subjects_per_batch: int = Field(default=500, ge=1, description="Jobs of one batch at most")
    quota_requests_per_minute: int = Field(default=600, ge=1, description="Requests of one tenant per minute "
                                                                         "(per server process)")

    idempotency_ttl_hours: float = Field(default=24.0, gt=0, allow_inf_nan=False,
                                         description="How long an Idempotency-Key is remembered")
    retention_days: float | None = Field(
        default=None, gt=0, allow_inf_nan=False,
        description="Series (and their jobs and results) older than this are deleted; unset = kept")
    header_timeout_seconds: float = Field(
        default=10.0, gt=0, allow_inf_nan=False,
        description="A client must send the request headers within this time, or the connection is closed")

    def quotas(self) -> "Quotas":
        from .domain.specs import Quotas

        return Quotas(queued_jobs=self.quota_queued_jobs, samples_per_series=self.quota_samples_per_series,
                      subjects_per_batch=self.quota_subjects_per_batch, max_slots=self.max_slots_per_series,
                      max_slots_per_sample=self.max_slots_per_sample)


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings (read once from the environment)."""
    return Settings()
