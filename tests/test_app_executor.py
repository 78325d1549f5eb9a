"""The local executor: runs, failures, crashes, timeouts and cancels, with stand-in job functions."""

from __future__ import annotations

import time

import pytest

from app.executor.local import LocalExecutor
from app.executor.worker import LeasePolicy
from app.store.sql import SqlStore

POLICY = LeasePolicy(lease_seconds=1.5, max_attempts=2, backoff_seconds=0.2)

SERIES = {"subject_id": None, "unit": "Cel", "start": "2024-03-01T00:00:00+00:00", "end": "2024-03-01T00:10:00+00:00",
          "interval_minutes": 5.0, "span_minutes": 10.0, "values": [36.5, None, 36.7], "n_samples": 3,
          "n_observed": 2, "missing_samples": 1, "gaps": 1}


@pytest.fixture
def app_exec_env(tmp_path):
    store = SqlStore(f"sqlite:///{tmp_path / 'ex.sqlite3'}")
    store.initialize()
    ex = LocalExecutor(store, workers=2, timeout=3.0, job_function="app_jobfns:dispatch", policy=POLICY)
    ex.start()
    sid = store.create_series([SERIES])[0]["id"]

    def submit(**config):
        cid = store.create_config(config)["id"]
        _, (job,) = store.create_jobs([(sid, cid)])
        ex.submit(job["id"])
        return job["id"]

    try:
        yield store, ex, submit
    finally:
        ex.shutdown()
        store.dispose()


def wait_status(store, job_id, statuses, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = store.get_job(job_id)
        if job["status"] in statuses:
            return job
        time.sleep(0.05)
    raise AssertionError(f"{job_id} is {store.get_job(job_id)['status']}, not {statuses}")


def test_runs_jobs_in_worker_processes(app_exec_env):
    store, ex, submit = app_exec_env
    ids = [submit() for _ in range(6)]
    for i in ids:
        assert wait_status(store, i, ("succeeded",))["attempts"] == 1
    pids = {store.get_result(i)["pid"] for i in ids}
    import os

    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    assert store.get_result(ids[0])["n"] == 3


def test_failures_become_problems(app_exec_env):
    store, ex, submit = app_exec_env
    a, b = submit(behavior="raise"), submit(behavior="bug")
    ja = wait_status(store, a, ("failed",))
    assert ja["error"]["status"] == 422 and ja["error"]["errors"][0]["field"] == "z"
    assert ja["error"]["instance"] == f"/v1/jobs/{a}"
    assert "SeriesTooShortError" in ja["error"]["title"]
    jb = wait_status(store, b, ("failed",))
    assert jb["error"]["status"] == 500 and "ZeroDivisionError" in jb["error"]["detail"]


def test_worker_crash_is_retried_then_fails_and_the_pool_recovers(app_exec_env):
    store, ex, submit = app_exec_env
    c = submit(behavior="crash")
    job = wait_status(store, c, ("failed",))
    assert job["attempts"] == POLICY.max_attempts and job["error"]["type"].endswith("worker-crashed")
    assert "2 attempt(s)" in job["error"]["detail"] and "exit code 3" in job["failure_reason"]
    ok = [submit() for _ in range(3)]
    for i in ok:
        wait_status(store, i, ("succeeded",))
    assert ex.healthy()


def test_timeout_fails_the_job(app_exec_env):
    store, ex, submit = app_exec_env
    t = submit(behavior="sleep", seconds=60)
    job = wait_status(store, t, ("failed",), timeout=20)
    assert job["error"]["status"] == 504 and "time limit" in job["error"]["detail"]
    wait_status(store, submit(), ("succeeded",))


def test_cancel_running_and_queued(app_exec_env):
    store, ex, submit = app_exec_env
    running = [submit(behavior="sleep", seconds=2.5) for _ in range(2)]
    for r in running:
        wait_status(store, r, ("running",))
    queued = submit()  # every worker is busy: nothing claims it
    time.sleep(0.3)
    assert store.get_job(queued)["status"] == "queued"
    assert store.cancel_job(queued) == "queued"
    ex.cancel(queued)
    assert store.cancel_job(running[0]) == "running"
    ex.cancel(running[0])
    wait_status(store, running[1], ("succeeded",))
    time.sleep(0.5)
    assert store.get_job(running[0])["status"] == "canceled"
    assert store.get_job(queued)["status"] == "canceled" and store.get_job(queued)["started_at"] is None
    assert store.get_result(running[0]) is None
    wait_status(store, submit(), ("succeeded",))


def test_a_result_the_store_cannot_take_fails_the_job(app_exec_env):
    store, ex, submit = app_exec_env
    j = wait_status(store, submit(behavior="unstorable"), ("failed",))
    assert "could not be stored" in j["error"]["detail"]
    wait_status(store, submit(), ("succeeded",))


def test_store_outage_while_finishing_is_retried(app_exec_env, monkeypatch):
    store, ex, submit = app_exec_env
    real = store.finish_jobs
    calls = {"n": 0}

    def flaky(*a, **k):
        calls["n"] += 1
        if calls["n"] <= 3:
            raise RuntimeError("database is locked")
        return real(*a, **k)

    monkeypatch.setattr(store, "finish_jobs", flaky)
    wait_status(store, submit(), ("succeeded",))
    assert calls["n"] >= 4


def test_a_cancel_through_the_store_alone_stops_the_running_job(app_exec_env):
    """Another server canceled it: the holder sees it missing from its lease renewal."""
    store, ex, submit = app_exec_env
    j = submit(behavior="sleep", seconds=30)
    wait_status(store, j, ("running",))
    assert store.cancel_job(j) == "running"
    t0 = time.monotonic()
    while any(w.job_id == j for w in ex._workers):
        assert time.monotonic() - t0 < 10, "the worker kept running a canceled job"
        time.sleep(0.05)
    wait_status(store, submit(), ("succeeded",))
    assert store.get_job(j)["status"] == "canceled"


def test_two_executors_share_one_store_and_never_steal_a_live_job(app_exec_env):
    store, ex, submit = app_exec_env
    live = submit(behavior="sleep", seconds=2.0)
    wait_status(store, live, ("running",))
    holder = store.get_job(live)["worker_id"]
    other = LocalExecutor(store, workers=1, timeout=3.0, job_function="app_jobfns:dispatch", policy=POLICY)
    other.start()
    try:
        # a job left running by a server that died: its lease runs out and one of the two takes it
        sid = store.get_job(live)["series_id"]
        cid = store.create_config({})["id"]
        _, (orphan,) = store.create_jobs([(sid, cid)])
        assert store.claim_jobs([orphan["id"]], "gone:1:local:dead", 0.5) == [orphan["id"]]
        done = wait_status(store, orphan["id"], ("succeeded",), timeout=20)
        assert done["attempts"] == 2 and done["worker_id"] in (ex.worker_id, other.worker_id)
        job = wait_status(store, live, ("succeeded",))
        assert job["worker_id"] == holder and job["attempts"] == 1
        more = [submit() for _ in range(6)]
        for m in more:
            wait_status(store, m, ("succeeded",))
    finally:
        other.shutdown()


def test_shutdown_gives_running_jobs_back(app_exec_env):
    store, ex, submit = app_exec_env
    j = submit(behavior="sleep", seconds=30)
    wait_status(store, j, ("running",))
    ex.shutdown()
    job = store.get_job(j)
    assert job["status"] == "queued" and job["attempts"] == 0 and job["worker_id"] is None
