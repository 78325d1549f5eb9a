"""docker-compose.yml in containers: 2 API replicas and 2 Celery workers on PostgreSQL over Redis.

The stack is the repository's docker-compose.yml under a project name of this run, its API
replicas on free loopback ports (``AQF_API_PORTS``), and an override file that names the images
of this run: the service image built by compose under a tag of its own, and for Redis and
PostgreSQL the local stand-ins of ``tests/docker/build_services.sh`` (no registry here). Every
service starts in order of health (``depends_on: condition: service_healthy``).

A 100-subject batch goes in through one replica; one worker container is killed (SIGKILL) while
it holds leases on jobs of the batch; the other worker finishes the batch. Every job then is
``succeeded`` exactly once, counted through the API (both replicas) and in PostgreSQL, and the
jobs the killed worker held were run again by the other one. The stack and its volumes are
removed afterwards, whatever happened.

Compose: Debian's ``docker-compose`` (1.29; ``.ci/run`` installs it) or the ``docker compose``
plugin, whichever is on the machine. Needs the Docker engine, the Dockerfile's base image and
the stand-ins; without them the test is skipped with the reason, except under CI=true.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest
from app_helpers import REPO, free_port, simulated, skip_unless_ci, submit_csv_batch, wait_batch
from docker_helpers import COMMAND_TIMEOUT, docker, require_engine_and_base, standin_image, wait_healthy

pytestmark = pytest.mark.docker

SUBJECTS = 100
# Four days per subject: each job also scans three local midnights for steps (a few tenths of a
# second), so the batch runs long enough for a worker to be caught holding its jobs.
SUBJECT_SAMPLES = 4 * 288
API_REPLICAS = 2
WORKERS = 2
# Bounded waits (seconds). A cold build installs the dependencies and compiles the kernels; a
# killed worker's jobs come back after its leases expire (AQF_LEASE_SECONDS in the compose file).
BUILD_TIMEOUT = 900
HEALTHY_TIMEOUT = 240  # per container: start periods of 60 s, probes every 10-15 s, a loaded machine
UP_TIMEOUT = 300  # `up` waits for the health of what each service depends on
KILL_TIMEOUT = 300  # until a worker holds leases on jobs of the batch (the suite's other worker shares the CPU)
SETTLE_SECONDS = 1.0  # after pausing a worker: what PostgreSQL received from it before it froze is committed by then
BATCH_TIMEOUT = 300
DOWN_TIMEOUT = 180


def compose_command() -> list[str]:
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    if docker("compose", "version", check=False).returncode == 0:
        return ["docker", "compose"]
    skip_unless_ci("no compose: install Debian's docker-compose or the docker compose plugin")
    raise AssertionError("unreachable")


def free_port_pair() -> int:
    """A free loopback port whose successor is free too (the replicas' range)."""
    for _ in range(100):
        port = free_port()
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port + 1))
            except OSError:
                continue
        return port
    raise AssertionError("no two consecutive free loopback ports")


@dataclass
class Stack:
    """One compose project: the repository's file plus this run's override, on this run's ports."""

    command: list[str]
    project: str
    override: Path
    first_port: int
    key: str = ""
    env: dict[str, str] = field(default_factory=dict)

    def compose(self, *args: str, timeout: float = COMMAND_TIMEOUT, check: bool = True) -> subprocess.CompletedProcess:
        cmd = [*self.command, "-p", self.project, "-f", str(REPO / "docker-compose.yml"), "-f", str(self.override),
               *args]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO,
                           env={**os.environ, **self.env})
        if check and r.returncode != 0:
            raise AssertionError(f"compose {' '.join(args[:3])} exited {r.returncode}:\n{r.stdout[-2000:]}\n"
                                 f"{r.stderr[-3000:]}")
        return r

    def containers(self, service: str) -> list[str]:
        """The names of the service's containers, in the order of their replica number."""
        ids = self.compose("ps", "-q", service).stdout.split()
        names = [docker("inspect", "--format", "{{.Name}}", i).stdout.strip().lstrip("/") for i in ids]
        return sorted(names, key=lambda n: int(re.search(r"(\d+)$", n).group(1)))

    def client(self, replica: int) -> httpx.Client:
        return httpx.Client(base_url=f"http://127.0.0.1:{self.first_port + replica}", timeout=30.0,
                            headers={"Authorization": f"Bearer {self.key}"})

    def psql(self, sql: str) -> list[list[str]]:
        """Rows of ``sql`` run by psql in the postgres container, as the service's role and database."""
        (pg,) = self.containers("postgres")
        r = docker("exec", pg, "sh", "-c", 'psql -U "$POSTGRES_USER" -d "$POSTGRES_DB" -v ON_ERROR_STOP=1 -At -c "$1"',
                   "psql", sql)
        return [line.split("|") for line in r.stdout.splitlines()]


@pytest.fixture(scope="module")
def stack(tmp_path_factory) -> Iterator[Stack]:
    """The stack up and healthy with an API key; brought down with its volumes and image afterwards."""
    require_engine_and_base()
    command = compose_command()
    suffix = uuid.uuid4().hex[:10]
    image = f"aqf-thermometry:test-compose-{suffix}"
    override = tmp_path_factory.mktemp("compose") / "override.yml"
    # YAML is a superset of JSON.
    override.write_text(json.dumps({"services": {
        "redis": {"image": standin_image("redis")},
        "postgres": {"image": standin_image("postgres")},
        "api": {"image": image},
        "worker": {"image": image},
    }}, indent=2))
    port = free_port_pair()
    st = Stack(command, f"aqfcompose{suffix}", override, port, env={"AQF_API_PORTS": f"{port}-{port + 1}"})
    try:
        t0 = time.monotonic()
        st.compose("build", timeout=BUILD_TIMEOUT)
        size = int(docker("image", "inspect", "--format", "{{.Size}}", image).stdout)
        print(f"compose build {time.monotonic() - t0:.0f} s; service image {size / 1e6:.0f} MB")
        # The replicas bind 0.0.0.0, so they start only with an API key in the store: created
        # first by a one-off api container (which starts postgres and redis and waits for their health).
        t0 = time.monotonic()
        st.key = st.compose("run", "--rm", "-T", "api", "aqf", "keys", "create", "--name", "compose-test",
                            timeout=UP_TIMEOUT).stdout.strip().splitlines()[-1]
        st.compose("up", "-d", "--no-build", "--scale", f"worker={WORKERS}", timeout=UP_TIMEOUT)
        for service in ("postgres", "redis", "api", "worker"):
            for name in st.containers(service):
                wait_healthy(name, HEALTHY_TIMEOUT)
        print(f"stack healthy {time.monotonic() - t0:.0f} s after the first start")
        yield st
    finally:
        r = st.compose("down", "-v", "--remove-orphans", "-t", "20", timeout=DOWN_TIMEOUT, check=False)
        docker("rmi", "--no-prune", image, check=False)  # the parent layers are the next build's cache
        assert r.returncode == 0, r.stderr[-3000:]


def _all_jobs(client: httpx.Client, batch_id: str) -> list[dict]:
    items, cursor = [], None
    while True:
        r = client.get("/v1/jobs", params={"batch": batch_id, "limit": 500, **({"cursor": cursor} if cursor else {})})
        assert r.status_code == 200, r.text
        items += r.json()["items"]
        cursor = r.json()["next_cursor"]
        if not cursor:
            return items


def _kill_a_worker_holding_leases(stack: Stack, batch_id: str) -> tuple[str, str, set[str]]:
    """SIGKILL the first worker container seen holding leases on the batch's jobs.

    The container is paused (frozen: it can start no statement) while its leases are read, and
    killed as it stands, so the jobs returned are those it held when it died; when it
    finished them between the poll and the pause, it runs on and the poll goes on.

    Returns (killed container, its hostname, the job ids it held when it died).
    """
    hosts = {docker("inspect", "--format", "{{.Config.Hostname}}", n).stdout.strip(): n
             for n in stack.containers("worker")}
    deadline = time.monotonic() + KILL_TIMEOUT
    while True:
        assert time.monotonic() < deadline, "no worker took a job of the batch"
        holders = {row[0].split(":", 1)[0] for row in stack.psql(
            f"SELECT worker_id FROM jobs WHERE batch_id = '{batch_id}' AND status = 'running'")}
        victims = sorted(holders & hosts.keys())
        if not victims:
            left = stack.psql(f"SELECT count(*) FROM jobs WHERE batch_id = '{batch_id}' AND status <> 'succeeded'")
            assert left[0][0] != "0", "the batch finished before a worker could be seen holding its jobs"
            time.sleep(0.2)
            continue
        host = victims[0]
        docker("pause", hosts[host])
        time.sleep(SETTLE_SECONDS)  # a commit it sent before it froze lands first
        held = {row[0] for row in stack.psql(
            f"SELECT id FROM jobs WHERE batch_id = '{batch_id}' AND status = 'running' AND worker_id LIKE '{host}:%'")}
        if held:
            break
        docker("unpause", hosts[host])
    docker("kill", hosts[host])
    while docker("inspect", "--format", "{{.State.Running}}", hosts[host]).stdout.strip() == "true":
        time.sleep(0.1)
    return hosts[host], host, held


def test_batch_survives_a_killed_worker(stack):
    assert len(stack.containers("api")) == API_REPLICAS
    workers = stack.containers("worker")
    assert len(workers) == WORKERS
    subjects = {f"S{i:03d}": simulated(seed=2000 + i, n=SUBJECT_SAMPLES) for i in range(SUBJECTS)}
    with stack.client(0) as api0, stack.client(1) as api1:
        t0 = time.monotonic()
        created = submit_csv_batch(api0, subjects)
        batch_id, job_ids = created["id"], set(created["job_ids"])
        assert re.fullmatch(r"[0-9a-f]+", batch_id) and len(job_ids) == SUBJECTS, created

        killed, killed_host, held = _kill_a_worker_holding_leases(stack, batch_id)
        t_kill = time.monotonic()
        assert held, "the killed worker held no job of the batch when it died"
        print(f"killed {killed} {t_kill - t0:.1f} s after submission, holding {len(held)} jobs")

        batch = wait_batch(api1, batch_id, timeout=BATCH_TIMEOUT)
        print(f"batch done {time.monotonic() - t0:.1f} s after submission, "
              f"{time.monotonic() - t_kill:.1f} s after the kill")
        assert batch["done"] and batch["total"] == SUBJECTS, batch
        assert batch["counts"]["succeeded"] == SUBJECTS, batch["counts"]

        # Through the API, on both replicas: each job of the batch once, succeeded.
        for client in (api0, api1):
            jobs = _all_jobs(client, batch_id)
            assert sorted(j["id"] for j in jobs) == sorted(job_ids)
            assert {j["status"] for j in jobs} == {"succeeded"}
        by_id = {j["id"]: j for j in jobs}
        assert all(by_id[j]["attempts"] >= 2 for j in held), [by_id[j]["attempts"] for j in held]
        for job_id in sorted(held)[:3]:
            r = api0.get(f"/v1/jobs/{job_id}/result")
            assert r.status_code == 200, r.text
            assert r.json()["n_samples"] == len(subjects["S000"])

    # In the store: one succeeded row and one result per job, the held ones finished by the survivor.
    statuses = dict(stack.psql(f"SELECT status, count(*) FROM jobs WHERE batch_id = '{batch_id}' GROUP BY status"))
    assert statuses == {"succeeded": str(SUBJECTS)}, statuses
    results = stack.psql("SELECT count(*), count(DISTINCT r.job_id) FROM results r JOIN jobs j ON j.id = r.job_id "
                         f"WHERE j.batch_id = '{batch_id}'")
    assert results == [[str(SUBJECTS), str(SUBJECTS)]], results
    held_sql = ", ".join(f"'{j}'" for j in sorted(held))
    finishers = stack.psql(f"SELECT DISTINCT split_part(worker_id, ':', 1) FROM jobs WHERE id IN ({held_sql})")
    survivor_hosts = {docker("inspect", "--format", "{{.Config.Hostname}}", n).stdout.strip()
                      for n in workers if n != killed}
    assert {row[0] for row in finishers} <= survivor_hosts and killed_host not in survivor_hosts, finishers
    # The killed container stayed down (docker kill counts as stopped for `restart: unless-stopped`).
    assert docker("inspect", "--format", "{{.State.Running}}", killed).stdout.strip() == "false"
