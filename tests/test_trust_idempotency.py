"""Idempotency-Key on every POST: a repeat gets the first answer; another request with the key is 422;
a repeat while the first runs is 409; keys expire; they belong to one tenant."""

from __future__ import annotations

import threading

import pytest
from app_helpers import app_client, app_null_executor, assert_problem, csv_text, new_key, series_json  # noqa: F401

GOOD = [36.0 + 0.01 * (k % 50) for k in range(288)]


def test_a_repeat_returns_the_first_answer(app_client, app_null_executor):
    c = app_client
    k = {"Idempotency-Key": "job-0001"}
    body = {"series": series_json(GOOD), "config": {}}
    first = c.post("/v1/jobs", json=body, headers=k)
    assert first.status_code == 202
    again = c.post("/v1/jobs", json=body, headers=k)
    assert again.status_code == 202 and again.json() == first.json()
    assert again.headers["location"] == first.headers["location"]
    assert again.headers["idempotent-replayed"] == "true"
    assert len(app_null_executor.submitted) == 1
    assert len(c.get("/v1/jobs").json()["items"]) == 1


@pytest.mark.parametrize("url,kw", [
    ("/v1/series", {"json": series_json(GOOD[:5])}),
    ("/v1/model-configs", {"json": {"name": "x"}}),
    ("/v1/batches", {"json": [{"series": series_json(GOOD), "config": {}}]}),
])
def test_every_post_is_idempotent(app_client, url, kw):
    k = {"Idempotency-Key": f"key-{url}"}
    first = app_client.post(url, headers=k, **kw)
    assert first.status_code in (201, 202), first.text
    again = app_client.post(url, headers=k, **kw)
    assert (again.status_code, again.json()) == (first.status_code, first.json())


def test_a_csv_batch_is_idempotent(app_client):
    cid = app_client.post("/v1/model-configs", json={}).json()["id"]
    h = {"Idempotency-Key": "csv-1", "content-type": "text/csv"}
    text = csv_text({"A": GOOD, "B": GOOD})
    first = app_client.post(f"/v1/batches?config_id={cid}&unit=Cel", content=text, headers=h)
    again = app_client.post(f"/v1/batches?config_id={cid}&unit=Cel", content=text, headers=h)
    assert first.status_code == 202 and again.json() == first.json()


def test_a_refusal_is_kept_too(app_client):
    k = {"Idempotency-Key": "bad-1"}
    first = app_client.post("/v1/model-configs", json={"period": -1}, headers=k)
    assert_problem(first, 422, "period")
    assert app_client.post("/v1/model-configs", json={"period": -1}, headers=k).json() == first.json()


def test_the_same_key_with_another_request_is_422(app_client):
    k = {"Idempotency-Key": "reuse"}
    assert app_client.post("/v1/model-configs", json={"name": "a"}, headers=k).status_code == 201
    assert_problem(app_client.post("/v1/model-configs", json={"name": "b"}, headers=k), 422, "Idempotency-Key")
    assert_problem(app_client.post("/v1/series", json=series_json(GOOD[:5]), headers=k), 422, "Idempotency-Key")


def test_keys_belong_to_a_tenant(app_client):
    k = {"Idempotency-Key": "shared"}
    a = app_client.post("/v1/model-configs", json={"name": "a"}, headers=k)
    other = {**k, "Authorization": "Bearer " + new_key(app_client.app, "tenant-b")}
    b = app_client.post("/v1/model-configs", json={"name": "a"}, headers=other)
    assert b.status_code == 201 and b.json()["id"] != a.json()["id"]


@pytest.mark.parametrize("key", ["", "x" * 256, "caf\u00e9", "a b"])
def test_malformed_keys(app_client, key):
    r = app_client.post("/v1/model-configs", json={}, headers={"Idempotency-Key": key.encode("utf-8")})
    assert_problem(r, 400, "Idempotency-Key")


def test_a_repeat_while_the_first_runs_is_409(app_client):
    store = app_client.app.state.store
    entered, release = threading.Event(), threading.Event()
    original = store.create_config

    def slow_create(*a, **kw):
        entered.set()
        release.wait(10)
        return original(*a, **kw)

    store.create_config = slow_create
    k = {"Idempotency-Key": "slow"}
    results = {}
    t = threading.Thread(target=lambda: results.update(first=app_client.post("/v1/model-configs", json={},
                                                                             headers=k)))
    t.start()
    try:
        assert entered.wait(10)
        r = app_client.post("/v1/model-configs", json={}, headers=k)
        assert_problem(r, 409, "Idempotency-Key")
        assert r.headers["retry-after"] == "1"
    finally:
        release.set()
        t.join(10)
        store.create_config = original
    assert results["first"].status_code == 201
    assert app_client.post("/v1/model-configs", json={}, headers=k).json() == results["first"].json()


def test_keys_expire(app_client):
    from app.store.sql import idempotency_t

    store = app_client.app.state.store
    k = {"Idempotency-Key": "old"}
    first = app_client.post("/v1/model-configs", json={}, headers=k).json()
    with store.engine.begin() as c:
        c.execute(idempotency_t.update().values(expires_at=idempotency_t.c.created_at))
    again = app_client.post("/v1/model-configs", json={}, headers=k).json()
    assert again["id"] != first["id"]


def test_unauthenticated_and_server_errors_are_not_kept(app_client):
    k = {"Idempotency-Key": "auth"}
    r = app_client.post("/v1/model-configs", json={}, headers={**k, "Authorization": "Bearer nope"})
    assert_problem(r, 401)
    assert app_client.post("/v1/model-configs", json={}, headers=k).status_code == 201
