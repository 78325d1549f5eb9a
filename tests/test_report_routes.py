"""The plot, report and batch-results routes over a real store (jobs finished by the test)."""

from __future__ import annotations

import csv
import io
import xml.etree.ElementTree as ET

import pytest
from matplotlib import image as mimage

from app.domain.jobs import run_job, run_job_stored, stored_result
from app.domain.results import failure_document, split_result
from app.render.table import SUMMARY_COLUMNS
from app_helpers import app_client, app_null_executor, assert_problem, csv_text, series_json, simulated  # noqa: F401

import aqf


def _finish(client, job_id: str, result: dict | None = None, error: dict | None = None) -> None:
    """Complete the job under a lease; a result document is stored as the summary and arrays
    of :func:`split_result` (as results were stored before their arrays were recomputed)."""
    store = client.app.state.store
    assert store.claim_jobs([job_id], "test-worker", 60.0) == [job_id]
    if result is None:
        assert store.finish_job(job_id, "failed", worker_id="test-worker", error=error)
        return
    summary, arrays = split_result(result, store.get_series(store.get_job(job_id)["series_id"]))
    assert store.finish_job(job_id, "succeeded", worker_id="test-worker", result=summary, arrays=arrays)


def _run(client, job_id: str) -> dict:
    """Run the job the way a worker does (run_job_stored: the summary, no arrays) and store its
    result; the document a reader gets of it."""
    store = client.app.state.store
    job = store.get_job(job_id)
    series = {k: v for k, v in store.get_series(job["series_id"]).items() if k not in ("id", "owner", "created_at")}
    stored = run_job_stored(series, store.get_config(job["config_id"])["config"])
    assert store.claim_jobs([job_id], "test-worker", 60.0) == [job_id]
    assert store.finish_job(job_id, "succeeded", worker_id="test-worker", result=stored.summary, arrays=stored.arrays)
    return stored_result(store, store.get_job(job_id))


@pytest.fixture
def finished_job(app_client):
    values = simulated(7, n=576)
    for k in range(100, 140):
        values[k] = None
    r = app_client.post("/v1/jobs", json={"series": series_json(values, subject="S-plot"), "config": {}})
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    return job_id, _run(app_client, job_id)


def test_plot_svg_and_png(app_client, finished_job):
    job_id, _ = finished_job
    r = app_client.get(f"/v1/jobs/{job_id}/plot.svg")
    assert r.status_code == 200 and r.headers["content-type"] == "image/svg+xml"
    ids = {g.get("id") for g in ET.fromstring(r.content).iter("{http://www.w3.org/2000/svg}g")}
    assert {"curve", "daily-mean-band", "missing", "measurements"} <= ids
    r = app_client.get(f"/v1/jobs/{job_id}/plot.png", params={"width": 640, "height": 320, "days": 1})
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    assert mimage.imread(io.BytesIO(r.content), format="png").shape[:2] == (320, 640)


@pytest.mark.parametrize(("params", "field"), [({"width": 10}, "width"), ({"height": 99999}, "height"),
                                               ({"days": 0}, "days"), ({"width": "wide"}, "width")])
def test_plot_sizes_are_validated(app_client, finished_job, params, field):
    job_id, _ = finished_job
    assert_problem(app_client.get(f"/v1/jobs/{job_id}/plot.png", params=params), 422, field)


def test_plot_of_an_unfinished_or_unknown_job(app_client):
    r = app_client.post("/v1/jobs", json={"series": series_json(simulated(1)), "config": {}})
    job_id = r.json()["id"]
    assert_problem(app_client.get(f"/v1/jobs/{job_id}/plot.svg"), 409, "status")
    assert_problem(app_client.get(f"/v1/jobs/{job_id}/report"), 409, "status")
    assert_problem(app_client.get("/v1/jobs/job_missing/plot.png"), 404)
    assert_problem(app_client.get("/v1/batches/bat_missing/results.csv"), 404)
    assert_problem(app_client.get("/v1/batches/bat_missing/report"), 404)


def test_result_carries_the_cosinor(app_client, finished_job):
    job_id, result = finished_job
    doc = app_client.get(f"/v1/jobs/{job_id}/result").json()
    cos = doc["cosinor"]
    assert cos == result["cosinor"]
    assert set(cos) >= {"mesor", "amplitude", "acrophase_clock", "acrophase_minutes", "ci95"}
    assert cos["ci95"]["mesor"][0] < cos["mesor"] < cos["ci95"]["mesor"][1]
    assert abs(cos["mesor"] - doc["daily_mean"]["value"]) < 0.5


def test_job_report_page(app_client, finished_job):
    job_id, result = finished_job
    r = app_client.get(f"/v1/jobs/{job_id}/report")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    html = r.text
    assert "<svg" in html and "<script" not in html and "S-plot" in html
    assert f"{result['theta']['lambda']:.3g}" in html and "Cosinor summary" in html
    assert "drcm4" in html and "least_squares" in html


@pytest.fixture
def big_client(tmp_path, app_null_executor):
    """As ``app_client`` with a body limit that admits a 1000-subject CSV."""
    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.settings import Settings

    settings = Settings(database_url=f"sqlite:///{tmp_path / 'big.sqlite3'}", workers=1, max_body_bytes=50_000_000,
                        auth="disabled", quota_subjects_per_batch=1000, quota_requests_per_minute=1_000_000)
    with TestClient(create_app(settings, executor=app_null_executor), base_url="http://127.0.0.1") as c:
        yield c


def _cohort(client, n_subjects: int, n_samples: int = 300) -> tuple[str, list[str]]:
    config_id = client.post("/v1/model-configs", json={}).json()["id"]
    subjects = {f"P{k:04d}": simulated(100 + k % 7, n=n_samples) for k in range(n_subjects)}
    r = client.post(f"/v1/batches?config_id={config_id}&unit=Cel", content=csv_text(subjects),
                    headers={"content-type": "text/csv"})
    assert r.status_code == 202, r.text
    return r.json()["id"], r.json()["job_ids"]


def _vary(result: dict, k: int) -> dict:
    """A distinct result per subject without running 1000 fits: theta and the level shifted."""
    doc = {**result, "theta": {"lambda": result["theta"]["lambda"] * (1 + k / 997), "sigma": 0.2 + k / 3001},
           "daily_mean": {**result["daily_mean"], "value": 36.0 + k / 1009}}
    if k % 50 == 3:
        doc["warnings"] = [{"code": "innovations_not_white", "message": "the innovations are not white"}]
    return doc


def test_results_csv_of_1000_subjects_equals_the_job_results(big_client):
    app_client = big_client
    batch_id, job_ids = _cohort(app_client, 1000, n_samples=72)
    base = _run(app_client, job_ids[0])
    failed = set(job_ids[5::97])
    for k, job_id in enumerate(job_ids[1:], start=1):
        if job_id in failed:
            _finish(app_client, job_id, error=failure_document(aqf.SeriesTooShortError("too short here", field="z")))
        else:
            _finish(app_client, job_id, _vary(base, k))
    r = app_client.get(f"/v1/batches/{batch_id}/results.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert len(rows) == 1000 and list(rows[0]) == list(SUMMARY_COLUMNS)
    store = app_client.app.state.store
    for row in rows:
        job = app_client.get(f"/v1/jobs/{row['job_id']}").json()
        assert row["status"] == job["status"]
        if job["status"] == "failed":
            assert row["error"] == job["error"]["detail"] and row["lambda"] == ""
            continue
        result = app_client.get(f"/v1/jobs/{row['job_id']}/result").json()
        assert float(row["lambda"]) == result["theta"]["lambda"]
        assert float(row["sigma_se"]) == result["std_errors"]["sigma"]
        assert (float(row["noise_std"]) if row["noise_std"] else None) == result["theta"]["noise_std"]
        assert float(row["daily_mean"]) == result["daily_mean"]["value"]
        assert float(row["daily_mean_std"]) == result["daily_mean"]["std"]
        assert float(row["amplitude"]) == result["circadian"]["amplitude"]
        assert row["acrophase_clock"] == result["circadian"]["acrophase_clock"]
        assert float(row["cosinor_mesor"]) == result["cosinor"]["mesor"]
        stored = stored_result(store, store.get_job(row["job_id"]))  # warnings as the job stored them
        assert row["warnings"] == ";".join(w["code"] for w in stored.get("warnings") or [])
        assert row["subject_id"] == store.get_series(job["series_id"])["subject_id"]
    assert sum(r["status"] == "failed" for r in rows) == len(failed)


def test_results_json_pages_match_the_csv(app_client):
    batch_id, job_ids = _cohort(app_client, 7)
    base = _run(app_client, job_ids[0])
    for k, job_id in enumerate(job_ids[1:], start=1):
        _finish(app_client, job_id, _vary(base, k))
    items, cursor, pages = [], None, 0
    while True:
        page = app_client.get(f"/v1/batches/{batch_id}/results", params={"limit": 3, **({"cursor": cursor} if cursor else {})}).json()
        items += page["items"]
        pages += 1
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert pages == 3 and [i["job_id"] for i in items] == job_ids
    rows = list(csv.DictReader(io.StringIO(app_client.get(f"/v1/batches/{batch_id}/results.csv").text)))
    for item, row in zip(items, rows):
        assert item["lambda"] == float(row["lambda"]) and item["subject_id"] == row["subject_id"]
    assert_problem(app_client.get(f"/v1/batches/{batch_id}/results", params={"cursor": "garbage"}), 422, "cursor")


def test_batch_report_page(app_client):
    batch_id, job_ids = _cohort(app_client, 4)
    _run(app_client, job_ids[0])
    _run(app_client, job_ids[1])
    _finish(app_client, job_ids[2], error=failure_document(aqf.SeriesTooShortError("too short here", field="z")))
    r = app_client.get(f"/v1/batches/{batch_id}/report")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    html = r.text
    assert html.count('src="data:image/png;base64,') == 3  # the distributions and two thumbnails
    assert "too short here" in html and "queued" in html and "P0001" in html
    assert "<script" not in html
