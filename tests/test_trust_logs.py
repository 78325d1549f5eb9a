"""Logs: JSON lines with the request id; one redacted traceback per error; no data in them."""

from __future__ import annotations

import json
import logging

from app_helpers import START, NullExecutor, assert_problem

SECRET = "SUBJECT-4711"
MESSAGE = "cannot read the row of " + SECRET + " with 36.61"


class FailingStore:
    """A store whose reads fail with the subject id in the message (as a driver error quotes its row)."""

    def __getattr__(self, name):
        def fail(*a, **kw):
            raise RuntimeError(MESSAGE)

        return fail if name.startswith(("get_", "list_", "create_")) else (lambda *a, **kw: [])


def test_a_500_is_one_problem_one_redacted_traceback_and_closes_the_connection(tmp_path, caplog):
    from fastapi.testclient import TestClient

    from app.logs import JsonFormatter
    from app.main import create_app
    from app.settings import Settings
    from app.store.sql import SqlStore

    store = SqlStore(f"sqlite:///{tmp_path / 'a.sqlite3'}")
    app = create_app(Settings(database_url="sqlite://", auth="disabled"), store=store, executor=NullExecutor())
    with TestClient(app, base_url="http://127.0.0.1", raise_server_exceptions=False) as c:
        app.state.store = FailingStore()
        caplog.clear()
        with caplog.at_level(logging.INFO):
            r = c.get("/v1/jobs/abc", headers={"x-request-id": "req-1"})
    doc = assert_problem(r, 500)
    assert r.headers["connection"] == "close" and r.headers["x-request-id"] == "req-1"
    assert SECRET not in r.text
    with_tb = [rec for rec in caplog.records if rec.exc_info]
    assert len(with_tb) == 1, [rec.getMessage() for rec in caplog.records]
    line = JsonFormatter().format(with_tb[0])
    entry = json.loads(line)
    assert entry["request_id"] == "req-1" and entry["level"] == "ERROR"
    assert "RuntimeError (message withheld)" in entry["exception"] and "Traceback" in entry["exception"]
    assert SECRET not in line and "36.61" not in line
    assert "req-1" in doc["errors"][0]["reason"]


def test_sql_errors_hide_their_parameters(tmp_path):
    from sqlalchemy.exc import StatementError

    from app.store.sql import SqlStore

    store = SqlStore(f"sqlite:///{tmp_path / 'a.sqlite3'}")
    store.initialize()
    store.create_series([{"subject_id": SECRET, "values": [36.5]}])
    try:
        with store.engine.begin() as c:
            from app.store.sql import series_t

            c.execute(series_t.insert(), [{"id": "x", "owner": "t", "subject_id": SECRET, "created_at": START,
                                          "payload": {}}] * 2)
        raise AssertionError("the duplicate insert passed")
    except StatementError as e:
        assert SECRET not in str(e) and "hidden" in str(e).lower()
    store.dispose()


SUBJECT = "SUBJ-SECRET-93"
VALUE = "36.4321"


def _rename(database_url: str, schema: str | None, old: str, new: str) -> None:
    from sqlalchemy import text

    from app.store.sql import SqlStore

    store = SqlStore(database_url, schema=schema)
    try:
        with store.engine.begin() as c:
            prefix = f'"{schema}".' if schema else ""
            c.execute(text(f"ALTER TABLE {prefix}{old} RENAME TO {new}"))
    finally:
        store.dispose()


def _grep_run(tmp_path, database_url: str, schema: str | None = None) -> str:
    from app_helpers import LiveServer, simulated, wait_job

    server = LiveServer(database_url, tmp_path / "server.log", workers=1).start()
    try:
        with server.client() as c:
            values = simulated(seed=5)
            values[7] = float(VALUE)
            doc = {"subject_id": SUBJECT, "unit": "Cel", "start": START.isoformat(), "interval_minutes": 5,
                   "values": values}
            sid = c.post("/v1/series", json=doc).json()["ids"][0]
            job = c.post("/v1/jobs", json={"series_id": sid, "config": {}}).json()
            assert wait_job(c, job["id"])["status"] == "succeeded"
            assert c.get(f"/v1/jobs/{job['id']}/result").status_code == 200
            bad = c.post("/v1/series", json={**doc, "subject_id": SUBJECT + "\u0000"})
            assert bad.status_code == 422
            _rename(server.database_url if schema is None else database_url.split("?")[0], schema, "series",
                    "series_away")
            try:  # database errors: the table is gone
                for r in (c.post("/v1/series", json=doc), c.get(f"/v1/series/{sid}")):
                    assert r.status_code == 500 and SUBJECT not in r.text and r.headers["connection"] == "close"
            finally:
                _rename(server.database_url if schema is None else database_url.split("?")[0], schema,
                        "series_away", "series")
            assert c.get(f"/v1/series/{sid}").status_code == 200
    finally:
        server.stop()
    return (tmp_path / "server.log").read_text()


def _assert_clean(log: str) -> None:
    assert "unhandled error" in log, "no database error was provoked"
    lines = [line for line in log.splitlines() if line.strip()]
    for line in lines:
        entry = json.loads(line)  # every line is a JSON object
        assert {"time", "level", "logger", "message"} <= set(entry), entry
    for needle in (SUBJECT, VALUE, "[parameters", "parameters:", "SQL parameters"):
        assert needle not in log, needle
    tracebacks = [json.loads(line) for line in lines if '"exception"' in line]
    assert tracebacks and all("message withheld" in t["exception"] for t in tracebacks)
    assert len(tracebacks) == sum('"unhandled error' in line for line in lines)  # one per error


def test_log_of_an_end_to_end_run_on_sqlite_has_no_data(tmp_path):
    _assert_clean(_grep_run(tmp_path, f"sqlite:///{tmp_path / 'logs.sqlite3'}"))


def test_log_of_an_end_to_end_run_on_postgresql_has_no_data(tmp_path):
    import uuid

    from app_helpers import skip_unless_ci
    from test_app_store import PG_URL, _pg_available

    from app.store.sql import SqlStore

    reason = _pg_available()
    if reason:
        skip_unless_ci(reason)
    schema = f"aqf_logs_{uuid.uuid4().hex[:12]}"
    SqlStore(PG_URL, schema=schema).initialize()
    try:
        _assert_clean(_grep_run(tmp_path, f"{PG_URL}?options=-csearch_path%3D{schema}", schema=schema))
    finally:
        SqlStore(PG_URL, schema=schema).drop()
