"""Scale-out: two API replicas and two Celery workers on one PostgreSQL database, real brokers.

Every process is real (uvicorn subprocesses, ``aqf worker`` subprocesses, redis-server,
RabbitMQ, PostgreSQL), on loopback. Redis is a private redis-server of the test (it is
stopped and restarted); RabbitMQ is the machine's server, in a private vhost. The workers
run the real job function, except for two planted subjects (``app_jobfns.poison_or_run``,
chosen by a hidden worker option, not by anything a client sends).

Counts are kept small (tens of subjects) so that the module runs in a few minutes;
``AQF_SCALEOUT_SUBJECTS=500`` runs the equality and fault tests at full size.
"""

from __future__ import annotations

import base64
import os
import time
from contextlib import ExitStack, contextmanager
from pathlib import Path

import pytest
from app_helpers import (CeleryWorker, LiveServer, PrivateRedis, assert_problem, assert_same_document, csv_text,
                         postgres_database, rabbitmq_vhost, simulated, submit_csv_batch, wait_batch, wait_job)

pytestmark = [pytest.mark.postgres, pytest.mark.scaleout]

SUBJECTS = int(os.environ.get("AQF_SCALEOUT_SUBJECTS", "30"))
LEASE = 3.0  # seconds: a lost worker's jobs come back within about a lease and a heartbeat
JOB_TIMEOUT = 15.0  # seconds: far above a one-day fit, even on a loaded machine
WEBHOOK_SECRET = "whsec_" + base64.b64encode(b"scale-out-secret-key-32-bytes-ok").decode()


class Cluster:
    """2 API replicas + 2 single-process workers, one database, one broker."""

    def __init__(self, tmp: Path, broker_url: str, database_url: str, *, workers: int = 2, apis: int = 2):
        self.tmp, self.broker_url, self.database_url = tmp, broker_url, database_url
        self.env = {"AQF_EXECUTOR": "celery", "AQF_BROKER_URL": broker_url, "AQF_DATABASE_URL": database_url,
                    "AQF_LEASE_SECONDS": str(LEASE), "AQF_MAX_ATTEMPTS": "2", "AQF_RETRY_BACKOFF_SECONDS": "0.5",
                    "AQF_CHUNK_SIZE": "5", "AQF_MAX_BODY_BYTES": str(100_000 * (SUBJECTS + 20)),
                    "AQF_JOB_TIMEOUT_SECONDS": str(JOB_TIMEOUT), "AQF_WEBHOOK_SECRET": WEBHOOK_SECRET,
                    "AQF_WEBHOOK_ALLOW_PRIVATE": "true", "AQF_WEBHOOK_BASE_DELAY_SECONDS": "0.2"}
        self.apis = [LiveServer(database_url, tmp / f"api{i}.log", workers=1, **self.env) for i in range(apis)]
        self.workers = [CeleryWorker(self.env, tmp / f"worker{i}.log", concurrency=1,
                                     job_function="app_jobfns:poison_or_run") for i in range(workers)]

    def start(self) -> "Cluster":
        for w in self.workers:
            w.launch()
        for a in self.apis:
            a.start()
        for w in self.workers:
            w.wait_ready()
        return self

    def stop(self) -> None:
        import signal

        for p in self.apis + self.workers:  # all at once: each then has its grace period in parallel
            if p.proc is not None and p.proc.poll() is None:
                p.proc.send_signal(signal.SIGTERM)
        for p in self.apis + self.workers:
            p.stop()

    def store(self):
        from app.store.sql import SqlStore

        return SqlStore(self.database_url)

    def submit_csv(self, subjects: dict[str, list[float]], api: int = 0) -> dict:
        with self.apis[api].client() as c:
            return submit_csv_batch(c, subjects)


def _counts_in_store(cluster: Cluster, job_ids: list[str]) -> dict[str, int]:
    from sqlalchemy import func, select

    from app.store.sql import jobs_t, result_arrays_t, results_t

    st = cluster.store()
    try:
        with st.engine.connect() as c:
            statuses = dict(c.execute(select(jobs_t.c.status, func.count()).where(jobs_t.c.id.in_(job_ids))
                                      .group_by(jobs_t.c.status)).all())
            results = c.execute(select(func.count()).select_from(results_t)
                                .where(results_t.c.job_id.in_(job_ids))).scalar_one()
            arrays = c.execute(select(func.count()).select_from(result_arrays_t)
                               .where(result_arrays_t.c.job_id.in_(job_ids))).scalar_one()
    finally:
        st.dispose()
    return {**statuses, "results": int(results), "arrays": int(arrays)}


def _wait_done(cluster: Cluster, batch_id: str, api: int, timeout: float = 240.0) -> dict:
    with cluster.apis[api].client() as c:
        return wait_batch(c, batch_id, timeout=timeout)


def _wait_until(predicate, timeout: float = 60.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


def _succeeded(cluster: Cluster, batch_id: str, api: int = 0) -> int:
    with cluster.apis[api].client() as c:
        return c.get(f"/v1/batches/{batch_id}").json()["counts"]["succeeded"]


@contextmanager
def _redis_cluster(tmp: Path, db_prefix: str):
    with ExitStack() as stack:
        redis = PrivateRedis(tmp).start()
        stack.callback(redis.stop)
        url, drop = postgres_database(db_prefix)
        stack.callback(drop)
        cluster = Cluster(tmp, redis.url, url)
        stack.callback(cluster.stop)
        cluster.start()
        cluster.redis = redis
        yield cluster


@pytest.fixture(scope="module")
def redis_cluster(tmp_path_factory):
    with _redis_cluster(tmp_path_factory.mktemp("redis-cluster"), "aqf_scaleout") as cluster:
        yield cluster


@pytest.fixture
def fault_cluster(tmp_path):
    with _redis_cluster(tmp_path, "aqf_faults") as cluster:
        yield cluster


@pytest.fixture(scope="module")
def rabbit_cluster(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rabbit-cluster")
    with ExitStack() as stack:
        broker, drop_vhost = rabbitmq_vhost()
        stack.callback(drop_vhost)
        url, drop = postgres_database("aqf_scaleout")
        stack.callback(drop)
        cluster = Cluster(tmp, broker, url)
        stack.callback(cluster.stop)
        yield cluster.start()


def _all_succeed_and_match_the_local_function(cluster: Cluster) -> None:
    from app.domain.jobs import run_job, stored_result

    subjects = {f"S{i:03d}": simulated(seed=500 + i) for i in range(SUBJECTS)}
    batch = cluster.submit_csv(subjects, api=0)
    singles = []
    with cluster.apis[1].client() as c:  # single jobs through the other replica at the same time
        cid = c.post("/v1/model-configs", json={}).json()["id"]
        for i in range(6):
            sid = c.post("/v1/series", json={"subject_id": f"J{i}", "unit": "Cel", "start": "2024-03-01T00:00:00Z",
                                             "interval_minutes": 5.0, "values": simulated(seed=900 + i)}).json()
            r = c.post("/v1/jobs", json={"series_id": sid["ids"][0], "config_id": cid})
            assert r.status_code == 202, r.text
            singles.append(r.json()["id"])
    b = _wait_done(cluster, batch["id"], api=1)
    assert b["counts"]["succeeded"] == SUBJECTS, b
    ids = batch["job_ids"] + singles
    with cluster.apis[1].client() as c:
        for j in singles:
            assert wait_job(c, j)["status"] == "succeeded"
        holders = set()
        st = cluster.store()
        try:
            for job_id, sid in zip(batch["job_ids"], subjects):
                res = c.get(f"/v1/jobs/{job_id}/result").json()
                job = st.get_job(job_id)
                holders.add(job["worker_id"].split(":")[1])  # the worker process
                series = st.get_series(job["series_id"])
                local = run_job({k: v for k, v in series.items() if k not in ("id", "owner", "created_at")},
                                st.get_config(job["config_id"])["config"])
                assert res["theta"]["lambda"] == local["theta"]["lambda"], sid
                # what the worker stored, read with its recomputed arrays, is what the same function
                # computes here (bit for bit but for the smoothed daily mean's identity of one day)
                assert_same_document(stored_result(st, job), local)
        finally:
            st.dispose()
    assert len(holders) == 2, holders  # both workers took part
    counts = _counts_in_store(cluster, ids)
    assert counts == {"succeeded": len(ids), "results": len(ids), "arrays": 0}, counts  # arrays: recomputed


def test_two_apis_two_workers_redis(redis_cluster):
    _all_succeed_and_match_the_local_function(redis_cluster)


def test_two_apis_two_workers_rabbitmq(rabbit_cluster):
    _all_succeed_and_match_the_local_function(rabbit_cluster)


def test_the_worker_that_completes_a_job_sends_its_webhooks(redis_cluster):
    """job.finished from the worker that completed the job; batch.finished once, for the last one."""
    standardwebhooks = pytest.importorskip("standardwebhooks")
    from test_report_webhooks import Receiver

    receiver = Receiver([500, 200])
    verifier = standardwebhooks.Webhook(WEBHOOK_SECRET)

    def events():
        return [verifier.verify(body, {k.lower(): v for k, v in headers.items()})
                for headers, body in receiver.requests]
    try:
        with redis_cluster.apis[0].client() as c:
            r = c.post("/v1/jobs", json={"series": {"subject_id": "H1", "unit": "Cel", "start": "2024-03-01T00:00:00Z",
                                                    "interval_minutes": 5.0, "values": simulated(seed=11)},
                                         "config": {}, "callback_url": receiver.url})
            assert r.status_code == 202, r.text
            job_id = r.json()["id"]
            _wait_until(lambda: (c.get(f"/v1/jobs/{job_id}").json().get("webhook") or {}).get("state") == "done",
                        what="the job's webhook")
            first = events()
            assert [e["type"] for e in first] == ["job.finished"] * 2  # 500, then retried: 200
            assert first[0]["data"]["id"] == job_id and first[0]["data"]["status"] == "succeeded"
            receiver.requests.clear()
            cid = c.post("/v1/model-configs", json={}).json()["id"]
            r = c.post("/v1/batches", params={"config_id": cid, "unit": "Cel", "callback_url": receiver.url},
                       content=csv_text({f"HB{i}": simulated(seed=20 + i) for i in range(7)}),
                       headers={"content-type": "text/csv"})
            assert r.status_code == 202, r.text
            batch_id = r.json()["id"]
            _wait_until(lambda: (c.get(f"/v1/batches/{batch_id}").json().get("webhook") or {}).get("state") == "done",
                        timeout=120, what="the batch's webhook")
            batch_events = events()
            assert [e["type"] for e in batch_events] == ["batch.finished"]
            assert batch_events[0]["data"]["counts"]["succeeded"] == 7
    finally:
        receiver.close()
    logs = "".join(w.log_path.read_text() for w in redis_cluster.workers)
    assert f"job {job_id} succeeded" in logs


def test_cancel_queued_and_running_jobs_on_remote_workers(redis_cluster):
    c0 = redis_cluster.apis[0].client()
    c1 = redis_cluster.apis[1].client()
    cid = c0.post("/v1/model-configs", json={}).json()["id"]

    def job(subject: str) -> str:
        sid = c0.post("/v1/series", json={"subject_id": subject, "unit": "Cel", "start": "2024-03-01T00:00:00Z",
                                          "interval_minutes": 5.0, "values": simulated(seed=7)}).json()["ids"][0]
        r = c0.post("/v1/jobs", json={"series_id": sid, "config_id": cid})
        assert r.status_code == 202, r.text
        return r.json()["id"]

    slow = [job("SLOW-1"), job("SLOW-2")]  # one per worker process
    for j in slow:
        wait_job(c0, j, until=("running",), timeout=60)
    queued = job("Q-1")
    time.sleep(1.0)
    assert c0.get(f"/v1/jobs/{queued}").json()["status"] == "queued"
    r = c1.delete(f"/v1/jobs/{queued}")  # the other replica
    assert r.status_code == 200 and r.json()["status"] == "canceled", r.text
    for j in slow:
        r = c1.delete(f"/v1/jobs/{j}")
        assert r.status_code == 200 and r.json()["status"] == "canceled", r.text
    # the workers abandon the canceled jobs within a heartbeat and take the next one
    after = job("AFTER")
    assert wait_job(c1, after, timeout=30)["status"] == "succeeded"
    assert c1.get(f"/v1/jobs/{queued}").json()["attempts"] == 0
    def abandoned() -> bool:  # each worker notices at its next heartbeat
        logs = "".join(w.log_path.read_text() for w in redis_cluster.workers)
        return all(f"job {j} abandoned" in logs for j in slow)

    _wait_until(abandoned, timeout=30, what="both workers to abandon their canceled job")
    for j in slow:
        assert c1.get(f"/v1/jobs/{j}").json()["status"] == "canceled"
    c0.close()
    c1.close()


def test_a_job_over_the_time_limit_fails_on_its_worker(redis_cluster):
    batch = redis_cluster.submit_csv({"SLOW-T": simulated(seed=5), "T2": simulated(seed=6)})
    b = _wait_done(redis_cluster, batch["id"], api=1, timeout=90)
    assert b["counts"]["failed"] == 1 and b["counts"]["succeeded"] == 1, b
    with redis_cluster.apis[1].client() as c:
        job = c.get(f"/v1/jobs/{batch['job_ids'][0]}").json()
    assert job["error"]["status"] == 504 and "time limit" in job["error"]["detail"] and job["attempts"] == 1


def test_a_poison_job_fails_after_max_attempts_and_spares_its_chunk(redis_cluster):
    subjects = {"POISON-1": simulated(seed=1), **{f"P{i}": simulated(seed=40 + i) for i in range(4)}}
    batch = redis_cluster.submit_csv(subjects)  # one chunk of 5: the poison kills the process running all five
    b = _wait_done(redis_cluster, batch["id"], api=1, timeout=120)
    assert b["done"] and b["counts"]["failed"] == 1 and b["counts"]["succeeded"] == 4, b
    with redis_cluster.apis[1].client() as c:
        poison = c.get(f"/v1/jobs/{batch['job_ids'][0]}").json()
    assert poison["status"] == "failed" and poison["attempts"] == 2
    assert poison["error"]["type"].endswith("worker-crashed") and "2 attempt(s)" in poison["error"]["detail"]


def test_broker_down_at_submit_is_503_and_nothing_is_created(redis_cluster):
    c = redis_cluster.apis[0].client()
    cid = c.post("/v1/model-configs", json={}).json()["id"]
    sid = c.post("/v1/series", json={"subject_id": "B1", "unit": "Cel", "start": "2024-03-01T00:00:00Z",
                                     "interval_minutes": 5.0, "values": simulated(seed=3)}).json()["ids"][0]
    before = c.get("/v1/jobs", params={"limit": 500}).json()["items"]
    redis_cluster.redis.stop()
    try:
        r = c.post("/v1/jobs", json={"series_id": sid, "config_id": cid})
        doc = assert_problem(r, 503, "executor")
        assert int(r.headers["retry-after"]) > 0 and "nothing was created" in doc["detail"]
        r = c.post(f"/v1/batches?config_id={cid}&unit=Cel", content=csv_text({"B2": simulated(seed=4)}),
                   headers={"content-type": "text/csv"})
        assert_problem(r, 503, "executor")
        assert c.get("/v1/jobs", params={"limit": 500}).json()["items"] == before
        assert c.get("/readyz").status_code == 200  # reads go on while the broker is away
    finally:
        redis_cluster.redis.start()
    deadline = time.monotonic() + 30
    while True:
        r = c.post("/v1/jobs", json={"series_id": sid, "config_id": cid})
        if r.status_code == 202 or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert r.status_code == 202, r.text
    assert wait_job(c, r.json()["id"], timeout=60)["status"] == "succeeded"
    c.close()


def test_kill_a_worker_and_an_api_replica_mid_batch(fault_cluster):
    n = SUBJECTS + 10
    subjects = {f"K{i:03d}": simulated(seed=1000 + i) for i in range(n)}
    batch = fault_cluster.submit_csv(subjects, api=0)
    _wait_until(lambda: _succeeded(fault_cluster, batch["id"], 1) >= 5, what="a few jobs")
    fault_cluster.workers[0].kill_hard()  # the worker and its pool, mid-chunk
    fault_cluster.apis[0].kill_hard()  # the replica that took the batch
    b = _wait_done(fault_cluster, batch["id"], api=1, timeout=240 + n)
    assert b["counts"]["succeeded"] == n, b
    counts = _counts_in_store(fault_cluster, batch["job_ids"])
    assert counts == {"succeeded": n, "results": n, "arrays": 0}, counts


def test_restart_the_broker_mid_batch(fault_cluster):
    n = SUBJECTS + 10
    subjects = {f"R{i:03d}": simulated(seed=2000 + i) for i in range(n)}
    batch = fault_cluster.submit_csv(subjects, api=0)
    _wait_until(lambda: _succeeded(fault_cluster, batch["id"], 1) >= 5, what="a few jobs")
    fault_cluster.redis.stop()  # Redis without persistence: every queued message is lost
    time.sleep(2.0)
    fault_cluster.redis.start()
    b = _wait_done(fault_cluster, batch["id"], api=1, timeout=240 + n)
    assert b["counts"]["succeeded"] == n, b
    counts = _counts_in_store(fault_cluster, batch["job_ids"])
    assert counts == {"succeeded": n, "results": n, "arrays": 0}, counts
