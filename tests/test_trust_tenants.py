"""API keys, tenants, quotas and erasure over the TestClient (no worker runs)."""

from __future__ import annotations

import pytest
from app_helpers import START, NullExecutor, app_client, app_null_executor, assert_problem, csv_text, new_key, series_json  # noqa: F401

GOOD = [36.0 + 0.01 * (k % 50) for k in range(288)]


def make_client(tmp_path, **settings_kw):
    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.settings import Settings

    settings = Settings(database_url=f"sqlite:///{tmp_path / 'tenants.sqlite3'}", workers=1, **settings_kw)
    return TestClient(create_app(settings, executor=NullExecutor()), base_url="http://127.0.0.1")


def auth(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


# ----------------------------------------------------------------------------- keys
@pytest.mark.parametrize("header", [None, "Bearer", "Basic dXNlcjpwdw==", "Bearer nonsense",
                                    "Bearer aqf_000000000000_" + "A" * 43])
def test_every_v1_route_needs_a_valid_key(app_client, header):
    headers = {"Authorization": header} if header else {}
    app_client.headers.pop("Authorization")
    for method, url in [("GET", "/v1/jobs"), ("POST", "/v1/series"), ("GET", "/v1/series/abc"),
                        ("DELETE", "/v1/series/abc"), ("POST", "/v1/model-configs"), ("GET", "/v1/model-configs/a"),
                        ("POST", "/v1/jobs"), ("GET", "/v1/jobs/abc"), ("DELETE", "/v1/jobs/abc"),
                        ("GET", "/v1/jobs/abc/result"), ("POST", "/v1/batches"), ("GET", "/v1/batches/abc")]:
        r = app_client.request(method, url, headers=headers, json={})
        assert_problem(r, 401, "authorization")
        assert r.headers["www-authenticate"].startswith("Bearer")
    assert app_client.get("/healthz").status_code == 200


def test_a_revoked_key_fails_at_its_next_request(app_client):
    from app.domain.keys import KEY_PATTERN

    store = app_client.app.state.store
    key = new_key(app_client.app, "tenant-r")
    assert app_client.get("/v1/jobs", headers=auth(key)).status_code == 200
    assert store.revoke_api_key(KEY_PATTERN.fullmatch(key)["id"])
    r = app_client.get("/v1/jobs", headers=auth(key))
    assert_problem(r, 401, "authorization")
    assert 'error="invalid_token"' in r.headers["www-authenticate"]


def test_only_a_hash_of_the_key_is_stored(app_client):
    key = new_key(app_client.app, "tenant-h")
    (record,) = [k for k in app_client.app.state.store.list_api_keys() if k["tenant"] == "tenant-h"]
    secret = key.rsplit("_", 1)[1]
    assert secret not in str(record) and len(record["secret_sha256"]) == 64
    wrong = key[:-1] + ("A" if key[-1] != "A" else "B")
    assert_problem(app_client.get("/v1/jobs", headers=auth(wrong)), 401)


def test_keys_cli_create_list_revoke(tmp_path, monkeypatch, capsys):
    from app.cli import main
    from app.settings import get_settings

    monkeypatch.setenv("AQF_DATABASE_URL", f"sqlite:///{tmp_path / 'k.sqlite3'}")
    get_settings.cache_clear()
    try:
        assert main(["keys", "create", "--name", "lab-1", "--tenant", "lab"]) == 0
        key = capsys.readouterr().out.strip()
        assert key.startswith("aqf_")
        assert main(["keys", "list"]) == 0
        listing = capsys.readouterr().out
        assert "lab-1\tlab" in listing and "active" in listing and key.rsplit("_", 1)[1] not in listing
        assert main(["keys", "revoke", "lab-1"]) == 0
        assert main(["keys", "list"]) == 0
        assert "revoked" in capsys.readouterr().out
        assert main(["keys", "create", "--name", "bad name"]) == 2
    finally:
        get_settings.cache_clear()


def test_serve_refuses_without_keys_off_loopback(tmp_path):
    from app.cli import serve_refusal
    from app.settings import Settings

    from app_helpers import store_key

    url = f"sqlite:///{tmp_path / 's.sqlite3'}"
    assert serve_refusal(Settings(database_url=url, auth="disabled"), "127.0.0.1") is None
    assert serve_refusal(Settings(database_url=url, auth="disabled"), "::1") is None
    assert "loopback" in serve_refusal(Settings(database_url=url, auth="disabled"), "0.0.0.0")
    assert "no active API key" in serve_refusal(Settings(database_url=url), "0.0.0.0")
    assert serve_refusal(Settings(database_url=url), "127.0.0.1") is None
    store_key(url)
    assert serve_refusal(Settings(database_url=url), "0.0.0.0") is None


def test_disabled_auth_is_one_local_tenant(tmp_path):
    with make_client(tmp_path, auth="disabled") as c:
        r = c.post("/v1/series", json=series_json(GOOD[:5]))
        assert r.status_code == 201
        assert c.app.state.store.get_series(r.json()["ids"][0])["owner"] == "local"


# ----------------------------------------------------------------------------- tenant isolation
def test_another_tenants_ids_are_not_found(app_client):
    a = app_client
    sid = a.post("/v1/series", json=series_json(GOOD)).json()["ids"][0]
    cid = a.post("/v1/model-configs", json={}).json()["id"]
    jid = a.post("/v1/jobs", json={"series_id": sid, "config_id": cid}).json()["id"]
    bid = a.post("/v1/batches", json=[{"series_id": sid, "config_id": cid}]).json()["id"]
    b = auth(new_key(a.app, "tenant-b"))
    for url, field in [(f"/v1/series/{sid}", "id"), (f"/v1/model-configs/{cid}", "id"), (f"/v1/jobs/{jid}", "id"),
                       (f"/v1/jobs/{jid}/result", "id"), (f"/v1/batches/{bid}", "id"),
                       (f"/v1/jobs/{jid}/plot.svg", "id"), (f"/v1/jobs/{jid}/plot.png", "id"),
                       (f"/v1/jobs/{jid}/report", "id"), (f"/v1/batches/{bid}/report", "id"),
                       (f"/v1/batches/{bid}/results", "id"), (f"/v1/batches/{bid}/results.csv", "id")]:
        assert_problem(a.get(url, headers=b), 404, field)
    assert_problem(a.delete(f"/v1/jobs/{jid}", headers=b), 404, "id")
    assert_problem(a.delete(f"/v1/series/{sid}", headers=b), 404, "id")
    assert_problem(a.post("/v1/jobs", json={"series_id": sid, "config": {}}, headers=b), 404, "series_id")
    assert_problem(a.post("/v1/jobs", json={"series": series_json(GOOD), "config_id": cid}, headers=b), 404,
                   "config_id")
    assert_problem(a.post("/v1/batches", json=[{"series_id": sid, "config_id": cid}], headers=b), 404, "series_id")
    r = a.post(f"/v1/batches?config_id={cid}&unit=Cel", content=csv_text({"A": GOOD}),
               headers={**b, "content-type": "text/csv"})
    assert_problem(r, 404, "config_id")
    assert a.get("/v1/jobs", headers=b).json()["items"] == []
    assert a.get(f"/v1/jobs?batch={bid}", headers=b).json()["items"] == []
    # the owner still sees all of it, and nothing of b's
    batch_jobs = [j["id"] for j in a.get(f"/v1/jobs?batch={bid}").json()["items"]]
    assert len(batch_jobs) == 1
    assert [j["id"] for j in a.get("/v1/jobs").json()["items"]] == [jid, *batch_jobs]
    assert a.get(f"/v1/series/{sid}").status_code == 200
    assert a.get(f"/v1/jobs/{jid}").json()["status"] == "queued"


def test_the_arrays_recomputed_on_reading_come_from_the_tenants_own_series(app_client):
    """Two tenants' succeeded jobs stored as workers store them (the summary; the per-sample
    arrays recomputed when read): each tenant's result, plot and report are drawn from its
    own series and theta, the other tenant's job is not found on any of them, and the
    store's tenant view gives no result of another tenant's job to recompute."""
    import json

    from app_helpers import simulated

    from app.domain.jobs import run_job, run_job_stored, stored_result
    from app.domain.results import ARRAY_FIELDS, OPTIONAL_ARRAY_FIELDS
    from app.store.tenant import TenantStore

    store, a, b = app_client.app.state.store, app_client, auth(new_key(app_client.app, "tenant-b"))
    jobs = {}
    for headers, seed in (({}, 61), (b, 62)):
        values = simulated(seed=seed)
        jid = a.post("/v1/jobs", json={"series": series_json(values), "config": {}}, headers=headers).json()["id"]
        job = store.get_job(jid)
        series = {k: v for k, v in store.get_series(job["series_id"]).items() if k not in ("id", "owner", "created_at")}
        config = store.get_config(job["config_id"])["config"]
        stored = run_job_stored(series, config)
        assert store.claim_jobs([jid], "w1", 30.0) == [jid]
        assert store.finish_job(jid, "succeeded", worker_id="w1", result=stored.summary, arrays=stored.arrays)
        jobs[jid] = (headers, run_job(series, config))
    (ja, (_, doc_a)), (jb, (_, doc_b)) = jobs.items()
    assert doc_a["circadian"]["curve"] != doc_b["circadian"]["curve"]
    for jid, (headers, doc) in jobs.items():
        result = a.get(f"/v1/jobs/{jid}/result", headers=headers).json()
        assert {k: v for k, v in result["theta"].items() if k in doc["theta"]} == doc["theta"]
        for section, key in ARRAY_FIELDS + OPTIONAL_ARRAY_FIELDS:  # every per-sample array, bit for bit
            got, want = result, doc
            for name in (*section, key):
                got, want = got[name], want[name]
            assert json.dumps(got) == json.dumps(want), (section, key)
        assert a.get(f"/v1/jobs/{jid}/plot.svg", headers=headers).status_code == 200
        assert a.get(f"/v1/jobs/{jid}/report", headers=headers).status_code == 200
    for jid, headers in ((ja, b), (jb, {})):
        for url in (f"/v1/jobs/{jid}/result", f"/v1/jobs/{jid}/plot.svg", f"/v1/jobs/{jid}/report"):
            assert_problem(a.get(url, headers=headers), 404, "id")
    owner_a = store.get_job(ja)["owner"]
    assert stored_result(TenantStore(store, "tenant-b"), store.get_job(ja)) is None
    assert stored_result(TenantStore(store, owner_a), store.get_job(jb)) is None


# ----------------------------------------------------------------------------- quotas
def test_requests_per_minute(tmp_path):
    with make_client(tmp_path, quota_requests_per_minute=3) as c:
        k = auth(new_key(c.app, "busy"))
        other = auth(new_key(c.app, "quiet"))
        assert [c.get("/v1/jobs", headers=k).status_code for _ in range(3)] == [200] * 3
        r = c.get("/v1/jobs", headers=k)
        assert_problem(r, 429, "request")
        assert int(r.headers["retry-after"]) >= 1
        assert c.get("/v1/jobs", headers=other).status_code == 200


def test_queued_jobs_quota(tmp_path):
    with make_client(tmp_path, quota_queued_jobs=2) as c:
        c.headers.update(auth(new_key(c.app, "q")))
        cid = c.post("/v1/model-configs", json={}).json()["id"]
        sid = c.post("/v1/series", json=series_json(GOOD)).json()["ids"][0]
        assert c.post("/v1/jobs", json={"series_id": sid, "config_id": cid}).status_code == 202
        r = c.post("/v1/batches", json=[{"series_id": sid, "config_id": cid}] * 2)
        assert_problem(r, 429, "jobs")
        assert int(r.headers["retry-after"]) > 0
        assert c.post("/v1/jobs", json={"series_id": sid, "config_id": cid}).status_code == 202
        assert_problem(c.post("/v1/jobs", json={"series_id": sid, "config_id": cid}), 429, "series")
        # another tenant has its own queue
        assert c.post("/v1/jobs", json={"series": series_json(GOOD), "config": {}},
                      headers=auth(new_key(c.app, "q2"))).status_code == 202


def test_size_quotas_name_the_setting(tmp_path):
    with make_client(tmp_path, quota_samples_per_series=100, quota_subjects_per_batch=2) as c:
        c.headers.update(auth(new_key(c.app, "s")))
        doc = assert_problem(c.post("/v1/series", json=series_json(GOOD)), 422, "body")
        assert "AQF_QUOTA_SAMPLES_PER_SERIES" in doc["detail"]
        assert_problem(c.post("/v1/jobs", json={"series": series_json(GOOD), "config": {}}), 422, "series")
        cid = c.post("/v1/model-configs", json={}).json()["id"]
        text = csv_text({"A": GOOD[:90], "B": GOOD[:90], "C": GOOD[:90]})
        r = c.post(f"/v1/batches?config_id={cid}&unit=Cel", content=text, headers={"content-type": "text/csv"})
        assert "AQF_QUOTA_SUBJECTS_PER_BATCH" in assert_problem(r, 422, "jobs")["detail"]


# ----------------------------------------------------------------------------- erasure
def test_delete_series_erases_what_is_derived_from_it(app_client, app_null_executor):
    from app.store.sql import jobs_t, result_arrays_t, results_t

    c = app_client
    store = c.app.state.store
    sid = c.post("/v1/series", json=series_json(GOOD)).json()["ids"][0]
    keep = c.post("/v1/series", json=series_json(GOOD, subject="other")).json()["ids"][0]
    cid = c.post("/v1/model-configs", json={}).json()["id"]
    jid = c.post("/v1/jobs", json={"series_id": sid, "config_id": cid}).json()["id"]
    batch = c.post("/v1/batches", json=[{"series_id": sid, "config_id": cid}, {"series_id": keep, "config_id": cid}])
    bid, (bj_erased, bj_kept) = batch.json()["id"], batch.json()["job_ids"]
    assert store.claim_jobs([jid], "w1", 30.0) == [jid]
    assert store.finish_job(jid, "succeeded", worker_id="w1", result={"theta": {}}, arrays={"curve": [36.5]})
    r = c.delete(f"/v1/series/{sid}")
    assert r.status_code == 204 and r.content == b""
    assert_problem(c.get(f"/v1/series/{sid}"), 404)
    assert_problem(c.get(f"/v1/jobs/{jid}"), 404)
    assert_problem(c.get(f"/v1/jobs/{bj_erased}"), 404)
    assert set(app_null_executor.canceled) >= {jid, bj_erased}
    with store.engine.connect() as conn:
        assert conn.execute(results_t.select().where(results_t.c.job_id == jid)).first() is None
        assert conn.execute(result_arrays_t.select().where(result_arrays_t.c.job_id == jid)).first() is None
        assert conn.execute(jobs_t.select().where(jobs_t.c.series_id == sid)).first() is None
    b = c.get(f"/v1/batches/{bid}").json()
    assert b["total"] == 1 and c.get(f"/v1/jobs/{bj_kept}").status_code == 200
    assert_problem(c.delete(f"/v1/series/{sid}"), 404)


def test_delete_series_erases_the_stored_answers_and_webhooks_that_name_it(app_client):
    """An idempotent POST's stored response holds the series' id and summary, a webhook
    delivery the job's id: both go with the series; records about other data stay."""
    from app.store.sql import idempotency_t, webhooks_t

    c = app_client
    store = c.app.state.store
    posted = c.post("/v1/series", json=series_json(GOOD), headers={"Idempotency-Key": "series-1"})
    sid = posted.json()["ids"][0]
    cid = c.post("/v1/model-configs", json={}, headers={"Idempotency-Key": "config-1"}).json()["id"]
    jid = c.post("/v1/jobs", json={"series_id": sid, "config_id": cid}, headers={"Idempotency-Key": "job-1"}).json()["id"]
    bid = c.post("/v1/batches", json=[{"series_id": sid, "config_id": cid}],
                 headers={"Idempotency-Key": "batch-1"}).json()["id"]
    store.set_webhook(f"job:{jid}", "http://127.0.0.1:9/hook")
    store.set_webhook(f"batch:{bid}", "http://127.0.0.1:9/hook")
    store.set_webhook("job:0123456789abcdef0123456789abcdef", "http://127.0.0.1:9/hook")  # another job's
    assert c.delete(f"/v1/series/{sid}").status_code == 204
    with store.engine.connect() as conn:
        keys = {r.key for r in conn.execute(idempotency_t.select())}
        targets = {r.target for r in conn.execute(webhooks_t.select())}
    assert keys == {"config-1"}
    assert targets == {"job:0123456789abcdef0123456789abcdef"}
    again = c.post("/v1/series", json=series_json(GOOD), headers={"Idempotency-Key": "series-1"})
    assert again.status_code == 201 and again.json()["ids"][0] != sid  # a new request, not the erased answer


def test_retention_purges_old_series(app_client):
    from datetime import datetime, timedelta, timezone

    c = app_client
    store = c.app.state.store
    sid = c.post("/v1/series", json=series_json(GOOD)).json()["ids"][0]
    jid = c.post("/v1/jobs", json={"series_id": sid, "config": {}}).json()["id"]
    assert store.purge_before(datetime.now(timezone.utc) - timedelta(days=1)) == 0
    assert store.purge_before(datetime.now(timezone.utc) + timedelta(seconds=1)) == 1
    assert_problem(c.get(f"/v1/series/{sid}"), 404)
    assert_problem(c.get(f"/v1/jobs/{jid}"), 404)
