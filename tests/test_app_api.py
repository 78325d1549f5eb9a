"""Fast API tests over the TestClient (no worker runs): CRUD, pagination and every bad input."""

from __future__ import annotations

import json
from datetime import timedelta

import pytest
from app_helpers import START, app_client, app_null_executor, assert_problem, csv_text, series_json  # noqa: F401

GOOD = [36.0 + 0.01 * (k % 50) for k in range(288)]


def post_json(client, url, doc, **kw):
    """POST a JSON text as is (lets tests send NaN / Infinity tokens)."""
    body = doc if isinstance(doc, str) else json.dumps(doc)
    return client.post(url, content=body, headers={"content-type": "application/json"}, **kw)


# ----------------------------------------------------------------------------- happy paths
def test_health(app_client):
    assert app_client.get("/healthz").json() == {"status": "ok"}
    r = app_client.get("/readyz")
    assert r.status_code == 200 and r.json()["status"] == "ready"


def test_series_json_roundtrip(app_client):
    vals = GOOD[:10] + [None, None] + GOOD[12:20] + [None]
    r = app_client.post("/v1/series", json=series_json(vals))
    assert r.status_code == 201, r.text
    body = r.json()
    (sid,) = body["ids"]
    assert r.headers["location"] == f"/v1/series/{sid}"
    item = body["items"][0]
    assert item["n_samples"] == 21 and item["missing_samples"] == 3 and item["gaps"] == 2
    assert item["interval_minutes"] == 5.0 and item["span_minutes"] == 100.0
    g = app_client.get(f"/v1/series/{sid}").json()
    assert g["values"] == vals and g["subject_id"] == "S01"


def test_series_fahrenheit_is_converted(app_client):
    r = app_client.post("/v1/series", json=series_json([98.6, 99.5, 97.7], unit="[degF]"))
    assert r.status_code == 201, r.text
    g = app_client.get(f"/v1/series/{r.json()['ids'][0]}").json()
    assert g["unit"] == "[degF]"
    assert g["values"] == pytest.approx([37.0, 37.5, 36.5])


def test_series_samples_with_gaps(app_client):
    times = [START + timedelta(minutes=5 * k) for k in (0, 1, 2, 5, 6, 10)]
    samples = [{"time": t.isoformat(), "value": 36.5} for t in times]
    r = app_client.post("/v1/series", json={"unit": "Cel", "samples": samples})
    assert r.status_code == 201, r.text
    item = r.json()["items"][0]
    assert item["n_samples"] == 11 and item["missing_samples"] == 5 and item["gaps"] == 2
    assert item["interval_minutes"] == 5.0


def test_series_csv_multi_subject(app_client):
    text = csv_text({"A": GOOD[:20], "B": GOOD[:30], "C": GOOD[:5] + [None] + GOOD[6:10]})
    r = app_client.post("/v1/series?unit=Cel", content=text, headers={"content-type": "text/csv"})
    assert r.status_code == 201, r.text
    items = r.json()["items"]
    assert [i["subject_id"] for i in items] == ["A", "B", "C"]
    assert [i["n_samples"] for i in items] == [20, 30, 10]
    assert items[2]["gaps"] == 1


def test_config_roundtrip_and_defaults(app_client):
    r = app_client.post("/v1/model-configs", json={"name": "paper", "identification_window": "first 24 h",
                                                   "noise_std": 0.1})
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    cfg = app_client.get(f"/v1/model-configs/{cid}").json()["config"]
    assert cfg["R"] == pytest.approx(0.01) and cfg["period"] == 1440.0 and cfg["prior"] == "auto"
    assert cfg["theta0"] == {"lambda": 1e-4, "sigma": 1e-4} and cfg["method"] == "aqf"


def test_job_submit_cancel_list(app_client, app_null_executor):
    sid = app_client.post("/v1/series", json=series_json(GOOD)).json()["ids"][0]
    cid = app_client.post("/v1/model-configs", json={}).json()["id"]
    ids = []
    for _ in range(5):
        r = app_client.post("/v1/jobs", json={"series_id": sid, "config_id": cid})
        assert r.status_code == 202, r.text
        assert r.headers["location"] == f"/v1/jobs/{r.json()['id']}"
        assert r.json()["status"] == "queued"
        ids.append(r.json()["id"])
    assert app_null_executor.submitted == ids
    r = app_client.delete(f"/v1/jobs/{ids[0]}")
    assert r.status_code == 200 and r.json()["status"] == "canceled"
    assert app_null_executor.canceled == [ids[0]]
    assert_problem(app_client.delete(f"/v1/jobs/{ids[0]}"), 409, "status")
    assert_problem(app_client.get(f"/v1/jobs/{ids[1]}/result"), 409, "status")
    page1 = app_client.get("/v1/jobs?limit=2").json()
    page2 = app_client.get(f"/v1/jobs?limit=2&cursor={page1['next_cursor']}").json()
    page3 = app_client.get(f"/v1/jobs?limit=2&cursor={page2['next_cursor']}").json()
    got = [j["id"] for p in (page1, page2, page3) for j in p["items"]]
    assert got == ids and page3["next_cursor"] is None
    assert [j["id"] for j in app_client.get("/v1/jobs?status=canceled").json()["items"]] == [ids[0]]


def test_job_inline_series_and_config(app_client):
    r = app_client.post("/v1/jobs", json={"series": series_json(GOOD), "config": {"method": "mle"}})
    assert r.status_code == 202, r.text
    job = r.json()
    assert app_client.get(f"/v1/series/{job['series_id']}").status_code == 200
    assert app_client.get(f"/v1/model-configs/{job['config_id']}").json()["config"]["method"] == "mle"


def test_batch_json_and_csv(app_client, app_null_executor):
    cid = app_client.post("/v1/model-configs", json={}).json()["id"]
    specs = [{"series": series_json(GOOD, subject=f"S{i}"), "config_id": cid} for i in range(3)]
    r = app_client.post("/v1/batches", json=specs)
    assert r.status_code == 202, r.text
    assert len(r.json()["job_ids"]) == 3
    r = app_client.post("/v1/batches", json={"jobs": specs[:2]})
    assert r.status_code == 202 and len(r.json()["job_ids"]) == 2
    text = csv_text({f"P{i}": GOOD for i in range(4)})
    r = app_client.post(f"/v1/batches?config_id={cid}&unit=Cel", content=text, headers={"content-type": "text/csv"})
    assert r.status_code == 202, r.text
    bid = r.json()["id"]
    b = app_client.get(f"/v1/batches/{bid}").json()
    assert b["total"] == 4 and b["counts"]["queued"] == 4 and b["progress"] == 0 and not b["done"]
    r = app_client.post("/v1/batches", files={"file": ("cohort.csv", text, "text/csv")},
                        data={"config_id": cid, "unit": "Cel"})
    assert r.status_code == 202, r.text
    assert len(r.json()["job_ids"]) == 4
    jobs = app_client.get(f"/v1/jobs?batch={bid}").json()["items"]
    assert sorted(j["id"] for j in jobs) == sorted(app_client.get(f"/v1/batches/{bid}").json() and
                                                   [j["id"] for j in jobs])
    assert all(j["batch_id"] == bid for j in jobs) and len(jobs) == 4


# ----------------------------------------------------------------------------- bad input
def test_bad_non_numeric_value(app_client):
    assert_problem(app_client.post("/v1/series", json=series_json([36.5, "warm", 36.6])), 422, "values[1]")
    assert_problem(app_client.post("/v1/series", json=series_json([36.5, "36.6"])), 422, "values[1]")


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
def test_bad_nan_or_infinite_value(app_client, token):
    body = json.dumps(series_json([36.5, 36.6, 36.7])).replace("36.6", token)
    assert_problem(post_json(app_client, "/v1/series", body), 422, "values[1]")


def test_bad_infinite_value_in_csv(app_client):
    # NaN, NA, null and an empty cell are missing samples (aqf.io.read_csv); an infinity is refused
    text = "time,temperature\n2024-03-01T00:00:00Z,36.5\n2024-03-01T00:05:00Z,inf\n"
    assert_problem(app_client.post("/v1/series?unit=Cel", content=text, headers={"content-type": "text/csv"}),
                   422, "line 3.temperature")


def test_bad_empty_series(app_client):
    assert_problem(app_client.post("/v1/series", json=series_json([])), 422, "values")
    assert_problem(app_client.post("/v1/series", json=series_json([None, None])), 422, "values")
    assert_problem(app_client.post("/v1/series", json={"unit": "Cel", "samples": []}), 422, "samples")


def test_bad_fewer_samples_than_the_model_needs(app_client):
    sid = app_client.post("/v1/series", json=series_json(GOOD[:4])).json()["ids"][0]
    cid = app_client.post("/v1/model-configs", json={}).json()["id"]
    doc = assert_problem(app_client.post("/v1/jobs", json={"series_id": sid, "config_id": cid}), 422, "series.values")
    assert "needs at least" in doc["detail"]


def test_bad_identification_window_too_short(app_client):
    sid = app_client.post("/v1/series", json=series_json(GOOD)).json()["ids"][0]
    cid = app_client.post("/v1/model-configs", json={"identification_window": "first 3 samples"}).json()["id"]
    doc = assert_problem(app_client.post("/v1/jobs", json={"series_id": sid, "config_id": cid}), 422, "series.values")
    assert "identification window" in doc["detail"]


def test_bad_non_monotonic_timestamps(app_client):
    t = [START + timedelta(minutes=m) for m in (0, 5, 15, 10, 20)]
    r = app_client.post("/v1/series", json={"unit": "Cel", "samples": [{"time": x.isoformat(), "value": 36.5}
                                                                        for x in t]})
    doc = assert_problem(r, 422, "samples[3].time")
    assert "not increasing" in doc["detail"]


def test_bad_duplicate_timestamps(app_client):
    t = [START + timedelta(minutes=m) for m in (0, 5, 5, 10)]
    r = app_client.post("/v1/series", json={"unit": "Cel", "samples": [{"time": x.isoformat(), "value": 36.5}
                                                                        for x in t]})
    doc = assert_problem(r, 422, "samples[2].time")
    assert "duplicate" in doc["detail"]


def test_bad_irregular_sampling(app_client):
    t = [START + timedelta(minutes=m) for m in (0, 5, 10, 17.5, 20, 25)]
    r = app_client.post("/v1/series", json={"unit": "Cel", "samples": [{"time": x.isoformat(), "value": 36.5}
                                                                        for x in t]})
    doc = assert_problem(r, 422, "samples[3].time")
    assert "irregular sampling" in doc["detail"] and "7.5 min" in doc["detail"] and "5 min" in doc["detail"]


def test_small_jitter_is_tolerated(app_client):
    t = [START + timedelta(minutes=m) for m in (0, 5.2, 9.9, 15, 20.1)]
    r = app_client.post("/v1/series", json={"unit": "Cel", "samples": [{"time": x.isoformat(), "value": 36.5}
                                                                        for x in t]})
    assert r.status_code == 201, r.text
    assert r.json()["items"][0]["n_samples"] == 5


def test_bad_unit_missing_or_unknown(app_client):
    doc = series_json(GOOD[:5])
    del doc["unit"]
    assert_problem(app_client.post("/v1/series", json=doc), 422, "unit")
    assert_problem(app_client.post("/v1/series", json=series_json(GOOD[:5], unit="K")), 422, "unit")
    text = csv_text({"A": GOOD[:5]})
    assert_problem(app_client.post("/v1/series", content=text, headers={"content-type": "text/csv"}), 422, "unit")
    assert_problem(app_client.post("/v1/series?unit=kelvin", content=text, headers={"content-type": "text/csv"}),
                   422, "unit")


def test_bad_physiologically_impossible(app_client):
    doc = assert_problem(app_client.post("/v1/series", json=series_json([36.5, 46.0, 36.5])), 422, "values[1]")
    assert "25-45" in doc["detail"]
    # below the range: refused with artefacts=keep; marked as a probe detachment by default
    assert_problem(app_client.post("/v1/series?artefacts=keep", json=series_json([36.5, 24.0])), 422, "values[1]")
    item = app_client.post("/v1/series", json=series_json([36.5, 36.6, 24.0, 24.1, 36.5])).json()["items"][0]
    assert item["artefact_slots"] == 2 and item["artefacts"][0]["kind"] == "detachment"
    assert app_client.get(f"/v1/series/{item['id']}").json()["values"][2:4] == [None, None]
    # 36.5 read as Fahrenheit is 2.5 C
    assert_problem(app_client.post("/v1/series?artefacts=keep", json=series_json([98.0, 36.5], unit="[degF]")),
                   422, "values[1]")
    text = csv_text({"A": [36.5, 36.6, 50.0]})
    assert_problem(app_client.post("/v1/series?unit=Cel", content=text, headers={"content-type": "text/csv"}),
                   422, "line 4.temperature")


def test_bad_unknown_model(app_client):
    assert_problem(app_client.post("/v1/model-configs", json={"model": "drcm5"}), 422, "model")


@pytest.mark.parametrize("cfg,field", [
    ({"theta0": {"lambda": -1e-3, "sigma": 0.1}}, "theta0.lambda"),
    ({"theta0": {"lambda": 1e-3, "sigma": 0.0}}, "theta0.sigma"),
    ({"bounds": {"lambda": [1e-3, 1e-4], "sigma": [0.01, 1]}}, "bounds.lambda"),
    ({"bounds": {"lambda": [1e-5, 1], "sigma": [-1, 1]}}, "bounds.sigma"),
    ({"theta0": {"lambda": 2.0, "sigma": 0.1}, "bounds": {"lambda": [1e-5, 1], "sigma": [0.01, 1]}}, "theta0.lambda"),
    ({"R": 0.01, "noise_std": 0.1}, "noise_std"),
    ({"R": -0.01}, "R"),
    ({"identification_window": "the first morning"}, "identification_window"),
    ({"prior": "explicit"}, "x0bar"),
    ({"prior": "bayesian"}, "prior"),
    ({"method": "mle", "optimizer": "least_squares"}, "optimizer"),
    ({"noise_std": 1e200}, "noise_std"),  # R overflows to inf: the library's R is named as the request's noise_std
    ({"prior": "auto", "u_star": 36.0}, "u_star"),
    ({"timezone": "Europe/Berlinn"}, "timezone"),
    ({"timezone": "../etc/passwd"}, "timezone"),
    ({"theta0": {"noise_std": -0.1}}, "theta0.noise_std"),
    ({"bounds": {"noise_std": [0.0, 0.3]}}, "bounds.noise_std"),
    ({"bounds": {"noise_std": [0.3, 0.2]}}, "bounds.noise_std"),
    ({"theta0": {"noise_std": 3.0}}, "theta0.noise_std"),  # outside the model's default bounds of R
    ({"noise": "fixed", "theta0": {"noise_std": 0.1}}, "theta0.noise_std"),
    ({"R": 0.01, "bounds": {"noise_std": [0.05, 0.2]}}, "bounds.noise_std"),
])
def test_bad_theta0_or_bounds_outside_domain(app_client, cfg, field):
    assert_problem(app_client.post("/v1/model-configs", json=cfg), 422, field)


@pytest.mark.parametrize("cfg,field", [
    ({"bounds": {"lambda": [0.0, 1.0], "sigma": [0.01, 1]}}, "bounds.lambda"),
    ({"tau": 720, "period": 1440}, "period"),
    ({"tau": 1440, "period": 1440}, "tau"),
    ({"tau": 2000, "period": 1440}, "tau"),  # not degenerate, but aliased: tau must be shorter than the period
])
def test_bad_unobservable_config(app_client, cfg, field):
    doc = assert_problem(app_client.post("/v1/model-configs", json=cfg), 422, field)
    assert "observable" in doc["detail"]


def test_estimated_noise_start_and_bounds_as_noise_std(app_client):
    cfg = app_client.post("/v1/model-configs", json={
        "theta0": {"noise_std": 0.2}, "bounds": {"sigma": [1e-4, 2.0], "noise_std": [0.05, 0.4]}}).json()["config"]
    assert cfg["theta0"] == {"lambda": 1e-4, "sigma": 1e-4, "noise_std": 0.2}
    assert cfg["bounds"] == {"sigma": [1e-4, 2.0], "noise_std": [0.05, 0.4]}
    default = app_client.post("/v1/model-configs", json={"theta0": {"lambda": 1e-3, "sigma": 0.1}}).json()["config"]
    assert default["theta0"] == {"lambda": 1e-3, "sigma": 0.1} and default["bounds"] is None


def test_library_errors_name_the_inline_config_fields(app_client):
    body = {"series": series_json(GOOD), "config": {"theta0": {"lambda": 5.0, "sigma": 0.1}}}
    doc = assert_problem(app_client.post("/v1/jobs", json=body), 422, "config.theta0.lambda")
    assert "default bounds" in doc["detail"]
    body = {"series": series_json(GOOD), "config": {"bounds": {"lambda": [1e-5, 1], "sigma": [2.0, 1.0]}}}
    assert_problem(app_client.post("/v1/jobs", json=body), 422, "config.bounds.sigma")
    body = {"series": series_json(GOOD), "config": {"timezone": "Mars/Olympus"}}
    assert "IANA" in assert_problem(app_client.post("/v1/jobs", json=body), 422, "config.timezone")["detail"]


def test_bad_multipart_batch_fields(app_client):
    cid = app_client.post("/v1/model-configs", json={}).json()["id"]
    text = csv_text({"A": GOOD})
    r = app_client.post("/v1/batches", files={"file": ("a.csv", text, "text/csv")},
                        data={"config_id": cid, "unit": "Cel", "interval_minutes": "-5"})
    assert_problem(r, 422, "interval_minutes")
    assert_problem(app_client.post("/v1/batches", files={"other": ("a.csv", text, "text/csv")},
                                   data={"config_id": cid}), 422, "file")
    # a file part sent as application/octet-stream (curl -F file=@...) is read as CSV
    r = app_client.post("/v1/batches", files={"file": ("a.csv", text, "application/octet-stream")},
                        data={"config_id": cid, "unit": "Cel"})
    assert r.status_code == 202, r.text


def test_bad_unobservable_with_the_series_interval(app_client):
    sid = app_client.post("/v1/series", json=series_json(GOOD[:20], interval=720.0)).json()["ids"][0]
    cid = app_client.post("/v1/model-configs", json={}).json()["id"]
    doc = assert_problem(app_client.post("/v1/jobs", json={"series_id": sid, "config_id": cid}), 422, "config.period")
    assert "observable" in doc["detail"]


@pytest.mark.parametrize("text,field", [
    ("", "csv"),
    ("when,temp\n2024-03-01T00:00:00Z,36.5\n", "time_column"),
    ("time,temperature\n2024-03-01T00:00:00Z,36.5,extra\n", "line 2"),
    ("time,temperature\nyesterday,36.5\n", "line 2.time"),
    ("time,temperature\n2024-03-01T00:00:00,36.5\n", "line 2.time"),
    ("time,temperature\n2024-03-01T00:00:00Z,hot\n", "line 2.temperature"),
])
def test_bad_malformed_csv(app_client, text, field):
    r = app_client.post("/v1/series?unit=Cel", content=text, headers={"content-type": "text/csv"})
    assert r.status_code in (400, 422)
    assert_problem(r, r.status_code, field)


def test_bad_malformed_json(app_client):
    assert_problem(post_json(app_client, "/v1/series", "{not json"), 400, "body")
    assert_problem(post_json(app_client, "/v1/jobs", "{not json"), 400, "body")
    assert_problem(post_json(app_client, "/v1/model-configs", "[1,"), 400, "body")


def test_bad_unsupported_media_type(app_client):
    r = app_client.post("/v1/series", content=b"x", headers={"content-type": "application/xml"})
    assert_problem(r, 415, "content-type")


def test_bad_body_over_limit(app_client):
    big = series_json([36.5] * 40_000)  # > 200 kB, the limit of the test app
    assert_problem(app_client.post("/v1/series", json=big), 413, "body")
    assert_problem(app_client.post("/v1/jobs", json={"series": big, "config": {}}), 413, "body")

    def chunks():
        for _ in range(100):
            yield b"time,temperature\n" * 200

    assert_problem(app_client.post("/v1/series?unit=Cel", content=chunks(), headers={"content-type": "text/csv"}),
                   413, "body")


def test_bad_unknown_ids(app_client):
    for url in ("/v1/series/nope", "/v1/model-configs/nope", "/v1/jobs/nope", "/v1/jobs/nope/result",
                "/v1/batches/nope"):
        assert_problem(app_client.get(url), 404, "id")
    assert_problem(app_client.delete("/v1/jobs/nope"), 404, "id")
    assert_problem(app_client.get("/v1/nothing-here"), 404, "path")
    cid = app_client.post("/v1/model-configs", json={}).json()["id"]
    assert_problem(app_client.post("/v1/jobs", json={"series_id": "nope", "config_id": cid}), 404, "series_id")
    sid = app_client.post("/v1/series", json=series_json(GOOD)).json()["ids"][0]
    assert_problem(app_client.post("/v1/jobs", json={"series_id": sid, "config_id": "nope"}), 404, "config_id")
    text = csv_text({"A": GOOD})
    assert_problem(app_client.post("/v1/batches?config_id=nope&unit=Cel", content=text,
                                   headers={"content-type": "text/csv"}), 404, "config_id")


def test_bad_job_specs(app_client):
    assert_problem(app_client.post("/v1/jobs", json={"config": {}}), 422, "series_id")
    assert_problem(app_client.post("/v1/jobs", json={"series": series_json(GOOD)}), 422, "config_id")
    assert_problem(app_client.post("/v1/jobs", json={"series": series_json(GOOD), "config": {"model": "x"}}),
                   422, "config.model")
    assert_problem(app_client.post("/v1/jobs", json={"series": series_json([36.5, 99.0]), "config": {}}),
                   422, "series.values[1]")
    assert_problem(app_client.post("/v1/batches", json=[]), 422, "jobs")
    assert_problem(app_client.post("/v1/batches", json=[{"series": series_json(GOOD), "config": {}},
                                                        {"series": series_json([36.5, 60.0]), "config": {}}]),
                   422, "jobs[1].series.values[1]")
    text = csv_text({"A": GOOD})
    assert_problem(app_client.post("/v1/batches?unit=Cel", content=text, headers={"content-type": "text/csv"}),
                   422, "config_id")


def test_bad_query_parameters(app_client):
    assert_problem(app_client.get("/v1/jobs?status=sleeping"), 422, "status")
    assert_problem(app_client.get("/v1/jobs?limit=0"), 422, "limit")
    assert_problem(app_client.get("/v1/jobs?cursor=@@@"), 422, "cursor")


def test_method_not_allowed_is_a_problem(app_client):
    assert_problem(app_client.put("/v1/series"), 405, "method")


@pytest.mark.parametrize("cfg,field", [
    ({"theta0": {"lambda": 5.0, "sigma": 0.1}}, "theta0.lambda"),  # outside the model's default bounds
    ({"method": "aqf", "optimizer": "scoring"}, "optimizer"),
    ({"prior": "explicit", "x0bar": [0, 0, 0, 36], "Pi0": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, -1]]},
     "Pi0"),
])
def test_bad_config_judged_with_aqf(app_client, cfg, field):
    assert_problem(app_client.post("/v1/model-configs", json=cfg), 422, field)


def test_good_configs(app_client):
    for cfg in ({"method": "mle", "optimizer": "scoring"}, {"prior": "paper"}, {"prior": "diffuse", "R": 0.02},
                {"prior": "explicit", "x0bar": [0.5, -0.5, 0, 36], "Pi0": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0],
                                                                          [0, 0, 0, 4]]},
                {"bounds": {"lambda": [1e-5, 0.5], "sigma": [1e-5, 3]}, "theta0": {"lambda": 1e-3, "sigma": 0.2}},
                {"tau": 5, "period": 1440, "identification_window": "first 288 samples"}):
        r = app_client.post("/v1/model-configs", json=cfg)
        assert r.status_code == 201, (cfg, r.text)
    assert app_client.get(f"/v1/model-configs/{r.json()['id']}").json()["config"]["u_star"] is None
