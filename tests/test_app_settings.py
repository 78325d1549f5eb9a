"""Settings come from AQF_* environment variables, read when asked for (never at import)."""

from __future__ import annotations

import os

import pytest
from pydantic import ValidationError

from app.settings import Settings, get_settings


def test_defaults(monkeypatch):
    for k in list(os.environ):
        if k.startswith("AQF_"):
            monkeypatch.delenv(k)
    s = Settings()
    assert s.database_url == "sqlite:///./aqf-data/aqf.sqlite3"
    assert s.executor == "local" and s.workers == (os.cpu_count() or 1)
    assert s.max_body_bytes == 10 * 1024 * 1024 and s.job_timeout_seconds == 600 and s.sampling_tolerance == 0.1


def test_environment(monkeypatch):
    monkeypatch.setenv("AQF_DATABASE_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
    monkeypatch.setenv("AQF_EXECUTOR", "local")
    monkeypatch.setenv("AQF_WORKERS", "3")
    monkeypatch.setenv("AQF_MAX_BODY_BYTES", "1000")
    s = Settings()
    assert s.database_url.startswith("postgresql+psycopg://") and s.executor == "local" and s.workers == 3
    assert s.max_body_bytes == 1000
    monkeypatch.setenv("AQF_EXECUTOR", "threads")
    with pytest.raises(ValidationError):
        Settings()


def test_get_settings_is_cached():
    get_settings.cache_clear()
    try:
        assert get_settings() is get_settings()
    finally:
        get_settings.cache_clear()


def test_sqlite_store_uses_wal(tmp_path):
    from sqlalchemy import text

    from app.store.sql import SqlStore

    store = SqlStore(f"sqlite:///{tmp_path / 'deep' / 'dir' / 'a.sqlite3'}")
    store.initialize()
    with store.engine.connect() as c:
        assert c.execute(text("PRAGMA journal_mode")).scalar() == "wal"
    store.dispose()
    assert (tmp_path / "deep" / "dir" / "a.sqlite3").exists()
