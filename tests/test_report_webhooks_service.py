"""Webhooks of the running service: signed job.finished and batch.finished events, retries, refusals."""

from __future__ import annotations

import base64
import time

import httpx
import pytest

from app_helpers import LiveServer, assert_problem, csv_text, series_json, simulated
from test_report_webhooks import Receiver

standardwebhooks = pytest.importorskip("standardwebhooks")

SECRET = "whsec_" + base64.b64encode(b"service-secret-key-32-bytes-long").decode()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    folder = tmp_path_factory.mktemp("webhook-server")
    live = LiveServer(f"sqlite:///{folder / 'db.sqlite3'}", folder / "server.log", workers=2,
                      AQF_WEBHOOK_SECRET=SECRET, AQF_WEBHOOK_ALLOW_PRIVATE="true",
                      AQF_WEBHOOK_BASE_DELAY_SECONDS="0.2").start()
    yield live
    live.stop()


def _until(get, done, timeout=120.0):
    deadline = time.monotonic() + timeout
    while True:
        value = get()
        if done(value) or time.monotonic() > deadline:
            return value
        time.sleep(0.2)


def test_job_and_batch_events_are_signed_retried_and_shown(server):
    receiver = Receiver([500, 200])
    verifier = standardwebhooks.Webhook(SECRET)
    try:
        with server.client() as client:
            r = client.post("/v1/jobs", json={"series": series_json(simulated(3)), "config": {},
                                              "callback_url": receiver.url})
            assert r.status_code == 202, r.text
            job_id = r.json()["id"]
            job = _until(lambda: client.get(f"/v1/jobs/{job_id}").json(),
                         lambda j: (j.get("webhook") or {}).get("state") == "done")
            attempts = job["webhook"]["attempts"]
            assert [a["status_code"] for a in attempts] == [500, 200] and attempts[-1]["delivered"]
            events = [verifier.verify(body, {k.lower(): v for k, v in headers.items()})
                      for headers, body in receiver.requests]
            assert events[0] == events[1] and events[0]["type"] == "job.finished"
            assert events[0]["data"]["id"] == job_id and events[0]["data"]["status"] == "succeeded"
            assert "values" not in str(events[0])  # no measurements in an event

            receiver.requests.clear()
            config_id = client.post("/v1/model-configs", json={}).json()["id"]
            r = client.post("/v1/batches", params={"config_id": config_id, "unit": "Cel", "callback_url": receiver.url},
                            content=csv_text({"A": simulated(4), "B": simulated(5), "C": simulated(6)}),
                            headers={"content-type": "text/csv"})
            assert r.status_code == 202, r.text
            batch_id = r.json()["id"]
            batch = _until(lambda: client.get(f"/v1/batches/{batch_id}").json(),
                           lambda b: (b.get("webhook") or {}).get("state") == "done")
            assert batch["done"] and batch["webhook"]["attempts"][-1]["delivered"]
            events = [verifier.verify(body, {k.lower(): v for k, v in headers.items()})
                      for headers, body in receiver.requests]
            assert [e["type"] for e in events] == ["batch.finished"]  # once, for the last job
            assert events[0]["data"]["counts"]["succeeded"] == 3
    finally:
        receiver.close()


def test_callbacks_are_refused_without_a_secret_or_to_private_addresses(tmp_path):
    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.settings import Settings
    from app_helpers import NullExecutor

    body = {"series": series_json(simulated(1)), "config": {}, "callback_url": "http://127.0.0.1:9/hook"}
    for settings, reason in ((Settings(database_url=f"sqlite:///{tmp_path / 'a.sqlite3'}", workers=1,
                                       auth="disabled"), "not enabled"),
                             (Settings(database_url=f"sqlite:///{tmp_path / 'b.sqlite3'}", workers=1, auth="disabled",
                                       webhook_secret=SECRET), "private")):
        with TestClient(create_app(settings, executor=NullExecutor()), base_url="http://127.0.0.1") as client:
            doc = assert_problem(client.post("/v1/jobs", json=body), 422, "callback_url")
            assert reason in doc["errors"][0]["reason"]
            doc = assert_problem(client.post("/v1/batches", json={"jobs": [body]}), 422, "jobs[0].callback_url")
