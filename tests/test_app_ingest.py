"""Uploads as devices and clinical systems write them, through the HTTP API: CSV styles, FHIR R4,
the reading options, per-subject rejections, the series' clock in the result."""

from __future__ import annotations

import json
from datetime import datetime, timedelta, timezone

import pytest
from app_helpers import START, app_client, app_null_executor, assert_problem, csv_text, simulated  # noqa: F401
from device_files import DATA, berlin_local_day, fhir_json, fhir_two_patients

from app.domain.configs import parse_config_json
from app.domain.ingest import CSV_FORMAT, Upload, UploadOptions, read_series
from app.domain.jobs import run_job

GOOD = simulated(seed=71)
CSV = {"content-type": "text/csv"}
FHIR = {"content-type": "application/fhir+json"}


def _post(client, path, content, headers=CSV, **params):
    return client.post(path, params=params, content=content, headers=headers)


def _config(client) -> str:
    return client.post("/v1/model-configs", json={}).json()["id"]


# ----------------------------------------------------------------------------- device CSVs
def test_berlin_local_time_across_the_autumn_change(app_client):
    r = _post(app_client, "/v1/series", (DATA / "csv_berlin_dst_autumn_local.csv").read_bytes(),
              time_column="timestamp", value_column="temp_c", unit="Cel", time_format="local",
              timezone="Europe/Berlin")
    assert r.status_code == 201, r.text
    (item,) = r.json()["items"]
    assert item["zone"] == "Europe/Berlin" and item["interval_minutes"] == 10.0
    # 01:00 CEST to 04:00 CET through the repeated hour: 25 slots of 10 min, none missing
    assert item["start"] == "2024-10-27T01:00:00+02:00" and item["end"] == "2024-10-27T04:00:00+01:00"
    assert item["n_samples"] == 25 and item["missing_samples"] == 0
    notes = " ".join(item["dst_notes"])
    assert "repeated hour" in notes and "+02:00 to +01:00" in notes
    assert app_client.get(f"/v1/series/{item['id']}").json()["dst_notes"] == item["dst_notes"]


def test_berlin_local_time_across_the_spring_gap(app_client):
    r = _post(app_client, "/v1/series", (DATA / "csv_berlin_dst_spring_local.csv").read_bytes(),
              time_column="Timestamp", value_column="TEMP_C", unit="C", time_format="local",
              timezone="Europe/Berlin")
    assert r.status_code == 201, r.text
    (item,) = r.json()["items"]
    # 01:45 CET -> 03:00 CEST is 15 minutes: no gap on the grid
    assert item["n_samples"] == 9 and item["missing_samples"] == 1 and item["zone"] == "Europe/Berlin"
    assert any("+01:00 to +02:00" in n for n in item["dst_notes"])


def test_local_time_without_a_zone_is_refused(app_client):
    doc = assert_problem(_post(app_client, "/v1/series", (DATA / "csv_berlin_dst_autumn_local.csv").read_bytes(),
                               time_column="timestamp", value_column="temp_c", unit="Cel", time_format="local"),
                         422, "timezone")
    assert "IANA" in doc["detail"]
    assert_problem(_post(app_client, "/v1/series", (DATA / "csv_berlin_dst_autumn_local.csv").read_bytes(),
                         time_column="timestamp", value_column="temp_c", unit="Cel", time_format="local",
                         timezone="Mars/Olympus"), 422, "timezone")


def test_epoch_milliseconds_fahrenheit_two_patients(app_client):
    r = _post(app_client, "/v1/series", (DATA / "csv_epoch_ms.csv").read_bytes(), time_column="ts",
              value_column="temp_f", subject_column="patient", unit="degF", time_format="epoch_ms")
    assert r.status_code == 201, r.text
    a, b = r.json()["items"]
    assert (a["subject_id"], b["subject_id"]) == ("p-001", "p-002")
    assert a["unit"] == "[degF]" and a["start"].startswith("2024-03-01T00:00:00") and a["zone"] == "+00:00"
    assert a["n_samples"] == 6 and a["missing_samples"] == 1  # 10 min without a sample between rows 3 and 4
    values = app_client.get(f"/v1/series/{a['id']}").json()["values"]
    assert values[0] == pytest.approx((97.70 - 32) * 5 / 9)


def test_epoch_without_the_time_format_names_it(app_client):
    doc = assert_problem(_post(app_client, "/v1/series", (DATA / "csv_epoch_ms.csv").read_bytes(), time_column="ts",
                               value_column="temp_f", subject_column="patient", unit="degF"), 422, "line 2.ts")
    assert "epoch_ms" in json.dumps(doc)


def test_semicolon_and_decimal_comma(app_client):
    r = _post(app_client, "/v1/series", (DATA / "csv_semicolon_decimal_comma.csv").read_bytes(), time_column="Zeit",
              value_column="Temperatur", unit="°C")
    assert r.status_code == 201, r.text
    (item,) = r.json()["items"]
    assert item["zone"] == "+01:00" and item["start"] == "2024-01-15T08:00:00+01:00"
    assert app_client.get(f"/v1/series/{item['id']}").json()["values"][:3] == [36.52, 36.55, None]


def test_utf16_with_bom_and_tabs(app_client):
    r = _post(app_client, "/v1/series", (DATA / "csv_utf16_tab.csv").read_bytes(), unit="Cel")
    assert r.status_code == 201, r.text
    assert [i["subject_id"] for i in r.json()["items"]] == ["K1", "K2"]


@pytest.mark.parametrize("content,named", [
    ("time,temperature\n2024-03-01T00:00:00Z,36,5\n".replace("36,5", "36.5").encode("latin-1") + b"\xb0", "Latin-1"),
    ("time,temperature\n2024-03-01T00:00:00Z,36.5\n".encode("utf-32"), "UTF-32"),
    ("time,temperature\n2024-03-01T00:00:00Z,36.5\n".encode("utf-16-le"), "UTF-16"),
])
def test_other_encodings_are_a_clean_400_naming_the_encoding(app_client, content, named):
    doc = assert_problem(_post(app_client, "/v1/series", content, unit="Cel"), 400, "csv")
    assert named in doc["detail"]


def test_the_options_as_multipart_fields_have_the_query_names(app_client, app_null_executor):
    cid = _config(app_client)
    text = berlin_local_day()
    r = app_client.post("/v1/batches", files={"file": ("berlin.csv", text, "text/csv")},
                        data={"config_id": cid, "time_column": "timestamp", "value_column": "temp_c", "unit": "Cel",
                              "time_format": "local", "timezone": "Europe/Berlin"})
    assert r.status_code == 202, r.text
    assert r.json()["submitted"] == 1 and len(app_null_executor.submitted) == 1
    series = app_client.get(f"/v1/series/{r.json()['series_ids'][0]}").json()
    assert series["zone"] == "Europe/Berlin" and series["n_samples"] == 288
    assert_problem(app_client.post("/v1/batches", files={"file": ("berlin.csv", text, "text/csv")},
                                   data={"config_id": cid, "time_format": "iso"}), 422, "time_format")


def test_resample_is_opt_in_and_reported(app_client):
    # samples every 1-4 min: irregular for a 5 min grid
    t, rows = START, ["time,temperature"]
    for k in range(120):
        t += timedelta(minutes=1 + k % 4)
        rows.append(f"{t.isoformat()},{36.5 + 0.001 * k:.3f}")
    text = "\n".join(rows) + "\n"
    doc = assert_problem(_post(app_client, "/v1/series", text, unit="Cel", interval_minutes=5), 422, "line")
    assert "not a whole multiple of the 5 min interval" in doc["errors"][0]["reason"]
    r = _post(app_client, "/v1/series", text, unit="Cel", interval_minutes=5, resample="true")
    assert r.status_code == 201, r.text
    (item,) = r.json()["items"]
    assert item["resampled_from"] == 120 and item["samples_per_slot_max"] >= 2
    counts = app_client.get(f"/v1/series/{item['id']}").json()["samples_per_slot"]
    assert sum(counts) == 120 and len(counts) == item["n_samples"]


def test_artefacts_marked_by_default_kept_on_request(app_client):
    values = GOOD[:100] + [24.5, 24.0, 24.2] + GOOD[103:]
    text = csv_text({"A": values})
    item = _post(app_client, "/v1/series", text, unit="Cel").json()["items"][0]
    assert item["artefact_slots"] == 3 and item["artefacts"][0]["first_slot"] == 100
    assert item["artefacts"][0]["start"] == (START + timedelta(minutes=500)).isoformat().replace("+00:00", "Z")
    kept = _post(app_client, "/v1/series", text, unit="Cel", artefacts="keep")
    assert_problem(kept, 422, "line 102.temperature")  # 24.5 Cel is outside the range when kept


# ----------------------------------------------------------------------------- FHIR
def test_fhir_bundle_two_patients_two_series(app_client):
    r = _post(app_client, "/v1/series", (DATA / "fhir_bundle_two_patients.json").read_bytes(), FHIR)
    assert r.status_code == 201, r.text
    body = r.json()
    alpha, beta = body["items"]
    assert (alpha["subject_id"], beta["subject_id"]) == ("Patient/alpha", "Patient/beta")
    assert alpha["unit"] == "[degF]" and alpha["zone"] == "+02:00"
    assert alpha["skipped"] == [{"field": "entry[4].resource.status", "reason": "status entered-in-error"}]
    assert any("Patient" in s["reason"] for s in body["skipped"])  # the Patient entry belongs to no series
    assert [s["status"] for s in body["subjects"]] == ["stored", "stored"]
    assert app_client.get(f"/v1/series/{alpha['id']}").json()["skipped_count"] == 1


def test_fhir_invalid_entries_each_named_and_the_good_patient_kept(app_client):
    r = _post(app_client, "/v1/series", (DATA / "fhir_invalid_entries.json").read_bytes(), FHIR)
    assert r.status_code == 201, r.text
    stored, rejected = r.json()["subjects"]
    assert stored == {"subject_id": "Patient/epsilon", "status": "stored", "series_id": r.json()["ids"][0],
                      "error": None}
    assert rejected["subject_id"] == "Patient/delta" and rejected["status"] == "rejected"
    fields = [e["field"] for e in rejected["error"]["errors"]]
    assert fields == ["entry[1].resource.valueQuantity.code", "entry[2].resource.valueQuantity.value",
                      "entry[3].resource.effectiveDateTime"]


def test_fhir_sampled_data(app_client):
    r = _post(app_client, "/v1/series", (DATA / "fhir_sampled_data.json").read_bytes(), FHIR)
    assert r.status_code == 201, r.text
    assert r.json()["items"][0]["subject_id"] == "Patient/gamma"


def test_fhir_batch_two_patients_two_jobs(app_client, app_null_executor):
    cid = _config(app_client)
    r = _post(app_client, "/v1/batches", fhir_json(fhir_two_patients()), FHIR, config_id=cid)
    assert r.status_code == 202, r.text
    body = r.json()
    assert body["submitted"] == 2 and body["rejected"] == 0 and len(app_null_executor.submitted) == 2
    assert [i["subject_id"] for i in body["items"]] == ["Patient/alpha", "Patient/beta"]
    # a FHIR file as a multipart part: by its type, or by a .json name
    for part in (("b.fhir", fhir_json(fhir_two_patients()), "application/fhir+json"),
                 ("bundle.json", fhir_json(fhir_two_patients()), "application/octet-stream")):
        r = app_client.post("/v1/batches", files={"file": part}, data={"config_id": cid})
        assert r.status_code == 202 and r.json()["submitted"] == 2, r.text


def test_fhir_refuses_the_csv_only_options(app_client):
    doc = assert_problem(_post(app_client, "/v1/series", (DATA / "fhir_sampled_data.json").read_bytes(), FHIR,
                               time_column="t", unit="Cel"), 422, "time_column")
    assert {e["field"] for e in doc["errors"]} == {"time_column", "unit"}


def test_fhir_not_json_is_a_400(app_client):
    assert_problem(_post(app_client, "/v1/series", b"{not json", FHIR), 400, "body")  # as on every JSON route
    assert_problem(_post(app_client, "/v1/series", b'{"resourceType": "Patient"}', FHIR), 422, "resourceType")


# ----------------------------------------------------------------------------- cohorts with bad subjects
def _cohort_with_a_two_row_subject() -> str:
    subjects = {f"P{i:02d}": GOOD[:100] for i in range(20)}  # 100 samples: under the test app's body limit
    subjects["P13"] = GOOD[:2]
    return csv_text(subjects)


def test_batch_of_20_with_one_two_row_subject_submits_19(app_client, app_null_executor):
    cid = _config(app_client)
    r = _post(app_client, "/v1/batches", _cohort_with_a_two_row_subject(), config_id=cid, unit="Cel")
    assert r.status_code == 202, r.text
    body = r.json()
    assert body["submitted"] == 19 and body["rejected"] == 1 and len(app_null_executor.submitted) == 19
    assert len(body["job_ids"]) == 19 and len(body["items"]) == 20
    (bad,) = [i for i in body["items"] if i["status"] == "rejected"]
    assert bad["subject_id"] == "P13" and bad["job_id"] is None
    assert bad["error"]["status"] == 422 and "2 observed samples" in bad["error"]["errors"][0]["reason"]
    good = [i for i in body["items"] if i["status"] == "submitted"]
    assert [i["job_id"] for i in good] == body["job_ids"] and "P13" not in [i["subject_id"] for i in good]
    assert app_client.get(f"/v1/batches/{body['id']}").json()["total"] == 19


def test_series_upload_stores_the_good_subjects_and_names_the_bad(app_client):
    text = csv_text({"A": GOOD[:20], "B": GOOD[:20], "C": GOOD[:20]}).replace(
        "B,2024-03-01T00:10:00Z", "B,yesterday")
    r = _post(app_client, "/v1/series", text, unit="Cel")
    assert r.status_code == 201, r.text
    body = r.json()
    assert [i["subject_id"] for i in body["items"]] == ["A", "C"]
    (bad,) = [s for s in body["subjects"] if s["status"] == "rejected"]
    assert bad["subject_id"] == "B" and bad["error"]["errors"][0]["field"] == "line 24.time"


def test_batch_with_no_usable_subject_is_a_422_naming_each(app_client, app_null_executor):
    cid = _config(app_client)
    text = csv_text({"A": GOOD[:2], "B": GOOD[:3]})
    doc = assert_problem(_post(app_client, "/v1/batches", text, config_id=cid, unit="Cel"), 422, "series.values")
    reasons = [e["reason"] for e in doc["errors"]]
    assert reasons[0].startswith("subject 'A': ") and reasons[1].startswith("subject 'B': ")
    assert "none of the 2 subject(s)" in doc["detail"] and app_null_executor.submitted == []


def test_problems_list_at_most_50_fields_and_count_them_all(app_client):
    rows = ["time,temperature"] + [f"2024-03-01T00:{k:02d}:00,36.5" for k in range(60)]
    doc = assert_problem(_post(app_client, "/v1/series", "\n".join(rows) + "\n", unit="Cel"), 422, "line 2.time")
    assert len(doc["errors"]) == 50 and "60 problem(s)" in doc["detail"] and "first 50 listed" in doc["detail"]


def test_a_subject_id_the_store_cannot_keep_is_rejected_alone(app_client):
    long_id = "X" * 300
    text = csv_text({"A": GOOD[:10], long_id: GOOD[:10]})
    r = _post(app_client, "/v1/series", text, unit="Cel")
    assert r.status_code == 201, r.text
    (bad,) = [s for s in r.json()["subjects"] if s["status"] == "rejected"]
    assert bad["error"]["errors"][0]["field"] == "subject_id" and len(bad["subject_id"]) < 300


@pytest.mark.parametrize("body,field", [
    ({"unit": "Cel", "start": "9999-12-31T23:00:00Z", "interval_minutes": 5, "values": [36.5] * 30}, "values"),
    ({"unit": "Cel", "start": "2024-03-01T00:00:00Z", "interval_minutes": 1e300, "values": [36.5, 36.6]},
     "interval_minutes"),
    ({"unit": "kelvin", "start": "2024-03-01T00:00:00Z", "interval_minutes": 5, "values": [36.5]}, "unit"),
])
def test_json_series_limits_are_the_library_rules(app_client, body, field):
    assert_problem(app_client.post("/v1/series", json=body), 422, field)


def test_json_unit_synonyms_and_inline_job_fields(app_client):
    body = {"unit": "°F", "start": START.isoformat(), "interval_minutes": 5, "values": [98.6, 99.0]}
    item = app_client.post("/v1/series", json=body).json()["items"][0]
    assert item["unit"] == "[degF]"
    spec = {"series": {**body, "values": [98.6, 150.0]}, "config": {}}
    assert_problem(app_client.post("/v1/batches", json=[spec]), 422, "jobs[0].series.values[1]")


# ----------------------------------------------------------------------------- the series' clock
def test_result_gives_local_and_utc_clock():
    upload = Upload(CSV_FORMAT.media_types[0], berlin_local_day().encode(),
                    UploadOptions(time_column="timestamp", value_column="temp_c", unit="Cel", time_format="local",
                                  timezone="Europe/Berlin"))
    (series,) = read_series(upload, tolerance=0.1).payloads
    res = run_job(series, parse_config_json({}))
    assert res["zone"] == "Europe/Berlin"
    times, times_utc = res["circadian"]["times"], res["circadian"]["times_utc"]
    assert times[0] == "2024-10-26T14:00:00+02:00" and times_utc[0] == "2024-10-26T12:00:00+00:00"
    assert times[-1] == "2024-10-27T12:55:00+01:00" and times_utc[-1] == "2024-10-27T11:55:00+00:00"
    for local, utc in zip(times, times_utc):
        assert datetime.fromisoformat(local) == datetime.fromisoformat(utc)
    assert res["daily_mean"]["track"]["times"] == times
    local_clock = datetime.strptime(res["circadian"]["acrophase_clock"], "%H:%M")
    utc_clock = datetime.strptime(res["circadian"]["acrophase_clock_utc"], "%H:%M")
    assert (local_clock - utc_clock) % timedelta(days=1) == timedelta(hours=2)  # the offset of the start


def test_old_series_records_without_a_zone_keep_working():
    values = simulated(seed=72)
    series = {"subject_id": None, "unit": "Cel", "start": "2024-03-01T00:00:00+05:30", "interval_minutes": 5.0,
              "values": values, "n_samples": len(values), "n_observed": len(values)}
    res = run_job(series, parse_config_json({}))
    assert res["circadian"]["times"][0] == "2024-03-01T00:00:00+05:30"
    assert res["circadian"]["times_utc"][0] == datetime(2024, 2, 29, 18, 30, tzinfo=timezone.utc).isoformat()


def test_a_batch_checks_its_config_once_per_interval_and_each_subject_s_samples(monkeypatch):
    import app.domain.specs as specs

    calls = []
    original = specs.samples_needed

    def counted(config, *, interval, config_field="config"):
        calls.append(interval)
        return original(config, interval=interval, config_field=config_field)

    monkeypatch.setattr(specs, "samples_needed", counted)
    text = csv_text({"S1": GOOD, "S2": GOOD, "S3": GOOD[:3] + [None] * (len(GOOD) - 3)})
    text += "".join(f"S4,{(START + timedelta(minutes=10 * k)).isoformat().replace('+00:00', 'Z')},36.5\n"
                    for k in range(144))
    read = read_series(Upload("text/csv", text.encode(), UploadOptions(unit="Cel")), tolerance=0.1)
    config = parse_config_json({})
    plan = specs.pair_with_config(read.payloads, config)
    assert sorted(calls) == [5.0, 10.0]  # once per sampling interval, not once per subject
    assert [s.series["subject_id"] for s in plan.specs] == ["S1", "S2", "S4"]
    (rejected,) = plan.rejected
    assert rejected.subject_id == "S3" and rejected.problem.errors[0]["field"] == "series.values"
    assert "3 observed samples" in rejected.problem.errors[0]["reason"]
    with_tau = dict(config, tau=5.0)  # the config's tau fits the 5-min subjects only
    plan = specs.pair_with_config(read.payloads, with_tau)
    assert [r.subject_id for r in plan.rejected] == ["S3", "S4"]
    assert plan.rejected[1].problem.errors[0]["field"] == "config.tau"
