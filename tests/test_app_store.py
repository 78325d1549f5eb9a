"""Store contract tests, run against SQLite and the PostgreSQL server of this machine."""

from __future__ import annotations

import os
import uuid

import pytest

from app_helpers import skip_unless_ci

from app.store.base import InvalidCursor
from app.store.sql import SqlStore

PG_URL = os.environ.get("AQF_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")

SERIES = {"subject_id": "S1", "unit": "Cel", "start": "2024-03-01T00:00:00+00:00", "end": "2024-03-01T00:10:00+00:00",
          "interval_minutes": 5.0, "span_minutes": 10.0, "values": [36.5, None, 36.7], "n_samples": 3,
          "n_observed": 2, "missing_samples": 1, "gaps": 1}


def _pg_available() -> str | None:
    try:
        import psycopg

        with psycopg.connect(PG_URL.replace("postgresql+psycopg", "postgresql"), connect_timeout=3):
            return None
    except Exception as e:  # noqa: BLE001
        return f"PostgreSQL not reachable at {PG_URL}: {e}"


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def app_store(request, tmp_path):
    if request.param == "sqlite":
        store = SqlStore(f"sqlite:///{tmp_path / 'sub' / 'store.sqlite3'}")
    else:
        reason = _pg_available()
        if reason:
            skip_unless_ci(reason)
        store = SqlStore(PG_URL, schema=f"aqf_test_{uuid.uuid4().hex[:12]}")
    store.initialize()
    store.initialize()  # idempotent
    try:
        yield store
    finally:
        store.drop()
        store.dispose()


def _job(store):
    s = store.create_series([SERIES])[0]
    c = store.create_config({"name": "c", "method": "aqf"})
    return s, c


def test_series_and_configs_roundtrip(app_store):
    assert app_store.ping()
    s, c = _job(app_store)
    got = app_store.get_series(s["id"])
    assert got["values"] == [36.5, None, 36.7] and got["subject_id"] == "S1"
    assert got["created_at"].tzinfo is not None
    assert app_store.get_config(c["id"])["config"] == {"name": "c", "method": "aqf"}
    assert app_store.get_series("missing") is None and app_store.get_config("missing") is None


def test_job_lifecycle(app_store):
    s, c = _job(app_store)
    _, (job,) = app_store.create_jobs([(s["id"], c["id"])])
    assert job["status"] == "queued" and job["batch_id"] is None
    assert app_store.get_job(job["id"])["status"] == "queued"
    assert app_store.finish_job(job["id"], "succeeded", result={"x": 1}) is False  # not running
    assert app_store.claim_job(job["id"]) is True
    assert app_store.claim_job(job["id"]) is False
    j = app_store.get_job(job["id"])
    assert j["status"] == "running" and j["attempts"] == 1 and j["started_at"] is not None
    assert app_store.finish_job(job["id"], "succeeded", result={"theta": [1.0, None]}) is True
    j = app_store.get_job(job["id"])
    assert j["status"] == "succeeded" and j["finished_at"] >= j["started_at"]
    assert app_store.get_result(job["id"]) == {"theta": [1.0, None]}
    assert app_store.cancel_job(job["id"]) is None


def test_failed_job_keeps_its_problem(app_store):
    s, c = _job(app_store)
    _, (job,) = app_store.create_jobs([(s["id"], c["id"])])
    app_store.claim_job(job["id"])
    problem = {"type": "about:blank", "title": "t", "status": 422, "detail": "d", "errors": [{"field": "z", "reason": "r"}]}
    assert app_store.finish_job(job["id"], "failed", error=problem)
    assert app_store.get_job(job["id"])["error"] == problem
    assert app_store.get_result(job["id"]) is None


def test_canceled_job_is_never_marked_succeeded(app_store):
    s, c = _job(app_store)
    _, (a, b) = app_store.create_jobs([(s["id"], c["id"])] * 2)
    assert app_store.cancel_job(a["id"]) == "queued"
    assert app_store.claim_job(a["id"]) is False
    app_store.claim_job(b["id"])
    assert app_store.cancel_job(b["id"]) == "running"
    assert app_store.finish_job(b["id"], "succeeded", result={}) is False
    assert app_store.finish_job(b["id"], "failed", error={}) is False
    assert app_store.get_job(b["id"])["status"] == "canceled"
    assert app_store.get_result(b["id"]) is None


def test_requeue_unfinished_and_batches(app_store):
    s, c = _job(app_store)
    batch_id, jobs = app_store.create_jobs([(s["id"], c["id"])] * 4, batch=True)
    ids = [j["id"] for j in jobs]
    app_store.claim_job(ids[0])
    app_store.claim_job(ids[1])
    app_store.finish_job(ids[1], "succeeded", result={})
    app_store.cancel_job(ids[3])
    b = app_store.get_batch(batch_id)
    assert b["total"] == 4
    assert b["counts"] == {"queued": 1, "running": 1, "succeeded": 1, "failed": 0, "canceled": 1}
    assert app_store.requeue_unfinished() == [ids[0], ids[2]]
    assert app_store.get_job(ids[0])["status"] == "queued"
    assert app_store.get_batch("missing") is None


def test_list_jobs_filters_and_cursor(app_store):
    s, c = _job(app_store)
    batch_id, jobs = app_store.create_jobs([(s["id"], c["id"])] * 5, batch=True)
    _, others = app_store.create_jobs([(s["id"], c["id"])] * 2)
    all_ids = [j["id"] for j in jobs + others]
    seen, cursor = [], None
    while True:
        page, cursor = app_store.list_jobs(limit=3, cursor=cursor)
        seen += [j["id"] for j in page]
        if cursor is None:
            break
    assert seen == all_ids
    assert [j["id"] for j in app_store.list_jobs(batch_id=batch_id, limit=100)[0]] == [j["id"] for j in jobs]
    app_store.cancel_job(others[0]["id"])
    assert [j["id"] for j in app_store.list_jobs(status="canceled")[0]] == [others[0]["id"]]
    with pytest.raises(InvalidCursor):
        app_store.list_jobs(cursor="@@@")


def test_plain_postgresql_urls_use_psycopg():
    for url in ("postgresql://postgres@127.0.0.1:5432/test", "postgres://postgres@127.0.0.1:5432/test"):
        store = SqlStore(url)
        assert store.url.drivername == "postgresql+psycopg"
        store.dispose()
