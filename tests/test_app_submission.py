"""A batch is stored whole or not at all: a store failure in the middle of its writes leaves
no series, job, batch or webhook behind and submits nothing (SQLite and PostgreSQL)."""

from __future__ import annotations

import base64
import uuid

import pytest

from app_helpers import NullExecutor, csv_text, new_key, simulated, skip_unless_ci
from test_app_store import PG_URL, _pg_available


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def service(request, tmp_path):
    """(client, store, executor) of an app on a fresh store; a 500 is answered, not raised."""
    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.settings import Settings
    from app.store.sql import SqlStore

    if request.param == "sqlite":
        url, schema = f"sqlite:///{tmp_path / 'api.sqlite3'}", None
    else:
        reason = _pg_available()
        if reason:
            skip_unless_ci(reason)
        url, schema = PG_URL, f"aqf_test_{uuid.uuid4().hex[:12]}"
    store, executor = SqlStore(url, schema=schema), NullExecutor()
    settings = Settings(database_url=url, workers=1, max_body_bytes=2_000_000, quota_requests_per_minute=100_000,
                        webhook_secret="whsec_" + base64.b64encode(b"k" * 32).decode(), webhook_allow_private=True)
    try:
        with TestClient(create_app(settings, executor=executor, store=store), base_url="http://127.0.0.1",
                        raise_server_exceptions=False) as c:
            c.headers["Authorization"] = "Bearer " + new_key(c.app, "tenant-a")
            yield c, store, executor
    finally:
        store.drop()
        store.dispose()


def _counts(store) -> dict[str, int]:
    from sqlalchemy import func, select

    from app.store.sql import batches_t, jobs_t, series_t, webhooks_t

    with store.engine.connect() as c:
        return {t.name: int(c.execute(select(func.count()).select_from(t)).scalar_one())
                for t in (series_t, jobs_t, batches_t, webhooks_t)}


def test_a_store_failure_while_writing_the_jobs_leaves_nothing(service, monkeypatch):
    from sqlalchemy.exc import OperationalError

    from app.store.sql import SqlStore

    client, store, executor = service
    config_id = client.post("/v1/model-configs", json={}).json()["id"]
    body = csv_text({f"P{i}": simulated(seed=i) for i in range(3)})
    url = f"/v1/batches?config_id={config_id}&unit=Cel&callback_url=http://127.0.0.1:9/done"
    written = SqlStore._insert_series

    def series_then_lost(self, c, payloads, owner, now):
        out = written(self, c, payloads, owner, now)
        assert len(out) == 3  # every series was sent to the database in this transaction
        raise OperationalError("COPY jobs", None, ConnectionError("the database went away"))

    monkeypatch.setattr(SqlStore, "_insert_series", series_then_lost)
    r = client.post(url, content=body, headers={"content-type": "text/csv"})
    assert r.status_code == 500 and r.headers["content-type"].startswith("application/problem+json")
    assert _counts(store) == {"series": 0, "jobs": 0, "batches": 0, "webhooks": 0}
    assert executor.submitted == []
    monkeypatch.undo()
    r = client.post(url, content=body, headers={"content-type": "text/csv"})
    assert r.status_code == 202, r.text
    assert _counts(store) == {"series": 3, "jobs": 3, "batches": 1, "webhooks": 1}
    assert executor.submitted == r.json()["job_ids"]
