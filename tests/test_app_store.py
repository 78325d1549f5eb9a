"""Store contract tests, run against SQLite and the PostgreSQL server of this machine."""

from __future__ import annotations

import os
import uuid

import pytest

from app_helpers import skip_unless_ci

from app.store.base import Claim, InvalidCursor, Outcome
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


W1, W2 = "host-a:1:w1", "host-b:2:w2"
PROBLEM = {"type": "about:blank", "title": "Worker lost", "status": 500, "detail": "d",
           "errors": [{"field": "job", "reason": "worker lost"}]}
RETRY = {"max_attempts": 3, "backoff_seconds": 0.0, "error": PROBLEM}


def _claim(store, job_id, worker=W1, lease=30.0):
    return store.claim_jobs([job_id], worker, lease) == [job_id]


def test_job_lifecycle(app_store):
    s, c = _job(app_store)
    _, (job,) = app_store.create_jobs([(s["id"], c["id"])])
    assert job["status"] == "queued" and job["batch_id"] is None and job["dispatched_at"] is not None
    assert app_store.get_job(job["id"])["status"] == "queued"
    assert app_store.finish_job(job["id"], "succeeded", worker_id=W1, result={"x": 1}) is False  # not running
    assert _claim(app_store, job["id"]) is True
    assert _claim(app_store, job["id"], W2) is False
    j = app_store.get_job(job["id"])
    assert j["status"] == "running" and j["attempts"] == 1 and j["started_at"] is not None
    assert j["worker_id"] == W1 and j["lease_expires_at"] > j["heartbeat_at"]
    assert app_store.finish_job(job["id"], "succeeded", worker_id=W2, result={}) is False  # not the holder
    arrays = {"curve": [36.1, None, 36.3], "innovations": [0.5, -1.25, float("nan")]}
    assert app_store.finish_job(job["id"], "succeeded", worker_id=W1, result={"theta": [1.0, None]},
                                arrays=arrays) is True
    j = app_store.get_job(job["id"])
    assert j["status"] == "succeeded" and j["finished_at"] >= j["started_at"] and j["lease_expires_at"] is None
    assert app_store.get_result(job["id"]) == {"theta": [1.0, None]}
    back = app_store.get_result_arrays(job["id"])
    assert back["curve"][0] == 36.1 and back["curve"][2] == 36.3 and back["curve"][1] != back["curve"][1]
    assert list(back["innovations"][:2]) == [0.5, -1.25]
    # a replayed completion by the holder is answered True and writes nothing twice
    assert app_store.finish_job(job["id"], "succeeded", worker_id=W1, result={"theta": [2.0]}) is True
    assert app_store.get_result(job["id"]) == {"theta": [1.0, None]}
    assert app_store.finish_job(job["id"], "failed", worker_id=W1, error={}) is False
    assert app_store.cancel_job(job["id"]) is None
    assert app_store.get_result_arrays("missing") is None


def test_a_stored_summary_reads_back_with_its_arrays_recomputed_and_an_earlier_result_with_its_own(app_store):
    """A result stored as the workers store it (the summary with theta; no arrays) reads back
    as the document, theta back to its bits through the store's JSON (JSONB on PostgreSQL),
    so the recomputed arrays are the job's; a result stored with its arrays (the form before)
    reads back with them, in the same store."""
    from app_helpers import assert_same_document, series_json, simulated

    from app.domain.configs import parse_config_json
    from app.domain.ingest import parse_series_json
    from app.domain.jobs import run_job, run_job_stored, stored_result
    from app.domain.results import split_result

    config = parse_config_json({})
    values = simulated(seed=71)
    values[5:9] = [None] * 4
    payload = parse_series_json(series_json(values), tolerance=0.1)
    s = app_store.create_series([payload, payload])
    c = app_store.create_config(config)
    _, jobs = app_store.create_jobs([(s[0]["id"], c["id"]), (s[1]["id"], c["id"])])
    doc = run_job(payload, config)
    now, before = run_job_stored(payload, config), split_result(doc, payload)
    for job, (summary, arrays) in zip(jobs, (now, before)):
        assert _claim(app_store, job["id"])
        assert app_store.finish_job(job["id"], "succeeded", worker_id=W1, result=summary, arrays=arrays)
    assert app_store.get_result_arrays(jobs[0]["id"]) is None
    assert app_store.get_result(jobs[0]["id"])["per_sample"]["theta"] == now.summary["per_sample"]["theta"]
    assert_same_document(stored_result(app_store, app_store.get_job(jobs[0]["id"])), doc)
    assert stored_result(app_store, app_store.get_job(jobs[1]["id"])) == doc


def test_erasure_takes_the_result_arrays_and_tenants_see_only_their_own(app_store):
    from sqlalchemy import func, select

    from app.store.sql import result_arrays_t
    from app.store.tenant import TenantStore

    s = app_store.create_series([SERIES], owner="lab-a")[0]
    c = app_store.create_config({"name": "c"}, owner="lab-a")
    _, (job,) = app_store.create_jobs([(s["id"], c["id"])], owner="lab-a")
    assert _claim(app_store, job["id"])
    assert app_store.finish_job(job["id"], "succeeded", worker_id=W1, result={"theta": [1.0]},
                                arrays={"curve": [36.1, 36.2]}) is True
    mine, theirs = TenantStore(app_store, "lab-a"), TenantStore(app_store, "lab-b")
    assert list(mine.get_result_arrays(job["id"])["curve"]) == [36.1, 36.2]
    assert theirs.get_result_arrays(job["id"]) is None and theirs.get_result(job["id"]) is None
    assert theirs.delete_series(s["id"]) is None
    assert mine.delete_series(s["id"]) == [job["id"]]
    assert app_store.get_result_arrays(job["id"]) is None and app_store.get_job(job["id"]) is None
    with app_store.engine.connect() as conn:
        assert conn.execute(select(func.count()).select_from(result_arrays_t)).scalar_one() == 0


def test_failed_job_keeps_its_problem(app_store):
    s, c = _job(app_store)
    _, (job,) = app_store.create_jobs([(s["id"], c["id"])])
    _claim(app_store, job["id"])
    problem = {"type": "about:blank", "title": "t", "status": 422, "detail": "d", "errors": [{"field": "z", "reason": "r"}]}
    assert app_store.finish_job(job["id"], "failed", worker_id=W1, error=problem)
    assert app_store.get_job(job["id"])["error"] == problem
    assert app_store.get_result(job["id"]) is None


def test_canceled_job_is_never_marked_succeeded(app_store):
    s, c = _job(app_store)
    _, (a, b) = app_store.create_jobs([(s["id"], c["id"])] * 2)
    assert app_store.cancel_job(a["id"]) == "queued"
    assert _claim(app_store, a["id"]) is False
    _claim(app_store, b["id"])
    assert app_store.cancel_job(b["id"]) == "running"
    assert app_store.renew_leases(W1, 30.0) == set()  # the holder learns of the cancel at its next heartbeat
    assert app_store.finish_job(b["id"], "succeeded", worker_id=W1, result={}) is False
    assert app_store.finish_job(b["id"], "failed", worker_id=W1, error={}) is False
    assert app_store.get_job(b["id"])["status"] == "canceled"
    assert app_store.get_result(b["id"]) is None
    assert app_store.cancel_job(b["id"]) is None


def test_cancel_racing_a_claim_always_cancels(app_store):
    """Cancel is one conditional update: whether the claim came first or not, it succeeds."""
    import threading

    s, c = _job(app_store)
    _, jobs = app_store.create_jobs([(s["id"], c["id"])] * 40)
    answers: dict[str, str | None] = {}

    def claimer():
        for j in jobs:
            app_store.claim_jobs([j["id"]], W1, 30.0)

    t = threading.Thread(target=claimer)
    t.start()
    for j in jobs:
        answers[j["id"]] = app_store.cancel_job(j["id"])
    t.join()
    assert all(v in ("queued", "running") for v in answers.values()), answers
    assert all(app_store.get_job(j["id"])["status"] == "canceled" for j in jobs)


def test_expired_lease_is_requeued_with_backoff_then_failed(app_store):
    import time

    s, c = _job(app_store)
    _, (job,) = app_store.create_jobs([(s["id"], c["id"])])
    jid = job["id"]
    assert _claim(app_store, jid, W1, lease=2.0)
    assert app_store.requeue_expired(**RETRY) == ([], [])  # the lease is live
    time.sleep(2.1)
    assert app_store.requeue_expired(**{**RETRY, "backoff_seconds": 3600.0}) == ([jid], [])
    j = app_store.get_job(jid)
    assert j["status"] == "queued" and j["worker_id"] is None and j["attempts"] == 1
    assert j["failure_reason"].startswith("lease expired") and j["dispatched_at"] is None
    assert app_store.finish_job(jid, "succeeded", worker_id=W1, result={}) is False  # the lost holder is too late
    assert _claim(app_store, jid, W2) is False  # backoff: not before an hour from now
    assert app_store.dispatchable_jobs(stale_seconds=None) == []
    for attempt in (2, 3):
        app_store.requeue_expired(**RETRY)
        with app_store.engine.begin() as conn:  # let the backoff pass
            from app.store.sql import jobs_t
            from sqlalchemy import update

            conn.execute(update(jobs_t).where(jobs_t.c.id == jid).values(not_before=None))
        assert app_store.dispatchable_jobs(stale_seconds=None) == [jid]
        assert _claim(app_store, jid, W2, lease=0.05)
        assert app_store.get_job(jid)["attempts"] == attempt
        time.sleep(0.1)  # the lease has run out
    assert app_store.requeue_expired(**RETRY) == ([], [jid])
    j = app_store.get_job(jid)
    assert j["status"] == "failed" and j["error"] == PROBLEM and j["attempts"] == 3


def test_claim_returns_the_inputs_of_the_jobs_it_claimed(app_store):
    s, c = _job(app_store)
    _, (a, b, d) = app_store.create_jobs([(s["id"], c["id"])] * 3)
    assert app_store.cancel_job(b["id"]) == "queued"
    claims = app_store.claim([d["id"], a["id"], b["id"], a["id"]], W1, 30.0)
    assert claims == [Claim(d["id"], s["id"], c["id"]), Claim(a["id"], s["id"], c["id"])]  # in the order asked
    assert app_store.claim([a["id"], d["id"]], W2, 30.0) == []


def test_finish_jobs_answers_each_outcome_in_one_transaction(app_store):
    s, c = _job(app_store)
    _, (a, b, d, e, f) = app_store.create_jobs([(s["id"], c["id"])] * 5)
    app_store.claim_jobs([a["id"], b["id"], d["id"], e["id"]], W1, 30.0)
    assert app_store.finish_job(e["id"], "succeeded", worker_id=W1, result={"e": 1}) is True
    assert app_store.cancel_job(d["id"]) == "running"
    outcomes = [Outcome(a["id"], "succeeded", {"a": 1}, {"curve": [36.0, None]}),
                Outcome(b["id"], "failed", error=PROBLEM),
                Outcome(d["id"], "succeeded", {"d": 1}),  # canceled meanwhile: discarded
                Outcome(e["id"], "succeeded", {"e": 2}),  # a replay: True, nothing written again
                Outcome(f["id"], "succeeded", {"f": 1}),  # never claimed
                Outcome(a["id"], "failed", error=PROBLEM)]  # a second, different outcome of a
    assert app_store.finish_jobs(outcomes, worker_id=W1) == [True, True, False, True, False, False]
    assert app_store.get_result(a["id"]) == {"a": 1} and app_store.get_result_arrays(a["id"])["curve"][0] == 36.0
    assert app_store.get_job(b["id"])["error"] == PROBLEM and app_store.get_result(b["id"]) is None
    assert app_store.get_job(d["id"])["status"] == "canceled" and app_store.get_result(d["id"]) is None
    assert app_store.get_result(e["id"]) == {"e": 1} and app_store.get_job(f["id"])["status"] == "queued"
    assert app_store.finish_jobs([Outcome(a["id"], "succeeded")], worker_id=W2) == [False]  # not the holder
    # a result the store cannot hold writes none of the lot
    _, (g, h) = app_store.create_jobs([(s["id"], c["id"])] * 2)
    app_store.claim_jobs([g["id"], h["id"]], W1, 30.0)
    with pytest.raises(Exception):
        app_store.finish_jobs([Outcome(g["id"], "succeeded", {"g": 1}),
                               Outcome(h["id"], "succeeded", {"not json": {1, 2}})], worker_id=W1)
    assert app_store.get_job(g["id"])["status"] == "running" and app_store.get_result(g["id"]) is None


def test_release_job_and_release_leases(app_store):
    s, c = _job(app_store)
    _, (a, b, d) = app_store.create_jobs([(s["id"], c["id"])] * 3)
    assert app_store.claim_jobs([a["id"], b["id"], d["id"]], W1, 30.0) == [a["id"], b["id"], d["id"]]
    assert app_store.release_job(a["id"], W2, "worker crashed", **RETRY) is None  # not the holder
    assert app_store.release_job(a["id"], W1, "worker crashed", **RETRY) == "queued"
    assert app_store.get_job(a["id"])["failure_reason"] == "worker crashed"
    assert app_store.release_job(b["id"], W1, "worker crashed", **{**RETRY, "max_attempts": 1}) == "failed"
    assert app_store.get_job(b["id"])["error"] == PROBLEM
    assert app_store.renew_leases(W1, 30.0) == {d["id"]}
    assert app_store.release_leases(W1) == [d["id"]]
    j = app_store.get_job(d["id"])
    assert j["status"] == "queued" and j["attempts"] == 0 and j["worker_id"] is None


def test_dispatch_bookkeeping(app_store):
    import time

    s, c = _job(app_store)
    _, (a, b) = app_store.create_jobs([(s["id"], c["id"])] * 2)
    assert app_store.dispatchable_jobs(stale_seconds=None) == []  # handed over at creation
    app_store.set_dispatched([b["id"]], False)
    assert app_store.dispatchable_jobs(stale_seconds=None) == [b["id"]]
    time.sleep(0.05)
    assert app_store.dispatchable_jobs(stale_seconds=0.01) == [a["id"]]  # handed over, long ago
    app_store.set_dispatched([a["id"], b["id"]])
    assert app_store.dispatchable_jobs(stale_seconds=3600) == []


def test_batches_count_each_status(app_store):
    s, c = _job(app_store)
    batch_id, jobs = app_store.create_jobs([(s["id"], c["id"])] * 4, batch=True)
    ids = [j["id"] for j in jobs]
    _claim(app_store, ids[0])
    _claim(app_store, ids[1])
    app_store.finish_job(ids[1], "succeeded", worker_id=W1, result={})
    app_store.cancel_job(ids[3])
    b = app_store.get_batch(batch_id)
    assert b["total"] == 4
    assert b["counts"] == {"queued": 1, "running": 1, "succeeded": 1, "failed": 0, "canceled": 1}
    assert app_store.get_batch("missing") is None


def test_a_store_from_before_leases_gets_the_columns(tmp_path):
    from sqlalchemy import create_engine, text

    path = tmp_path / "old.sqlite3"
    eng = create_engine(f"sqlite:///{path}")
    with eng.begin() as c:
        c.execute(text("CREATE TABLE jobs (id VARCHAR(32) PRIMARY KEY, status VARCHAR(16), attempts INTEGER)"))
    eng.dispose()
    store = SqlStore(f"sqlite:///{path}")
    store.initialize()
    from sqlalchemy import inspect

    cols = {c["name"] for c in inspect(store.engine).get_columns("jobs")}
    assert {"worker_id", "lease_expires_at", "not_before", "dispatched_at", "failure_reason"} <= cols
    store.dispose()


def test_series_values_are_stored_as_float64_bytes(app_store):
    from sqlalchemy import select

    from app.store.sql import series_t, unpack_values

    s = app_store.create_series([SERIES, dict(SERIES, subject_id="S2", values=[36.1, 36.2, 36.3])])
    assert s[0]["values"] == [36.5, None, 36.7] and s[1]["values"] == [36.1, 36.2, 36.3]
    with app_store.engine.connect() as c:
        payload, data = c.execute(select(series_t.c.payload, series_t.c.values_data)
                                  .where(series_t.c.id == s[0]["id"])).one()
    assert "values" not in payload and unpack_values(data)[[0, 2]].tolist() == [36.5, 36.7]
    assert [app_store.get_series(r["id"])["values"] for r in s] == [[36.5, None, 36.7], [36.1, 36.2, 36.3]]


@pytest.mark.parametrize("backend", ["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def test_a_store_from_before_binary_series_reads_its_json_series(tmp_path, backend):
    from datetime import datetime, timezone

    from sqlalchemy import Column, DateTime, MetaData, String, Table, create_engine, insert, text

    from app.store.sql import JsonType

    if backend == "sqlite":
        url, schema = f"sqlite:///{tmp_path / 'old.sqlite3'}", None
    else:
        reason = _pg_available()
        if reason:
            skip_unless_ci(reason)
        url, schema = PG_URL, f"aqf_test_{uuid.uuid4().hex[:12]}"
    old = Table("series", MetaData(schema=schema), Column("id", String(32), primary_key=True),
                Column("owner", String(200)), Column("subject_id", String(200)),
                Column("created_at", DateTime(timezone=True), nullable=False), Column("payload", JsonType))
    eng = create_engine(url)
    with eng.begin() as c:
        if schema:
            c.execute(text(f'CREATE SCHEMA "{schema}"'))
        old.create(c)
        c.execute(insert(old), [{"id": "a" * 32, "owner": "t", "subject_id": "S1",
                                 "created_at": datetime.now(timezone.utc), "payload": SERIES}])
    eng.dispose()
    store = SqlStore(url, schema=schema)
    try:
        store.initialize()
        assert store.get_series("a" * 32, owner="t")["values"] == [36.5, None, 36.7]
        new = store.create_series([dict(SERIES, values=[36.0, None, None])], owner="t")[0]
        assert store.get_series(new["id"], owner="t")["values"] == [36.0, None, None]
    finally:
        store.drop()
        store.dispose()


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


def _rows(store, table) -> int:
    from sqlalchemy import func, select

    with store.engine.connect() as c:
        return int(c.execute(select(func.count()).select_from(table)).scalar_one())


def test_a_submission_stores_its_series_configs_jobs_batch_and_webhooks(app_store):
    import struct

    from sqlalchemy import select

    from app.store.base import NewJob
    from app.store.sql import series_t

    old = app_store.create_series([SERIES], owner="lab")[0]
    config = app_store.create_config({"name": "stored"}, owner="lab")
    a = dict(SERIES, subject_id="A", values=[36.25, None, float("nan"), 37.0])
    b = dict(SERIES, subject_id=None, values=[35.5])
    batch_id, jobs = app_store.create_submission(
        [a, b], [{"name": "inline"}],
        [NewJob(0, config["id"], "https://example.org/a"), NewJob(1, 0), NewJob(old["id"], 0)],
        batch=True, batch_callback_url="https://example.org/batch", owner="lab")
    new_a, new_b = jobs[0]["series_id"], jobs[1]["series_id"]
    inline = jobs[1]["config_id"]
    assert [(j["series_id"], j["config_id"]) for j in jobs] == [(new_a, config["id"]), (new_b, inline),
                                                                 (old["id"], inline)]
    assert len({new_a, new_b, old["id"]}) == 3 and inline != config["id"]
    assert app_store.get_config(inline, owner="lab")["config"] == {"name": "inline"}
    for job in jobs:
        stored = app_store.get_job(job["id"], owner="lab")
        assert stored == job
        assert stored["status"] == "queued" and stored["attempts"] == 0 and stored["batch_id"] == batch_id
        assert stored["dispatched_at"] == stored["created_at"] and stored["owner"] == "lab"
        assert all(stored[k] is None for k in ("started_at", "finished_at", "error", "worker_id",
                                               "lease_expires_at", "heartbeat_at", "not_before", "failure_reason"))
    assert app_store.get_batch(batch_id, owner="lab")["total"] == 3
    assert app_store.get_series(new_a, owner="lab")["values"] == [36.25, None, None, 37.0]
    assert app_store.get_series(new_b, owner="lab")["subject_id"] is None
    with app_store.engine.connect() as c:  # the stored columns, read back without the store's readers
        subject, payload, data = c.execute(select(series_t.c.subject_id, series_t.c.payload, series_t.c.values_data)
                                           .where(series_t.c.id == new_a)).one()
    assert subject == "A" and payload == {k: v for k, v in a.items() if k != "values"}
    assert bytes(data)[:8] + bytes(data)[24:] == struct.pack("<2d", 36.25, 37.0)
    assert app_store.get_webhook(f"job:{jobs[0]['id']}") == {"url": "https://example.org/a", "state": "pending",
                                                             "attempts": []}
    assert app_store.get_webhook(f"job:{jobs[1]['id']}") is None
    assert app_store.get_webhook(f"batch:{batch_id}")["url"] == "https://example.org/batch"


@pytest.mark.parametrize("where", ["series", "jobs"])
def test_a_submission_that_fails_midway_stores_nothing(app_store, where):
    from sqlalchemy.exc import IntegrityError, StatementError

    from app.store.base import NewJob
    from app.store.sql import batches_t, configs_t, jobs_t, series_t, webhooks_t

    config = app_store.create_config({})
    tables = (series_t, configs_t, batches_t, jobs_t, webhooks_t)
    before = [_rows(app_store, t) for t in tables]
    series = [dict(SERIES, subject_id=f"S{i}") for i in range(50)]
    jobs = [NewJob(i, config["id"], "https://example.org/cb") for i in range(50)]
    if where == "series":  # the 31st series cannot be written, after the first 30
        series[30] = dict(SERIES, gaps={object()})
        error: tuple = (TypeError, StatementError)
    else:  # the last job names a config that does not exist, after every series was written
        jobs[-1] = NewJob(49, "f" * 32)
        error = (IntegrityError,)
    with pytest.raises(error):
        app_store.create_submission(series, [{"name": "inline"}], jobs, batch=True,
                                    batch_callback_url="https://example.org/batch")
    assert [_rows(app_store, t) for t in tables] == before


@pytest.mark.parametrize("app_store", [pytest.param("postgresql", marks=pytest.mark.postgres)], indirect=True)
def test_postgresql_compresses_series_values_with_lz4(app_store):
    """A PostgreSQL column setting (SQLite has no per-column compression)."""
    from sqlalchemy import text

    with app_store.engine.connect() as c:
        method = c.execute(text("SELECT attcompression FROM pg_attribute WHERE attrelid = "
                                "CAST(:t AS regclass) AND attname = 'values_data'"),
                           {"t": f'"{app_store.schema}".series'}).scalar_one()
    assert method == "l"


def test_rows_written_by_copy_or_executemany_are_those_of_sqlalchemys_insert(app_store):
    """The same series and job written by SQLAlchemy's INSERT and by the submission's writer
    (binary COPY on PostgreSQL, the driver's executemany on SQLite) read back as the same
    text in every column but the id."""
    from datetime import datetime, timezone

    from sqlalchemy import insert

    from app.store.sql import JOBS_WRITTEN, SERIES_WRITTEN, jobs_t, pack_values, series_t

    config = app_store.create_config({})
    at = datetime(2024, 3, 1, 12, 30, 15, 123456, tzinfo=timezone.utc)
    series = {"owner": "lab", "subject_id": "S\u00e9", "created_at": at, "payload": {"unit": "Cel", "gaps": [1, 2]},
              "values_data": pack_values([36.5, None, 1e-300])}
    job = {"owner": None, "batch_id": None, "config_id": config["id"], "status": "queued", "created_at": at,
           "attempts": 0, "dispatched_at": at}
    ids = {"by_insert": ("a" * 32, "b" * 32), "by_writer": ("c" * 32, "d" * 32)}
    with app_store.engine.begin() as c:
        sid, jid = ids["by_insert"]
        c.execute(insert(series_t), [dict(series, id=sid)])
        c.execute(insert(jobs_t), [dict(job, id=jid, series_id=sid)])
        sid, jid = ids["by_writer"]
        app_store._write_rows(c, series_t, SERIES_WRITTEN, [dict(series, id=sid)])
        app_store._write_rows(c, jobs_t, JOBS_WRITTEN, [dict(job, id=jid, series_id=sid)])

    def as_text(table, record_id):
        cast = "" if app_store.is_sqlite else "::text"
        cols = ", ".join(f"{col.name}{cast}" for col in table.columns if col.name != "id")
        with app_store.engine.connect() as c:
            return c.exec_driver_sql(f"SELECT {cols} FROM {app_store._table_name(table)} "
                                     f"WHERE id = '{record_id}'").one()

    (s1, j1), (s2, j2) = ids["by_insert"], ids["by_writer"]
    assert as_text(series_t, s1) == as_text(series_t, s2)
    assert as_text(jobs_t, j1)[:2] + as_text(jobs_t, j1)[3:] == as_text(jobs_t, j2)[:2] + as_text(jobs_t, j2)[3:]


def test_the_webhooks_of_finished_jobs_are_found_in_one_query_and_sent_once(app_store, monkeypatch):
    """notify_finished asks the store once for a lot of finished jobs (pending_webhooks: one
    SELECT for jobs without any callback); only a job with its own callback is claimed and
    sent, a batch's callback once, when its last job has finished; a second notice sends nothing."""
    from sqlalchemy import event

    import app.domain.notify as notify
    from app.settings import Settings

    s = app_store.create_series([SERIES])[0]
    c = app_store.create_config({"name": "c"})
    batch_id, in_batch = app_store.create_jobs([(s["id"], c["id"])] * 3, batch=True)
    _, singles = app_store.create_jobs([(s["id"], c["id"])] * 2)
    app_store.set_webhook(f"job:{singles[0]['id']}", "https://receiver.example/job")
    app_store.set_webhook(f"batch:{batch_id}", "https://receiver.example/batch")
    ids = [j["id"] for j in in_batch + singles]
    statements: list[str] = []
    event.listen(app_store.engine, "before_cursor_execute", lambda *a: statements.append(a[2]))
    sent: list[tuple[str, dict]] = []
    monkeypatch.setattr(notify, "_send", lambda store, settings, target, url, payload: sent.append((target, payload)))
    settings = Settings(webhook_secret="whsec_" + "A" * 32)
    assert app_store.claim_jobs(ids, W1, 30.0) == ids
    assert app_store.finish_jobs([Outcome(ids[0], "succeeded", {"a": 1})], worker_id=W1) == [True]
    statements.clear()
    notify.notify_finished(app_store, settings, [singles[1]["id"]])  # no callback of its own or of a batch
    assert sent == [] and len(statements) == 1
    notify.notify_finished(app_store, settings, [ids[0]])  # its batch not finished yet
    assert sent == []
    rows = {r["id"]: r for r in app_store.pending_webhooks(ids)}
    assert set(rows) == set(ids[:4]) and rows[singles[0]["id"]]["job_hook"] and not rows[ids[0]]["job_hook"]
    assert all(rows[j]["batch_hook"] for j in ids[:3]) and rows[singles[0]["id"]]["batch_id"] is None
    assert app_store.finish_jobs([Outcome(j, "succeeded", {"a": 1}) for j in ids[1:]], worker_id=W1) == [True] * 4
    notify.notify_finished(app_store, settings, ids[1:])
    assert sorted(target for target, _ in sent) == sorted([f"job:{singles[0]['id']}", f"batch:{batch_id}"])
    batch_payload = next(p for t, p in sent if t.startswith("batch:"))
    assert batch_payload["data"]["counts"]["succeeded"] == 3
    sent.clear()
    notify.notify_finished(app_store, settings, ids)  # claimed already: sent once
    assert sent == []


def test_results_and_series_of_a_page_are_read_in_one_query_each_and_only_the_owners(app_store):
    from app.store.tenant import TenantStore

    mine, theirs = TenantStore(app_store, "lab-a"), TenantStore(app_store, "lab-b")
    s = app_store.create_series([SERIES, {**SERIES, "subject_id": "S2"}], owner="lab-a")
    c = app_store.create_config({"name": "c"}, owner="lab-a")
    _, jobs = app_store.create_jobs([(s[0]["id"], c["id"]), (s[1]["id"], c["id"])], owner="lab-a")
    ids = [j["id"] for j in jobs]
    assert app_store.claim_jobs(ids, W1, 30.0) == ids
    assert app_store.finish_jobs([Outcome(ids[0], "succeeded", {"a": 1}), Outcome(ids[1], "failed", error=PROBLEM)],
                                 worker_id=W1) == [True, True]
    assert mine.get_results(ids) == {ids[0]: {"a": 1}} and theirs.get_results(ids) == {}
    series = mine.get_series_many([s[1]["id"], s[0]["id"], s[1]["id"]])
    assert set(series) == {s[0]["id"], s[1]["id"]}
    assert series[s[1]["id"]] == app_store.get_series(s[1]["id"]) and theirs.get_series_many([s[0]["id"]]) == {}
