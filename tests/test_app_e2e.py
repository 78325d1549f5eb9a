"""End to end against a real ``aqf serve`` (uvicorn subprocess, SQLite file, 2 worker processes)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from app_helpers import (START, LiveServer, csv_text, series_json, simulated, skip_unless_ci, submit_csv_batch,
                         wait_batch, wait_job)

import aqf

RTOL = 1e-9


@pytest.fixture(scope="module")
def app_live(tmp_path_factory):
    d = tmp_path_factory.mktemp("live")
    server = LiveServer(f"sqlite:///{d / 'aqf.sqlite3'}", d / "server.log", workers=2,
                        AQF_MAX_BODY_BYTES=str(2_000_000)).start()
    try:
        with server.client() as c:
            yield c
    finally:
        server.stop()


def expected(values, window=None, start=START, **cfg):
    """The library's answer for the service's config: the noise estimated unless R is given."""
    model = aqf.Drcm4(tau=5.0, period=1440.0, R=cfg.get("R", "estimate"))
    z = np.array([np.nan if v is None else v for v in values], dtype=float)
    n = len(z) if window is None else window
    fit = aqf.identify(model, z[:n], method=cfg.get("method", "aqf"))
    return fit, aqf.estimate(model, fit.theta, z, start=start)


def close(got, want):
    want = np.asarray(want, dtype=float)
    got = np.array([np.nan if g is None else g for g in np.atleast_1d(got)], dtype=float)
    np.testing.assert_allclose(got, want.reshape(got.shape), rtol=RTOL, atol=0, equal_nan=True)


def assert_result_matches(res, fit, est):
    close([res["theta"]["lambda"], res["theta"]["sigma"]], fit.theta[:2])
    close([res["std_errors"]["lambda"], res["std_errors"]["sigma"]], fit.std_errors[:2])
    if fit.theta.size == 3:  # the noise estimated: its std and the delta-method SE
        close(res["theta"]["noise_std"], np.sqrt(fit.theta[2]))
        close(res["std_errors"]["noise_std"], fit.std_errors[2] / (2 * np.sqrt(fit.theta[2])))
        assert res["model"]["noise"] == "estimate" and res["model"]["R"] is None
    assert res["warnings"] == [w.as_dict() for w in fit.warnings]
    close(res["objective"], fit.objective)
    assert res["iterations"] == fit.n_iterations and res["evaluations"] == fit.n_evaluations
    assert res["converged"] == fit.converged and res["method"] == fit.method and res["optimizer"] == fit.optimizer
    assert [res["on_bound"][k] for k in ("lambda", "sigma", "noise_std")[: fit.theta.size]] == list(fit.on_bound)
    assert res["scale_calibrated"] == bool(getattr(fit, "scale_calibrated", False))
    close(res["daily_mean"]["value"], est.daily_mean_final)
    close(res["daily_mean"]["std"], est.daily_mean_final_std)
    close(res["daily_mean"]["track"]["values"], est.daily_mean)
    close(res["daily_mean"]["track"]["std"], est.daily_mean_std)
    close(res["circadian"]["curve"], est.curve)
    close(res["circadian"]["predicted_curve"], est.predicted_curve)
    close(res["circadian"]["component"], est.circadian)
    close(res["circadian"]["amplitude"], est.amplitude)
    close(res["circadian"]["acrophase_minutes"], est.acrophase_minutes)
    assert res["circadian"]["acrophase_clock"] == est.acrophase_clock
    close(res["diagnostics"]["whiteness"]["statistic"], est.whiteness.statistic)
    close(res["diagnostics"]["whiteness"]["p_value"], est.whiteness.p_value)
    close(res["diagnostics"]["standardized_innovations"], est.standardized_innovations)


def test_json_upload_submit_poll_result(app_live):
    values: list = simulated(seed=11, n=576)  # two days: identify on day 1, estimate on both
    values[100:106] = [None] * 6
    r = app_live.post("/v1/series", json=series_json(values))
    assert r.status_code == 201, r.text
    sid = r.json()["ids"][0]
    assert r.json()["items"][0]["gaps"] == 1
    r = app_live.post("/v1/model-configs", json={"name": "paper", "identification_window": "first 24 h"})
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    r = app_live.post("/v1/jobs", json={"series_id": sid, "config_id": cid})
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    assert r.headers["location"] == f"/v1/jobs/{job_id}"
    job = wait_job(app_live, job_id)
    assert job["status"] == "succeeded", job
    assert job["started_at"] and job["finished_at"] and job["error"] is None
    r = app_live.get(f"/v1/jobs/{job_id}/result")
    assert r.status_code == 200
    res = r.json()
    assert res["identification_samples"] == 288 and res["n_samples"] == 576
    assert len(res["circadian"]["times"]) == 576
    assert res["circadian"]["times"][1] == "2024-03-01T00:05:00+00:00"
    fit, est = expected(values, window=288)
    assert_result_matches(res, fit, est)


def test_day_rows_across_the_spring_dst_change_in_berlin(app_live):
    """852 samples from 2024-03-30 00:00 +01:00: in Europe/Berlin the 31st has 23 hours (276
    samples) and the clock of the wave's peak moves an hour later with CEST; in the series'
    own fixed offset every day has 288 samples and the same peak clock."""
    from datetime import datetime, timedelta, timezone

    start = datetime(2024, 3, 30, 0, 0, tzinfo=timezone(timedelta(hours=1)))
    body = {"series": series_json(simulated(seed=12, n=852), start=start), "config": {"method": "mle"}}
    rows = {}
    for zone in ("Europe/Berlin", None):
        r = app_live.post("/v1/jobs", json={**body, "config": {**body["config"], "timezone": zone}})
        assert r.status_code == 202, r.text
        job = wait_job(app_live, r.json()["id"])
        assert job["status"] == "succeeded", job
        res = app_live.get(f"/v1/jobs/{job['id']}/result").json()
        assert res["model"]["timezone"] == zone
        rows[zone] = res["days"]
    berlin, fixed = rows["Europe/Berlin"], rows[None]
    assert [(d["date"], d["n_samples"]) for d in berlin] == [("2024-03-30", 288), ("2024-03-31", 276),
                                                             ("2024-04-01", 288)]
    assert [(d["date"], d["n_samples"]) for d in fixed] == [("2024-03-30", 288), ("2024-03-31", 288),
                                                            ("2024-04-01", 276)]

    def minutes(clock):
        h, m = map(int, clock.split(":"))
        return 60 * h + m

    assert minutes(berlin[2]["acrophase_clock"]) - minutes(berlin[0]["acrophase_clock"]) == 60
    assert fixed[2]["acrophase_clock"] == fixed[0]["acrophase_clock"] == berlin[0]["acrophase_clock"]


def test_csv_fahrenheit_upload_and_inline_config(app_live):
    cel = simulated(seed=12)
    fahr = [c * 9 / 5 + 32 for c in cel]
    r = app_live.post("/v1/series?unit=[degF]", content=csv_text({"F1": fahr}), headers={"content-type": "text/csv"})
    assert r.status_code == 201, r.text
    sid = r.json()["ids"][0]
    r = app_live.post("/v1/jobs", json={"series_id": sid, "config": {"method": "mle"}})
    assert r.status_code == 202, r.text
    job = wait_job(app_live, r.json()["id"])
    assert job["status"] == "succeeded", job
    res = app_live.get(f"/v1/jobs/{job['id']}/result").json()
    stored = app_live.get(f"/v1/series/{sid}").json()["values"]
    np.testing.assert_allclose(stored, cel, rtol=1e-12)
    fit, est = expected(stored, method="mle")
    assert_result_matches(res, fit, est)


def test_batch_of_20_subjects_from_one_csv(app_live):
    subjects = {f"P{i:02d}": simulated(seed=100 + i) for i in range(20)}
    cid = app_live.post("/v1/model-configs", json={"name": "cohort"}).json()["id"]
    r = app_live.post("/v1/batches", files={"file": ("cohort.csv", csv_text(subjects), "text/csv")},
                      data={"config_id": cid, "unit": "Cel"})
    assert r.status_code == 202, r.text
    batch = r.json()
    assert len(batch["job_ids"]) == 20
    b = wait_batch(app_live, batch["id"])
    assert b["done"] and b["counts"]["succeeded"] == 20 and b["progress"] == 1.0, b
    jobs, cursor = [], None
    while True:
        page = app_live.get("/v1/jobs", params={"batch": batch["id"], "limit": 7,
                                                **({"cursor": cursor} if cursor else {})}).json()
        jobs += page["items"]
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert [j["id"] for j in jobs] == batch["job_ids"]
    assert [j["status"] for j in jobs] == ["succeeded"] * 20
    for k in (0, 19):
        res = app_live.get(f"/v1/jobs/{batch['job_ids'][k]}/result").json()
        series = app_live.get(f"/v1/series/{batch['series_ids'][k]}").json()
        assert series["subject_id"] == f"P{k:02d}"
        fit, est = expected(subjects[f"P{k:02d}"])
        assert_result_matches(res, fit, est)


def test_cancel_jobs(app_live):
    cid = app_live.post("/v1/model-configs", json={}).json()["id"]
    specs = [{"series": series_json(simulated(seed=200 + i, n=576)), "config_id": cid} for i in range(30)]
    r = app_live.post("/v1/batches", json=specs)
    assert r.status_code == 202, r.text
    batch_id, ids = r.json()["id"], r.json()["job_ids"]
    canceled = []
    for job_id in reversed(ids[4:]):  # the last ones first: they are surely still queued
        r = app_live.delete(f"/v1/jobs/{job_id}")
        if r.status_code == 200:
            assert r.json()["status"] == "canceled"
            canceled.append(job_id)
        else:
            assert r.status_code == 409 and r.headers["content-type"].startswith("application/problem+json")
    assert canceled, "every job finished before it could be canceled"
    for job_id in ids:
        wait_job(app_live, job_id)
    time.sleep(1.0)  # a canceled job must stay canceled
    for job_id in ids:
        job = app_live.get(f"/v1/jobs/{job_id}").json()
        if job_id in canceled:
            assert job["status"] == "canceled", job
            assert app_live.get(f"/v1/jobs/{job_id}/result").status_code == 409
        else:
            assert job["status"] == "succeeded", job
    listed = app_live.get("/v1/jobs", params={"status": "canceled", "batch": batch_id}).json()["items"]
    assert {j["id"] for j in listed} == set(canceled)
    b = app_live.get(f"/v1/batches/{batch_id}").json()
    assert b["done"] and b["counts"]["canceled"] == len(canceled) and b["counts"]["succeeded"] == 30 - len(canceled)


def test_cancel_meeting_the_claim_never_refuses_a_queued_or_running_job(app_live):
    """DELETE oldest first, while the dispatcher claims the same jobs: only a finished job answers 409."""
    cid = app_live.post("/v1/model-configs", json={}).json()["id"]
    specs = [{"series": series_json(simulated(seed=900 + i, n=288)), "config_id": cid} for i in range(40)]
    r = app_live.post("/v1/batches", json=specs)
    assert r.status_code == 202, r.text
    answers = {job_id: app_live.delete(f"/v1/jobs/{job_id}") for job_id in r.json()["job_ids"]}
    for job_id, answer in answers.items():
        job = wait_job(app_live, job_id)
        if answer.status_code == 409:
            assert job["status"] in ("succeeded", "failed"), (answer.text, job)
        else:
            assert answer.status_code == 200 and answer.json()["status"] == "canceled", answer.text
            assert job["status"] == "canceled", job
    assert any(a.status_code == 200 for a in answers.values())


def test_restart_with_jobs_in_flight(tmp_path):
    from app.store.sql import SqlStore

    db = f"sqlite:///{tmp_path / 'restart.sqlite3'}"
    first = LiveServer(db, tmp_path / "first.log", workers=1).start()
    try:
        with first.client() as c:
            cid = c.post("/v1/model-configs", json={}).json()["id"]
            subjects = {f"R{i:02d}": simulated(seed=300 + i) for i in range(16)}
            r = c.post(f"/v1/batches?config_id={cid}&unit=Cel", content=csv_text(subjects),
                       headers={"content-type": "text/csv"})
            assert r.status_code == 202, r.text
            batch = r.json()
        first.kill_hard()  # no graceful shutdown: the jobs are persisted, nothing else
    finally:
        first.stop()
    store = SqlStore(db)
    statuses = [store.get_job(j)["status"] for j in batch["job_ids"]]
    store.dispose()
    assert any(s in ("queued", "running") for s in statuses), statuses
    second = LiveServer(db, tmp_path / "second.log", workers=2).start()
    try:
        with second.client() as c:
            b = wait_batch(c, batch["id"])
            assert b["counts"]["succeeded"] == 16, b
            res = c.get(f"/v1/jobs/{batch['job_ids'][-1]}/result").json()
            fit, est = expected(subjects["R15"])
            assert_result_matches(res, fit, est)
    finally:
        second.stop()


@pytest.fixture(scope="module")
def app_live_without_keys(tmp_path_factory):
    """The embedded default as the README's quick start runs it: loopback, AQF_AUTH=disabled."""
    d = tmp_path_factory.mktemp("live-nokeys")
    server = LiveServer(f"sqlite:///{d / 'aqf.sqlite3'}", d / "server.log", workers=2, AQF_AUTH="disabled").start()
    try:
        with server.client() as c:
            yield c
    finally:
        server.stop()


def test_readme_curl_flow_runs_as_written(app_live_without_keys, tmp_path):
    """The README's curl flow, pasted into bash against the live server (only BASE changes)."""
    app_live = app_live_without_keys
    import re
    import shutil
    import subprocess

    from app_helpers import REPO

    if not (shutil.which("curl") and shutil.which("jq")):
        skip_unless_ci("the README flow needs curl and jq")
    readme = (REPO / "README.md").read_text()
    m = re.search(r"```bash\n(BASE=http://127\.0\.0\.1:8000\n.*?)```", readme, re.S)
    assert m, "no curl flow in README.md"
    script = m.group(1).replace("BASE=http://127.0.0.1:8000", f"BASE={app_live.base_url}".rstrip("/"), 1)
    assert "--subjects 20" in script
    script = script.replace("--subjects 20", "--subjects 5")  # the same flow, a smaller cohort
    script = script.replace("/tmp/", f"{tmp_path}/")  # concurrent runs must not share the demo files
    if not (REPO / ".venv/bin/aqf").exists():
        skip_unless_ci("the README flow uses .venv/bin/aqf (run scripts/bootstrap.sh)")
    p = subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=REPO, capture_output=True, text=True,
                       timeout=240)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert '"succeeded": 5' in p.stdout
    # the last job of a fresh batch is canceled (with the test's smaller cohort it may have finished: 409)
    assert '"status": "canceled"' in p.stdout or '"status": 409' in p.stdout
    assert "application/problem+json" in p.stdout


@pytest.mark.postgres
def test_flow_on_postgresql(tmp_path):
    """The same service on the PostgreSQL server of this machine (a throw-away schema)."""
    import uuid

    from test_app_store import PG_URL, _pg_available

    from app.store.sql import SqlStore

    reason = _pg_available()
    if reason:
        skip_unless_ci(reason)
    schema = f"aqf_e2e_{uuid.uuid4().hex[:12]}"
    store = SqlStore(PG_URL, schema=schema)
    store.initialize()
    store.dispose()
    url = f"{PG_URL}?options=-csearch_path%3D{schema}"
    server = LiveServer(url, tmp_path / "pg.log", workers=2).start()
    try:
        with server.client() as c:
            values = simulated(seed=31)
            cid = c.post("/v1/model-configs", json={}).json()["id"]
            text = csv_text({"A": values, "B": simulated(seed=32)})
            r = c.post(f"/v1/batches?config_id={cid}&unit=Cel", content=text, headers={"content-type": "text/csv"})
            assert r.status_code == 202, r.text
            for job_id in r.json()["job_ids"]:
                assert wait_job(c, job_id)["status"] == "succeeded"
            res = c.get(f"/v1/jobs/{r.json()['job_ids'][0]}/result").json()
            fit, est = expected(values)
            assert_result_matches(res, fit, est)
    finally:
        server.stop()
        SqlStore(PG_URL, schema=schema).drop()


def test_problems_through_the_real_server(app_live):
    from app_helpers import assert_problem

    big = "time,temperature\n" + "2024-03-01T00:00:00Z,36.5\n" * 100_000  # 2.7 MB > the 2 MB limit
    assert_problem(app_live.post("/v1/series?unit=Cel", content=big, headers={"content-type": "text/csv"}),
                   413, "body")
    body = '{"unit": "Cel", "start": "2024-03-01T00:00:00Z", "interval_minutes": 5, "values": [36.5, NaN]}'
    assert_problem(app_live.post("/v1/series", content=body, headers={"content-type": "application/json"}),
                   422, "values[1]")
    assert_problem(app_live.get("/v1/jobs/unknown"), 404, "id")
    assert_problem(app_live.get("/v1/jobs?status=lost"), 422, "status")


def test_a_second_server_whose_port_is_taken_exits_before_touching_a_job(tmp_path):
    import subprocess
    import sys

    from app.store.sql import SqlStore
    from app_helpers import REPO

    db = f"sqlite:///{tmp_path / 'two.sqlite3'}"
    first = LiveServer(db, tmp_path / "first.log", workers=1).start()
    try:
        with first.client() as c:
            batch = submit_csv_batch(c, {f"T{i:02d}": simulated(seed=700 + i) for i in range(8)})
            second = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--port", str(first.port)], cwd=REPO,
                                    env={**__import__("os").environ, "AQF_DATABASE_URL": db}, capture_output=True,
                                    text=True, timeout=60)
            assert second.returncode == 2 and "cannot listen" in second.stderr, second.stderr
            b = wait_batch(c, batch["id"])
            assert b["counts"]["succeeded"] == 8, b
    finally:
        first.stop()
    store = SqlStore(db)
    jobs = [store.get_job(j) for j in batch["job_ids"]]
    store.dispose()
    assert len({j["worker_id"] for j in jobs}) == 1 and all(j["attempts"] == 1 for j in jobs)


def test_two_servers_on_one_database_share_the_queue(tmp_path):
    from app.store.sql import SqlStore

    db = f"sqlite:///{tmp_path / 'shared.sqlite3'}"
    a = LiveServer(db, tmp_path / "a.log", workers=1).start()
    b = LiveServer(db, tmp_path / "b.log", workers=1, AQF_LEASE_SECONDS="3").start()
    try:
        with a.client() as ca, b.client() as cb:
            batch = submit_csv_batch(ca, {f"U{i:02d}": simulated(seed=800 + i) for i in range(24)})
            done = wait_batch(cb, batch["id"])  # progress is the same through either server
            assert done["counts"]["succeeded"] == 24, done
    finally:
        a.stop()
        b.stop()
    store = SqlStore(db)
    jobs = [store.get_job(j) for j in batch["job_ids"]]
    results = [store.get_result(j) for j in batch["job_ids"]]
    store.dispose()
    assert all(j["attempts"] == 1 for j in jobs) and all(r is not None for r in results)
