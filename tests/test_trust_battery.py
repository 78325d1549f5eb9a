"""A battery of bad inputs against SQLite and PostgreSQL: never a 5xx; every 4xx a problem document
whose errors name a field and a reason (the expected field where the case names one)."""

from __future__ import annotations

import copy
import json
import uuid

import pytest
from app_helpers import NullExecutor, csv_text, new_key, series_json, skip_unless_ci

GOOD = [36.0 + 0.01 * (k % 50) for k in range(288)]
SERIES = series_json(GOOD[:20])
NUL, LONG = "a\u0000b", "x" * 5000
BAD_VALUES = [None, True, "text", NUL, LONG, -1, 0, 1e308, [], {}, [[[]]], {"a": {"b": {}}}]


def _series_cases():
    cases = []
    for field in ("subject_id", "unit", "start", "interval_minutes", "values", "samples"):
        for v in BAD_VALUES:
            doc = {**SERIES, field: v}
            if field == "subject_id" and (v is None or v in (-1, 0)):
                continue  # null is a valid subject id; numbers are refused below through "text" etc.
            cases.append(("POST", "/v1/series", {"json": doc}, None))
    for drop in ("unit", "start", "interval_minutes", "values"):
        cases.append(("POST", "/v1/series", {"json": {k: v for k, v in SERIES.items() if k != drop}}, drop))
    cases += [
        ("POST", "/v1/series", {"json": {**SERIES, "extra": 1}}, "extra"),
        ("POST", "/v1/series", {"json": {**SERIES, "values": [36.5, "36.6"]}}, "values[1]"),
        ("POST", "/v1/series", {"json": {**SERIES, "values": [36.5, 99.0]}}, "values[1]"),
        ("POST", "/v1/series", {"json": {"unit": "Cel", "samples": [{"time": "2024-03-01T00:00:00Z"}]}},
         "samples[0].value"),
        ("POST", "/v1/series", {"json": {"unit": "Cel", "samples": [{"time": NUL, "value": 36.5}]}},
         "samples[0].time"),
        ("POST", "/v1/series", {"json": [SERIES]}, "body"),
        ("POST", "/v1/series", {"json": "text"}, "body"),
        ("POST", "/v1/series", {"json": 36.5}, "body"),
    ]
    return cases


def _csv(text, query="?unit=Cel", field=None, url="/v1/series"):
    return ("POST", url + query, {"content": text.encode("utf-8", "surrogatepass"),
                                  "headers": {"content-type": "text/csv"}}, field)


def _csv_cases():
    ok = csv_text({"A": GOOD[:20]})
    return [
        _csv(""), _csv("\n\n"), _csv("time\n2024-03-01T00:00:00Z\n"),
        _csv("time,temperature,time\n", field="csv"), _csv("time,temperature\n"),
        _csv("time,temperature\n2024-03-01T00:00:00Z\n", field="line 2"),
        _csv("time,temperature\nyesterday,36.5\n", field="line 2.time"),
        _csv("time,temperature\n2024-03-01T00:00:00Z,warm\n", field="line 2.temperature"),
        _csv("time,temperature\n2024-03-01T00:00:00Z,inf\n", field="line 2.temperature"),
        _csv(f"time,temperature\n2024-03-01T00:00:00Z{NUL},36.5\n", field="csv"),
        _csv(f"subject_id,time,temperature\n{NUL},2024-03-01T00:00:00Z,36.5\n", field="csv"),
        _csv(f"subject_id,time,temperature\n{'s' * 300},2024-03-01T00:00:00Z,36.5\n"),
        _csv(f"time,temperature,unit\n2024-03-01T00:00:00Z,36.5,{NUL}\n", query="", field="csv"),
        _csv(ok, query="", field="unit"), _csv(ok, query="?unit=K", field="unit"),
        _csv(ok, query="?unit=%00", field="unit"), _csv(ok, query="?unit=Cel&interval_minutes=0", field="interval_minutes"),
        _csv(ok, query="?unit=Cel&interval_minutes=-5", field="interval_minutes"),
        _csv(ok, query="?unit=Cel&interval_minutes=abc", field="interval_minutes"),
        _csv(ok, query="?unit=Cel&interval_minutes=1e400", field="interval_minutes"),
        _csv(ok, query="?unit=Cel&interval_minutes=1e308", field="interval_minutes"),
        _csv(ok, query="?unit=Cel&interval_minutes=7", field="line"),
        ("POST", "/v1/series?unit=Cel", {"content": b"\xff\xfe\x00", "headers": {"content-type": "text/csv"}}, "csv"),
        ("POST", "/v1/series?unit=Cel", {"content": ok, "headers": {"content-type": "text/plain"}}, "content-type"),
        ("POST", "/v1/series?unit=Cel", {"content": ok, "headers": {"content-type": "application/xml"}},
         "content-type"),
        ("POST", "/v1/series", {"content": ok}, "content-type"),
    ]


def _config_cases():
    cases = []
    for field in ("name", "model", "tau", "period", "noise", "R", "noise_std", "prior", "u_star", "x0bar", "Pi0",
                  "theta0", "bounds", "method", "optimizer", "identification_window"):
        for v in (True, "text", NUL, -1, 1e308, [], {"a": 1}):
            if (field, v) in (("name", "text"), ("R", 1e308)):  # a name; a huge noise variance is the library's call
                continue
            cases.append(("POST", "/v1/model-configs", {"json": {field: v}}, field))
    cases += [
        ("POST", "/v1/model-configs", {"json": {"identification_window": "first " + "9" * 400 + " h"}},
         "identification_window"),
        ("POST", "/v1/model-configs", {"json": {"theta0": {"lambda": 1e-3, "noise_std": 0.0}}}, "theta0.noise_std"),
        ("POST", "/v1/model-configs", {"json": {"theta0": {"lambda": 1e-3, "sigma": None}}}, "theta0.sigma"),
        ("POST", "/v1/model-configs", {"json": {"bounds": {"lambda": [1], "sigma": [0, 1]}}}, "bounds.lambda"),
        ("POST", "/v1/model-configs", {"json": {"tau": 1440.0}}, "tau"),
        ("POST", "/v1/model-configs", {"json": {"tau": 720.0}}, "period"),
        ("POST", "/v1/model-configs", {"json": {"noise": "estimate", "R": 0.01}}, "noise"),
        ("POST", "/v1/model-configs", {"json": {"noise": "estimate", "noise_std": 0.1}}, "noise"),
        ("POST", "/v1/model-configs", {"json": {"R": 0.01, "noise_std": 0.1}}, "noise_std"),
        ("POST", "/v1/model-configs", {"content": '{"tau": 1e999}', "headers": {"content-type": "application/json"}},
         "tau"),
        ("POST", "/v1/model-configs", {"content": '{"period": 1e999}', "headers": {"content-type": "application/json"}},
         "period"),
        ("POST", "/v1/model-configs", {"content": '{"period": NaN}', "headers": {"content-type": "application/json"}},
         None),
        ("POST", "/v1/model-configs", {"json": []}, "body"),
        ("POST", "/v1/model-configs", {"content": "name=x", "headers": {"content-type": "application/x-www-form-urlencoded"}},
         "content-type"),
    ]
    return cases


def _job_cases():
    base = {"series": SERIES, "config": {}}
    cases = [
        ("POST", "/v1/jobs", {"json": {}}, "series_id"),
        ("POST", "/v1/jobs", {"json": {"series": SERIES}}, "config_id"),
        ("POST", "/v1/jobs", {"json": {**base, "series_id": "abc"}}, "series_id"),
        ("POST", "/v1/jobs", {"json": {**base, "config_id": "abc"}}, "config_id"),
        ("POST", "/v1/jobs", {"json": {"series_id": "0" * 32, "config": {}}}, "series_id"),
        ("POST", "/v1/jobs", {"json": {"series": SERIES, "config_id": "0" * 32}}, "config_id"),
        ("POST", "/v1/jobs", {"json": {"series_id": NUL, "config": {}}}, "series_id"),
        ("POST", "/v1/jobs", {"json": {"series_id": "x" * 65, "config": {}}}, "series_id"),
        ("POST", "/v1/jobs", {"json": {"series_id": "caf\u00e9", "config": {}}}, "series_id"),
        ("POST", "/v1/jobs", {"json": {**base, "series": {**SERIES, "values": GOOD[:3]}}}, "series.values"),
        ("POST", "/v1/jobs", {"json": {**base, "config": {"tau": 7.0}}}, "config.tau"),
        ("POST", "/v1/jobs", {"json": {**base, "config": {"tau": 1e308}}}, "config.tau"),
        ("POST", "/v1/jobs", {"json": {**base, "config": {"period": 1e308}}}, "config.period"),
        ("POST", "/v1/jobs", {"json": {**base, "config": {"noise": "estimate", "R": 0.01}}}, "config.noise"),
        ("POST", "/v1/jobs", {"json": {**base, "config": {"identification_window": "first 1 samples"}}},
         "series.values"),
        ("POST", "/v1/jobs", {"json": {**base, "series": {**SERIES, "subject_id": NUL}}}, "series.subject_id"),
        ("POST", "/v1/jobs", {"json": {**base, "config": {"name": NUL}}}, "config.name"),
    ]
    return cases


def _batch_cases():
    job = {"series": SERIES, "config": {}}
    ok = csv_text({"A": GOOD[:20]})
    return [
        ("POST", "/v1/batches", {"json": []}, "jobs"),
        ("POST", "/v1/batches", {"json": {"jobs": []}}, "jobs"),
        ("POST", "/v1/batches", {"json": {"jobs": [job], "extra": 1}}, "extra"),
        ("POST", "/v1/batches", {"json": [job, {}]}, "jobs[1]"),
        ("POST", "/v1/batches", {"json": [job, {"series_id": NUL, "config": {}}]}, "jobs[1].series_id"),
        ("POST", "/v1/batches", {"json": [{**job, "series": {**SERIES, "start": "2024-W09-5T00:00:00Z"}}]},
         "jobs[0].series.start"),
        ("POST", "/v1/batches", {"json": "[" * 2000 + "]" * 2000}, "body"),
        _csv(ok, url="/v1/batches", field="config_id"),
        _csv(ok, url="/v1/batches", query="?unit=Cel&config_id=" + "0" * 32, field="config_id"),
        _csv(ok, url="/v1/batches", query="?unit=Cel&config_id=%00", field="config_id"),
        ("POST", "/v1/batches", {"data": {"unit": "Cel"}, "files": {"other": ("a.csv", ok, "text/csv")}}, "file"),
        ("POST", "/v1/batches", {"data": {"unit": "Cel", "config_id": NUL}, "files": {"file": ("a.csv", ok, "text/csv")}},
         "config_id"),
        ("POST", "/v1/batches", {"data": {"unit": "K", "config_id": "0" * 32}, "files": {"file": ("a.csv", ok, "text/csv")}},
         None),
        ("POST", "/v1/batches", {"data": {"interval_minutes": "nan"}, "files": {"file": ("a.csv", ok, "text/csv")}},
         "interval_minutes"),
    ]


def _path_and_query_cases():
    cases = []
    for bad in ("%00", "a%00b", "x" * 65, "caf%C3%A9", "..%2F..", "%20", "0" * 32):
        for method, template in (("GET", "/v1/series/{}"), ("DELETE", "/v1/series/{}"), ("GET", "/v1/model-configs/{}"),
                                 ("GET", "/v1/jobs/{}"), ("DELETE", "/v1/jobs/{}"), ("GET", "/v1/jobs/{}/result"),
                                 ("GET", "/v1/batches/{}")):
            cases.append((method, template.format(bad), {}, None))
    for q, field in (("limit=0", "limit"), ("limit=-1", "limit"), ("limit=abc", "limit"), ("limit=1e9", "limit"),
                     ("status=lost", "status"), ("status=%00", "status"), ("batch=%00", "batch"),
                     ("cursor=%00", "cursor"), ("cursor=!!!", "cursor"), ("cursor=" + "A" * 300, "cursor"),
                     ("cursor=eyJ4IjoxfQ", "cursor")):
        cases.append(("GET", f"/v1/jobs?{q}", {}, field))
    cases += [("PUT", "/v1/series", {}, "method"), ("PATCH", "/v1/jobs/abc", {}, "method"),
              ("GET", "/v1/nothing", {}, "path"),
              ("POST", "/v1/model-configs", {"json": {}, "headers": {"Idempotency-Key": "a b"}}, "Idempotency-Key"),
              ("POST", "/v1/model-configs", {"content": "{", "headers": {"content-type": "application/json"}}, "body"),
              ("POST", "/v1/model-configs", {"content": "", "headers": {"content-type": "application/json"}}, "body"),
              ("POST", "/v1/model-configs", {"content": "[" * 100 + "]" * 100,
                                             "headers": {"content-type": "application/json"}}, "body"),
              ("GET", "/v1/jobs", {"headers": {"host": "evil.example"}}, "host"),
              ("GET", "/v1/jobs", {"headers": {"authorization": "Bearer nope"}}, "authorization"),
              ("POST", "/v1/series", {"content": b"x" * 300_000, "headers": {"content-type": "text/csv"}}, "body")]
    return cases


CASES = _series_cases() + _csv_cases() + _config_cases() + _job_cases() + _batch_cases() + _path_and_query_cases()


def test_the_battery_is_large_enough():
    assert len(CASES) >= 150, len(CASES)


@pytest.fixture(scope="module", params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def battery_client(request, tmp_path_factory):
    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.settings import Settings
    from app.store.sql import SqlStore

    if request.param == "sqlite":
        store = SqlStore(f"sqlite:///{tmp_path_factory.mktemp('battery') / 'b.sqlite3'}")
    else:
        from test_app_store import PG_URL, _pg_available

        reason = _pg_available()
        if reason:
            skip_unless_ci(reason)
        store = SqlStore(PG_URL, schema=f"aqf_battery_{uuid.uuid4().hex[:12]}")
    settings = Settings(database_url="sqlite://", workers=1, max_body_bytes=200_000,
                        quota_requests_per_minute=1_000_000)
    try:
        with TestClient(create_app(settings, store=store, executor=NullExecutor()), base_url="http://127.0.0.1",
                        raise_server_exceptions=False) as c:
            c.headers["Authorization"] = "Bearer " + new_key(store, "battery")
            yield c
    finally:
        if request.param == "postgresql":
            store.drop()
        store.dispose()


@pytest.mark.parametrize("case", CASES, ids=[f"{i}-{c[0]}-{c[1][:40]}" for i, c in enumerate(CASES)])
def test_bad_input(battery_client, case):
    method, url, kw, field = case
    kw = copy.deepcopy(kw)
    if "json" in kw and isinstance(kw["json"], str) and kw["json"].startswith("["):
        kw = {"content": kw["json"], "headers": {"content-type": "application/json"}}
    r = battery_client.request(method, url, **kw)
    assert r.status_code < 500, (r.status_code, r.text[:500])
    if r.status_code < 400:
        pytest.fail(f"accepted: {r.status_code} {r.text[:300]}") if field else None
        return
    assert r.headers["content-type"].startswith("application/problem+json"), r.headers["content-type"]
    doc = r.json()
    assert doc["status"] == r.status_code and doc["errors"], doc
    assert all(e["field"] and e["reason"] for e in doc["errors"]), doc
    if field is not None:
        assert any(field in e["field"] for e in doc["errors"]), (field, doc)
    json.dumps(doc)
