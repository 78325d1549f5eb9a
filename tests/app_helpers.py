"""Helpers and fixtures of the service tests (tests/test_app_*.py)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import httpx
import pytest

REPO = Path(__file__).resolve().parent.parent


def skip_unless_ci(reason: str) -> None:
    """Skip a test whose real component is missing here; in CI (CI=true) fail instead.

    CI starts every server the suite needs, so a missing one there is a broken set-up,
    not a reason to pass with the test silently skipped.
    """
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(f"required in CI: {reason}")
    pytest.skip(reason)
START = datetime(2024, 3, 1, 0, 0, tzinfo=timezone.utc)


class NullExecutor:
    """An executor that records calls and runs nothing (fast API tests)."""

    def __init__(self) -> None:
        self.submitted: list[str] = []
        self.canceled: list[str] = []

    def start(self) -> None: ...

    def shutdown(self) -> None: ...

    def healthy(self) -> bool:
        return True

    def submit(self, job_id: str) -> None:
        self.submitted.append(job_id)

    def submit_many(self, job_ids: list[str]) -> None:
        self.submitted.extend(job_ids)

    def ensure_available(self) -> None: ...

    def cancel(self, job_id: str) -> None:
        self.canceled.append(job_id)


def simulated(seed: int, n: int = 288, theta=(0.01, 0.3)) -> list[float]:
    import aqf

    model = aqf.Drcm4(tau=5.0, period=1440.0, R=0.125**2, u_star=36.0)
    return [float(v) for v in aqf.simulate(model, theta=theta, n=n, seed=seed)]


def series_json(values: list[float | None], subject: str | None = "S01", unit: str = "Cel",
                start: datetime = START, interval: float = 5.0) -> dict[str, Any]:
    return {"subject_id": subject, "unit": unit, "start": start.isoformat(), "interval_minutes": interval,
            "values": values}


def csv_text(subjects: dict[str, list[float | None]], start: datetime = START, interval: float = 5.0,
             unit_column: str | None = None) -> str:
    cols = ["subject_id", "time", "temperature"] + (["unit"] if unit_column else [])
    lines = [",".join(cols)]
    for sid, vals in subjects.items():
        for k, v in enumerate(vals):
            t = (start + timedelta(minutes=interval * k)).isoformat().replace("+00:00", "Z")
            row = [sid, t, "" if v is None else repr(v)] + ([unit_column] if unit_column else [])
            lines.append(",".join(row))
    return "\n".join(lines) + "\n"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop_process_group(proc: subprocess.Popen | None, grace: float) -> None:
    """SIGTERM, up to ``grace`` seconds to exit, then SIGKILL whatever is left of its process group."""
    if proc is None:
        return
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    try:  # whatever is left of the process group (pool processes, fork server)
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def submit_csv_batch(client: httpx.Client, subjects: dict[str, list[float | None]],
                     config_id: str | None = None) -> dict[str, Any]:
    """POST a multi-subject CSV batch (a new default config unless one is given); the 202 body."""
    config_id = config_id or client.post("/v1/model-configs", json={}).json()["id"]
    r = client.post(f"/v1/batches?config_id={config_id}&unit=Cel", content=csv_text(subjects),
                    headers={"content-type": "text/csv"})
    assert r.status_code == 202, r.text[:2000]
    return r.json()


class LiveServer:
    """``aqf serve`` in a subprocess (its own process group) on a free port."""

    def __init__(self, database_url: str, log_path: Path, workers: int = 2, **env: str):
        self.database_url = database_url
        self.log_path = log_path
        self.workers = workers
        self.env = env
        self.proc: subprocess.Popen | None = None
        self.port = 0
        self.key: str | None = None
        if env.get("AQF_AUTH") != "disabled":
            self.key = store_key(database_url)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout: float = 180.0) -> "LiveServer":
        # generous: the first start after a kernel change compiles the numba kernels in each
        # worker, which takes minutes on a loaded 2-core machine
        self.port = free_port()
        env = {**os.environ, "AQF_DATABASE_URL": self.database_url, "AQF_WORKERS": str(self.workers),
               "PYTHONUNBUFFERED": "1", **self.env}
        log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--port", str(self.port), "--log-level", "info",
             "--no-access-log"], cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}:\n{self.log_path.read_text()[-3000:]}")
            try:
                if httpx.get(self.url + "/readyz", timeout=1.0).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        self.stop()
        raise RuntimeError("server did not become ready:\n" + self.log_path.read_text()[-3000:])

    def kill_hard(self) -> None:
        """SIGKILL the server process only (its workers are orphaned and exit on their own)."""
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        stop_process_group(self.proc, grace=15)
        self.proc = None

    def client(self, key: str | None = None) -> httpx.Client:
        key = key or self.key
        headers = {"Authorization": f"Bearer {key}"} if key else {}
        return httpx.Client(base_url=self.url, timeout=30.0, headers=headers)


def wait_job(client: httpx.Client, job_id: str, timeout: float = 90.0,
             until: tuple[str, ...] = ("succeeded", "failed", "canceled")) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while True:
        r = client.get(f"/v1/jobs/{job_id}")
        assert r.status_code == 200, r.text
        job = r.json()
        if job["status"] in until:
            return job
        if time.monotonic() > deadline:
            raise AssertionError(f"job {job_id} still {job['status']} after {timeout} s")
        time.sleep(0.1)


def wait_batch(client: httpx.Client, batch_id: str, timeout: float = 120.0) -> dict[str, Any]:
    """Poll a batch until it is done or the timeout passes; the last document either way."""
    deadline = time.monotonic() + timeout
    while True:
        b = client.get(f"/v1/batches/{batch_id}").json()
        if b["done"] or time.monotonic() > deadline:
            return b
        time.sleep(0.25)


def assert_problem(r: httpx.Response, status: int, field: str | None = None) -> dict[str, Any]:
    assert r.status_code == status, (r.status_code, r.text)
    assert r.headers["content-type"].startswith("application/problem+json"), r.headers["content-type"]
    doc = r.json()
    for k in ("type", "title", "status", "detail", "instance", "errors"):
        assert k in doc, doc
    assert doc["status"] == status
    if field is not None:
        fields = [e["field"] for e in doc["errors"]]
        assert any(field in f for f in fields), (field, doc)
        assert all(e["reason"] for e in doc["errors"])
    return doc


@pytest.fixture
def app_null_executor() -> NullExecutor:
    return NullExecutor()


@pytest.fixture
def app_client(tmp_path, app_null_executor):
    """A TestClient over a fresh SQLite store with an executor that runs nothing."""
    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.settings import Settings

    settings = Settings(database_url=f"sqlite:///{tmp_path / 'api.sqlite3'}", workers=1, max_body_bytes=200_000,
                        quota_requests_per_minute=100_000)
    with TestClient(create_app(settings, executor=app_null_executor), base_url="http://127.0.0.1") as c:
        c.headers["Authorization"] = "Bearer " + new_key(c.app, "tenant-a")
        yield c


def new_key(app, tenant: str) -> str:
    """A new API key of ``tenant`` in the store of a running app (or a store)."""
    from app.domain.keys import create_key

    store = getattr(getattr(app, "state", None), "store", app)
    return create_key(store, name=f"{tenant}-key", tenant=tenant)[1]


def store_key(database_url: str, tenant: str = "tests") -> str:
    """A new API key in the store at ``database_url`` (created if missing), for a server to start on."""
    from app.store.sql import SqlStore

    store = SqlStore(database_url)
    try:
        store.initialize()
        return new_key(store, tenant)
    finally:
        store.dispose()


def ci_required() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


class CeleryWorker:
    """``aqf worker`` in a subprocess (its own process group, so kill -9 takes its pool too)."""

    def __init__(self, env: dict[str, str], log_path: Path, concurrency: int = 1,
                 job_function: str | None = None):
        self.env, self.log_path, self.concurrency, self.job_function = env, log_path, concurrency, job_function
        self.proc: subprocess.Popen | None = None

    def launch(self) -> "CeleryWorker":
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(REPO / "tests"), **self.env}
        cmd = [sys.executable, "-m", "app.cli", "worker", "--concurrency", str(self.concurrency)]
        if self.job_function:
            cmd += ["--job-function", self.job_function]
        self._log_start = self.log_path.stat().st_size if self.log_path.exists() else 0
        with open(self.log_path, "ab") as log:
            self.proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT,
                                         start_new_session=True)
        return self

    def wait_ready(self, timeout: float = 120.0) -> "CeleryWorker":
        assert self.proc is not None
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"worker exited with {self.proc.returncode}:\n{self.log_path.read_text()[-3000:]}")
            with open(self.log_path, "rb") as f:
                f.seek(self._log_start)
                if b" ready." in f.read():
                    return self
            time.sleep(0.2)
        self.stop()
        raise RuntimeError("worker did not become ready:\n" + self.log_path.read_text()[-3000:])

    def start(self, timeout: float = 120.0) -> "CeleryWorker":
        return self.launch().wait_ready(timeout)

    def kill_hard(self) -> None:
        """SIGKILL the worker and every process of its pool at once (a lost machine)."""
        assert self.proc is not None
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait(10)

    def stop(self) -> None:
        stop_process_group(self.proc, grace=20)
        self.proc = None


class PrivateRedis:
    """A redis-server of the test's own on a free loopback port (it can be stopped and restarted)."""

    def __init__(self, directory: Path):
        self.dir = directory
        self.port = free_port()
        self.proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> "PrivateRedis":
        import shutil

        exe = shutil.which("redis-server")
        if exe is None:
            skip_unless_ci("redis-server is not installed")
        self.proc = subprocess.Popen([exe, "--bind", "127.0.0.1", "--port", str(self.port), "--save", "",
                                      "--appendonly", "no", "--dir", str(self.dir)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.5) as s:
                    s.sendall(b"PING\r\n")
                    if s.recv(16).startswith(b"+PONG"):
                        return self
            except OSError:
                time.sleep(0.05)
        raise RuntimeError("redis-server did not start")

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait(10)
            self.proc = None


def postgres_database(prefix: str = "aqf_test") -> tuple[str, Any]:
    """A fresh database on the machine's PostgreSQL server: ``(url, drop)``; skipped (failed in CI) without it."""
    import uuid

    try:
        import psycopg

        admin = psycopg.connect("postgresql://postgres@127.0.0.1:5432/test", connect_timeout=3, autocommit=True)
    except Exception as e:  # noqa: BLE001
        skip_unless_ci(f"PostgreSQL not reachable at 127.0.0.1:5432: {e}")
    name = f"{prefix}_{uuid.uuid4().hex[:10]}"
    admin.execute(f'CREATE DATABASE "{name}"')

    def drop() -> None:
        admin.execute("SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = %s", (name,))
        admin.execute(f'DROP DATABASE IF EXISTS "{name}"')
        admin.close()

    return f"postgresql+psycopg://postgres@127.0.0.1:5432/{name}", drop


def rabbitmq_vhost() -> tuple[str, Any]:
    """A private vhost on the machine's RabbitMQ (guest/guest): ``(url, drop)``."""
    import shutil
    import uuid

    try:
        with socket.create_connection(("127.0.0.1", 5672), timeout=2):
            pass
    except OSError as e:
        skip_unless_ci(f"RabbitMQ not reachable at 127.0.0.1:5672: {e}")
    ctl = shutil.which("rabbitmqctl")
    if ctl is None:
        skip_unless_ci("rabbitmqctl is not installed (needed for a private vhost)")
    vhost = f"aqf-test-{uuid.uuid4().hex[:10]}"
    subprocess.run([ctl, "add_vhost", vhost], check=True, capture_output=True, timeout=60)
    subprocess.run([ctl, "set_permissions", "-p", vhost, "guest", ".*", ".*", ".*"], check=True,
                   capture_output=True, timeout=60)

    def drop() -> None:
        subprocess.run([ctl, "delete_vhost", vhost], capture_output=True, timeout=60)

    return f"amqp://guest:guest@127.0.0.1:5672/{vhost}", drop


#: The fields of a result document that a stored summary may give within a tolerance
#: instead of bit for bit (see :func:`assert_same_document`).
IDENTITY_FIELDS = ("smoothed_value", "smoothed_std")


def assert_same_document(read: dict[str, Any], doc: dict[str, Any]) -> None:
    """``read`` (a stored result as a reader gets it) is ``doc`` (``run_job``'s document) bit
    for bit, compared as JSON text (floats by repr), but for the smoothed daily mean and its
    std over one local day of a constant mean: the filter's value (aqf.estimate_summary),
    within RTOL_SMOOTHED_MEAN_IDENTITY of the smoother's."""
    import json

    from tolerances import RTOL_SMOOTHED_MEAN_IDENTITY

    read, doc = json.loads(json.dumps(read)), json.loads(json.dumps(doc))
    identity = doc["days"] is None and not doc["model"]["drift"]
    for key in IDENTITY_FIELDS:
        got, want = read["daily_mean"].pop(key), doc["daily_mean"].pop(key)
        assert (abs(got - want) <= RTOL_SMOOTHED_MEAN_IDENTITY * abs(want)) if identity else got == want, key
    assert json.dumps(read, sort_keys=True, allow_nan=False) == json.dumps(doc, sort_keys=True, allow_nan=False)
