"""Inputs that once answered 500, and answers that disagreed between routes: each is a 4xx naming the field."""

from __future__ import annotations

import json

import pytest
from app_helpers import START, app_client, app_null_executor, assert_problem, csv_text, series_json  # noqa: F401

GOOD = [36.0 + 0.01 * (k % 50) for k in range(288)]


def post_json(client, url, text, **kw):
    return client.post(url, content=text, headers={"content-type": "application/json"}, **kw)


def nested(depth: int) -> str:
    return "[" * depth + "]" * depth


# ----------------------------------------------------------------------------- nesting
@pytest.mark.parametrize("url", ["/v1/series", "/v1/batches", "/v1/jobs", "/v1/model-configs"])
@pytest.mark.parametrize("depth", [33, 1000, 50_000])
def test_deep_nesting_is_refused_naming_the_body(app_client, url, depth):
    assert_problem(post_json(app_client, url, nested(depth)), 400, "body")
    doc = '{"unit": "Cel", "values": ' + nested(depth) + "}"
    assert_problem(post_json(app_client, url, doc), 400, "body")


def test_nesting_inside_strings_is_not_counted(app_client):
    cfg = {"name": "[" * 100 + "{" * 100, "identification_window": "first 24 h"}
    r = app_client.post("/v1/model-configs", json=cfg)
    assert r.status_code == 201, r.text


# ----------------------------------------------------------------------------- dates and numbers
@pytest.mark.parametrize("start,interval", [
    ("9999-12-31T23:55:00Z", 5.0), ("9999-12-31T23:59:00-01:00", 1.0), ("2024-03-01T00:00:00Z", 1e10),
    ("2024-03-01T00:00:00Z", 1e300), ("0001-01-01T00:00:00+01:00", 5.0)])
def test_dates_past_the_calendar_are_refused(app_client, start, interval):
    doc = {"unit": "Cel", "start": start, "interval_minutes": interval, "values": [36.5, 36.6, 36.7]}
    r = app_client.post("/v1/series", json=doc)
    doc = assert_problem(r, 422)
    assert {e["field"] for e in doc["errors"]} & {"start", "interval_minutes", "values"}, doc
    job = {"series": {"unit": "Cel", "start": start, "interval_minutes": interval, "values": [36.5] * 3},
           "config": {}}
    doc = assert_problem(app_client.post("/v1/jobs", json=job), 422)
    assert any(e["field"].startswith("series.") for e in doc["errors"]), doc


@pytest.mark.parametrize("start,interval", [("9999-12-31T00:00:00Z", 5.0), ("2024-03-01T00:00:00Z", 60.0)])
def test_dates_inside_the_calendar_are_kept(app_client, start, interval):
    doc = {"unit": "Cel", "start": start, "interval_minutes": interval, "values": [36.5, 36.6, 36.7]}
    assert app_client.post("/v1/series", json=doc).status_code == 201


def test_csv_samples_at_the_end_of_the_calendar(app_client):
    text = "time,temperature\n9999-12-31T23:50:00Z,36.5\n9999-12-31T23:55:00Z,36.6\n"
    r = app_client.post("/v1/series?unit=Cel", content=text, headers={"content-type": "text/csv"})
    assert r.status_code in (201, 422), r.text
    text = "time,temperature\n9999-12-31T23:55:00+00:00,36.5\n9999-12-31T23:59:00-01:00,36.6\n"
    r = app_client.post("/v1/series?unit=Cel", content=text, headers={"content-type": "text/csv"})
    assert 400 <= r.status_code < 500, r.text


def test_noise_std_whose_square_overflows(app_client):
    assert_problem(app_client.post("/v1/model-configs", json={"noise_std": 1e200}), 422, "noise_std")


@pytest.mark.parametrize("value", ["inf", "Infinity", "-inf", "nan", "1e999"])
def test_interval_minutes_not_finite_in_query_and_form(app_client, value):
    text = csv_text({"A": GOOD[:20]})
    r = app_client.post(f"/v1/series?unit=Cel&interval_minutes={value}", content=text,
                        headers={"content-type": "text/csv"})
    assert_problem(r, 422, "interval_minutes")
    cid = app_client.post("/v1/model-configs", json={}).json()["id"]
    r = app_client.post("/v1/batches", data={"config_id": cid, "unit": "Cel", "interval_minutes": value},
                        files={"file": ("a.csv", text, "text/csv")})
    assert_problem(r, 422, "interval_minutes")


@pytest.mark.parametrize("window", ["first " + "9" * 400 + " samples", "first " + "9" * 400 + " h",
                                    "first " + "9" * 307 + " h", "first " + "9" * 307 + " days",
                                    "9" * 400 + " min"])
def test_identification_window_with_a_huge_number(app_client, window):
    assert_problem(app_client.post("/v1/model-configs", json={"identification_window": window}), 422,
                   "identification_window")
    job = {"series": series_json(GOOD), "config": {"identification_window": window}}
    assert_problem(app_client.post("/v1/jobs", json=job), 422, "config.identification_window")


def test_a_long_but_finite_window_is_the_whole_series(app_client):
    job = {"series": series_json(GOOD), "config": {"identification_window": "first 1000000 h"}}
    assert app_client.post("/v1/jobs", json=job).status_code == 202


@pytest.mark.parametrize("cfg,field", [({"period": 1.27e308}, "period"), ({"tau": 1e300}, "tau"),
                                       ({"prior": "explicit", "x0bar": [0, 0, 0, 36], "Pi0": [], "period": 1e308},
                                        "period")])
def test_huge_periods_are_refused(app_client, cfg, field):
    assert_problem(app_client.post("/v1/model-configs", json=cfg), 422, field)


def test_period_not_finite_names_period(app_client):
    assert_problem(post_json(app_client, "/v1/model-configs", '{"period": 1e999}'), 422, "period")
    for name in ("tau", "R", "noise_std"):
        assert_problem(post_json(app_client, "/v1/model-configs", f'{{"{name}": 1e999}}'), 422, name)


# ----------------------------------------------------------------------------- strings the database refuses
@pytest.mark.parametrize("doc,field", [
    ({**series_json(GOOD[:5]), "subject_id": "a\u0000b"}, "subject_id"),
    ({**series_json(GOOD[:5]), "subject_id": "a\u0007b"}, "subject_id"),
])
def test_control_characters_in_series_strings(app_client, doc, field):
    assert_problem(app_client.post("/v1/series", json=doc), 422, field)


@pytest.mark.parametrize("cfg,field", [({"name": "x\u0000"}, "name"),
                                       ({"identification_window": "first\u0000 24 h"}, "identification_window")])
def test_control_characters_in_config_strings(app_client, cfg, field):
    assert_problem(app_client.post("/v1/model-configs", json=cfg), 422, field)


def test_control_characters_in_ids(app_client):
    assert_problem(app_client.get("/v1/series/ab%00cd"), 422, "series_id")
    assert_problem(app_client.get("/v1/jobs/ab%00cd"), 422, "job_id")
    assert_problem(app_client.get("/v1/jobs?batch=ab%00"), 422, "batch")
    assert_problem(app_client.post("/v1/jobs", json={"series_id": "a\u0000", "config": {}}), 422, "series_id")
    text = csv_text({"A": GOOD[:20]})
    r = app_client.post("/v1/batches?unit=Cel&config_id=a%00b", content=text, headers={"content-type": "text/csv"})
    assert_problem(r, 422, "config_id")


def test_control_characters_in_a_cursor(app_client):
    import base64

    raw = base64.urlsafe_b64encode(json.dumps(["2024-03-01T00:00:00+00:00", "a\u0000"]).encode()).decode()
    assert_problem(app_client.get(f"/v1/jobs?cursor={raw}"), 422, "cursor")


def test_csv_subject_id_too_long_or_with_control_characters(app_client):
    for sid in ("x" * 201, "a\u0000b"):
        text = csv_text({sid: GOOD[:20]})
        r = app_client.post("/v1/series?unit=Cel", content=text, headers={"content-type": "text/csv"})
        assert r.status_code in (400, 422), r.text  # a NUL byte: the reader takes the file for UTF-16
        assert_problem(r, r.status_code)
        assert any(f in e["field"] for e in r.json()["errors"] for f in ("subject", "csv")), r.text
    r = app_client.post("/v1/series?unit=Cel", content=csv_text({"x" * 200: GOOD[:20]}),
                        headers={"content-type": "text/csv"})
    assert r.status_code == 201, r.text


# ----------------------------------------------------------------------------- resource amplification
def test_a_few_samples_spanning_months_are_refused(app_client):
    text = "time,temperature\n" + "".join(f"2024-0{m}-01T00:00:00Z,36.5\n" for m in range(1, 10))
    r = app_client.post("/v1/series?unit=Cel&interval_minutes=1", content=text, headers={"content-type": "text/csv"})
    doc = assert_problem(r, 422)
    assert "slots" in doc["detail"], doc


def test_too_many_slots_are_refused(app_client):
    from app.settings import Settings

    limit = Settings().max_slots_per_series
    r = app_client.post("/v1/series", json=series_json([36.5] * (limit + 1)))
    assert r.status_code in (413, 422), r.text
    assert_problem(r, r.status_code)


# ----------------------------------------------------------------------------- consistency
@pytest.mark.parametrize("url", ["/v1/series", "/v1/batches", "/v1/jobs", "/v1/model-configs"])
@pytest.mark.parametrize("text", ["{not json", '{"unit": ', "", "\xff\xfe"])
def test_malformed_json_is_400_on_every_route(app_client, url, text):
    r = app_client.post(url, content=text.encode("latin-1"), headers={"content-type": "application/json"})
    assert_problem(r, 400, "body")


def test_method_not_allowed_lists_every_method(app_client):
    r = app_client.put("/v1/jobs/abc")
    assert_problem(r, 405)
    assert {m.strip() for m in r.headers["allow"].split(",")} >= {"GET", "DELETE"}
    r = app_client.put("/v1/series/abc")
    assert {m.strip() for m in r.headers["allow"].split(",")} >= {"GET", "DELETE"}
    r = app_client.delete("/v1/jobs")
    assert {m.strip() for m in r.headers["allow"].split(",")} >= {"GET", "POST"}


@pytest.mark.parametrize("t", ["2024-W09-5T00:00:00Z", "20240301T000000Z", "2024-03-01 00:00:00Z",
                               "2024-061T00:00:00Z", "2024-03-01T00:00Z", "2024-03-01T00:00:00+0100",
                               "2024-03-01T00:00:00"])
def test_rfc3339_only(app_client, t):
    r = app_client.post("/v1/series", json={"unit": "Cel", "start": t, "interval_minutes": 5, "values": GOOD[:5]})
    assert_problem(r, 422, "start")
    r = app_client.post("/v1/series", json={"unit": "Cel", "samples": [{"time": t, "value": 36.5}]})
    assert_problem(r, 422, "samples[0].time")
    text = f"time,temperature\n{t},36.5\n"
    r = app_client.post("/v1/series?unit=Cel&interval_minutes=5", content=text, headers={"content-type": "text/csv"})
    assert_problem(r, 422, "line 2.time")


@pytest.mark.parametrize("t", ["2024-03-01T00:00:00Z", "2024-03-01t00:00:00z", "2024-03-01T00:00:00.123456+05:30",
                               "2024-03-01T00:00:00-00:00"])
def test_rfc3339_accepted(app_client, t):
    r = app_client.post("/v1/series", json={"unit": "Cel", "start": t, "interval_minutes": 5, "values": GOOD[:5]})
    assert r.status_code == 201, r.text


def test_text_plain_is_not_read_as_csv(app_client):
    text = csv_text({"A": GOOD[:20]})
    r = app_client.post("/v1/series?unit=Cel", content=text, headers={"content-type": "text/plain"})
    assert_problem(r, 415, "content-type")


@pytest.mark.parametrize("cfg,field", [
    ({"prior": "explicit", "x0bar": [0.1], "Pi0": [[1.0, 0.0], [0.0]]}, "x0bar"),
    ({"prior": "explicit", "x0bar": [0, 0, 0, 36], "Pi0": [[1, 0, 0, 0], [0, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
     "Pi0[1]"),
])
def test_ragged_prior_arrays(app_client, cfg, field):
    assert_problem(app_client.post("/v1/model-configs", json=cfg), 422, field)
    job = {"series": series_json(GOOD), "config": cfg}
    assert_problem(app_client.post("/v1/jobs", json=job), 422, "config." + field)


def test_a_number_is_not_a_time(app_client):
    r = app_client.post("/v1/series", json={"unit": "Cel", "start": 0, "interval_minutes": 5, "values": GOOD[:5]})
    assert_problem(r, 422, "start")
