"""Service settings: one pydantic-settings class, read from ``AQF_*`` environment variables.

Nothing reads the environment at import time: call :func:`get_settings` (cached) or build
``Settings(...)`` explicitly (tests do).
"""

from __future__ import annotations

import os
from functools import lru_cache
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


def _cpu_count() -> int:
    return max(1, os.cpu_count() or 1)


class Settings(BaseSettings):
    """All configuration of the service (environment prefix ``AQF_``)."""

    model_config = SettingsConfigDict(env_prefix="AQF_", extra="ignore")

    database_url: str = Field(
        default="sqlite:///./aqf-data/aqf.sqlite3",
        description="SQLAlchemy URL of the store; e.g. postgresql+psycopg://user@host:5432/db",
    )
    executor: Literal["local"] = Field(default="local", description="Job executor: 'local' process pool")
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


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings (read once from the environment)."""
    return Settings()
