"""The Docker image: built from the repository's Dockerfile, run, used through the API, restarted.

Needs a Docker engine and the Dockerfile's base image. Without a registry the base is the local
stand-in of ``tests/docker/build_base.sh`` (``.ci/run`` builds it). Without either the test is
skipped with the reason, except under CI=true, where it fails.
"""

from __future__ import annotations

import json
import re
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass

import httpx
import pytest
from app_helpers import REPO, csv_text, free_port, simulated, wait_job
from docker_helpers import COMMAND_TIMEOUT, base_image, docker, require_engine_and_base, wait_healthy

pytestmark = pytest.mark.docker

RUNTIME_UID = "10001"
LABEL = "org.aqf-thermometry.test=docker"
# Bounded waits (seconds). A cold build installs numpy/scipy/numba and compiles the kernels.
BUILD_TIMEOUT = 900
HEALTHY_TIMEOUT = 120  # the HEALTHCHECK probes every 10 s; the start period is 60 s
JOB_TIMEOUT = 120


@pytest.fixture(scope="module")
def image() -> Iterator[str]:
    """The image built from the Dockerfile under a tag of this run (the layer cache is kept)."""
    require_engine_and_base()
    tag = f"aqf-thermometry:test-{uuid.uuid4().hex[:12]}"
    docker("build", "--label", LABEL, "-t", tag, str(REPO), timeout=BUILD_TIMEOUT)
    try:
        yield tag
    finally:
        # --no-prune keeps the parent layers: they are the build cache of the next run.
        docker("rmi", "--no-prune", tag, check=False)


@dataclass
class Container:
    name: str
    port: int
    key: str

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def wait_healthy(self, timeout: float = HEALTHY_TIMEOUT) -> float:
        return wait_healthy(self.name, timeout)


@pytest.fixture(scope="module")
def container(image) -> Iterator[Container]:
    """The service on a loopback port with a named volume for /data; removed with it afterwards."""
    suffix = uuid.uuid4().hex[:12]
    name, volume = f"aqf-test-{suffix}", f"aqf-test-data-{suffix}"
    docker("volume", "create", "--label", LABEL, volume)
    try:
        port = free_port()
        # the image binds 0.0.0.0, so the service starts only with an API key in its store
        key = docker("run", "--rm", "-v", f"{volume}:/data", image, "aqf", "keys", "create", "--name", "docker-test",
                     timeout=COMMAND_TIMEOUT).stdout.strip()
        docker("run", "-d", "--name", name, "--label", LABEL, "-p", f"127.0.0.1:{port}:8000",
               "-v", f"{volume}:/data", "-e", "AQF_WORKERS=1", image)
        try:
            yield Container(name, port, key)
        finally:
            docker("rm", "-f", "-v", name, check=False)
    finally:
        docker("volume", "rm", "-f", volume, check=False)


def test_image_carries_no_build_settings(image):
    """The layers the Dockerfile adds carry no pip settings, index URL or CA bundle of the build host."""
    base = base_image()
    env = json.loads(docker("image", "inspect", "--format", "{{json .Config.Env}}", image).stdout)
    assert not [e for e in env if e.startswith("PIP_")], env
    base_layers = len(docker("image", "history", "-q", base).stdout.split())
    history = docker("image", "history", "--no-trunc", "--format", "{{.CreatedBy}}", image).stdout.splitlines()
    own = history[: len(history) - base_layers]  # newest first; the base's entries come last
    assert own and any("aqf.warmup" in h for h in own), own
    for line in own:
        assert not re.search(r"PIP_(CERT|INDEX_URL|EXTRA_INDEX_URL|TRUSTED_HOST)|pip\.conf|\.pem|\.crt", line), line
    assert docker("image", "inspect", "--format", "{{.Config.User}}", image).stdout.strip() == "aqf"


def test_run_job_restart_and_find_it(container):
    t_healthy = container.wait_healthy()
    print(f"healthy after {t_healthy:.1f} s")
    # The service runs as the unprivileged user, also its worker processes.
    assert docker("exec", container.name, "id", "-u").stdout.strip() == RUNTIME_UID
    uids = docker("exec", container.name, "sh", "-c",
                  "awk '/^Uid:/ {print $2}' /proc/[0-9]*/status | sort -u").stdout.split()
    assert uids == [RUNTIME_UID], uids
    assert docker("exec", container.name, "sh", "-c", "test ! -e /opt/aqf/bin/pip && test ! -e /src",
                  check=False).returncode == 0, "pip or the source tree is in the runtime image"

    with httpx.Client(base_url=container.url, timeout=30.0,
                      headers={"Authorization": f"Bearer {container.key}"}) as client:
        values = simulated(seed=7)
        r = client.post("/v1/series?unit=Cel", content=csv_text({"D01": values}), headers={"content-type": "text/csv"})
        assert r.status_code == 201, r.text
        series_id = r.json()["ids"][0]
        r = client.post("/v1/jobs", json={"series_id": series_id, "config": {"method": "aqf"}})
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        t0 = time.monotonic()
        job = wait_job(client, job_id, timeout=JOB_TIMEOUT)
        print(f"first job {job['status']} after {time.monotonic() - t0:.2f} s")
        assert job["status"] == "succeeded", job
        result = client.get(f"/v1/jobs/{job_id}/result")
        assert result.status_code == 200, result.text
        assert result.json()["n_samples"] == len(values)

    # The kernels came from the cache compiled at build time: nothing under the user's cache
    # (or anywhere outside /data and /tmp) was written in the container.
    changed = docker("diff", container.name).stdout.splitlines()
    assert not [c for c in changed if "/home/aqf/.cache/numba" in c], changed

    docker("restart", "--time", "20", container.name, timeout=COMMAND_TIMEOUT)
    print(f"healthy again after {container.wait_healthy():.1f} s")
    with httpx.Client(base_url=container.url, timeout=30.0,
                      headers={"Authorization": f"Bearer {container.key}"}) as client:
        again = client.get(f"/v1/jobs/{job_id}")
        assert again.status_code == 200, again.text
        assert again.json()["status"] == "succeeded"
        assert again.json()["finished_at"] == job["finished_at"]
        r = client.get(f"/v1/jobs/{job_id}/result")
        assert r.status_code == 200, r.text
        assert r.json() == result.json()
        assert client.get(f"/v1/series/{series_id}").json()["values"] == pytest.approx(values, rel=1e-12)
