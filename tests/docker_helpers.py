"""The Docker engine, the Dockerfile's base image and the stand-in images, for the docker tests.

Without a registry the base and the service images are local stand-ins built from Debian's
packages by ``tests/docker/`` (``.ci/run`` builds them). When the engine or an image cannot be
had a test is skipped with the reason, except under CI=true, where it fails.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import time

from app_helpers import REPO, skip_unless_ci

COMMAND_TIMEOUT = 60  # seconds: any docker command that is not a build


def docker(*args: str, timeout: float = COMMAND_TIMEOUT, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(["docker", *args], capture_output=True, text=True, timeout=timeout)
    if check and r.returncode != 0:
        raise AssertionError(f"docker {' '.join(args[:3])} ... exited {r.returncode}:\n{r.stderr[-3000:]}")
    return r


def base_image() -> str:
    """The image the Dockerfile's stages start from (its first FROM)."""
    text = (REPO / "Dockerfile").read_text()
    m = re.search(r"^FROM\s+(\S+)", text, flags=re.MULTILINE)
    assert m, "Dockerfile has no FROM line"
    return m.group(1)


def require_engine_and_base() -> str:
    if shutil.which("docker") is None:
        skip_unless_ci("no docker client on PATH")
    try:
        info = docker("info", "--format", "{{.ServerVersion}}", timeout=20, check=False)
    except subprocess.TimeoutExpired:
        skip_unless_ci("the Docker engine does not answer (docker info timed out)")
    if info.returncode != 0:
        skip_unless_ci(f"no Docker engine: {info.stderr.strip()[:300]}")
    base = base_image()
    if docker("image", "inspect", base, check=False).returncode != 0:
        skip_unless_ci(f"base image {base} is not present and no registry is reachable; "
                       f"build the stand-in with: bash tests/docker/build_base.sh {base}")
    return base


def standin_image(service: str) -> str:
    """The tag of the local stand-in for ``service`` (redis, postgres), which must exist."""
    script = REPO / "tests" / "docker" / "build_services.sh"
    tag = subprocess.run(["bash", str(script), "--tag", service], capture_output=True, text=True,
                         check=True, timeout=COMMAND_TIMEOUT).stdout.strip()
    if docker("image", "inspect", tag, check=False).returncode != 0:
        skip_unless_ci(f"stand-in image {tag} is not present; build it with: bash tests/docker/build_services.sh")
    return tag


def container_logs(name: str, tail: int = 60) -> str:
    r = docker("logs", "--tail", str(tail), name, check=False)
    return (r.stdout + r.stderr)[-4000:]


def wait_healthy(name: str, timeout: float) -> float:
    """Seconds until the container's health check reports healthy; fails on exit, unhealthy or timeout."""
    t0 = time.monotonic()
    while True:
        state = json.loads(docker("inspect", "--format", "{{json .State}}", name).stdout)
        health = (state.get("Health") or {}).get("Status")
        if health == "healthy":
            return time.monotonic() - t0
        if not state["Running"] or health == "unhealthy":
            raise AssertionError(f"container {name} {health or state['Status']}:\n{_health_log(state)}\n"
                                 f"{container_logs(name)}")
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"container {name} not healthy after {timeout} s (status {health}):\n"
                                 f"{_health_log(state)}\n{container_logs(name)}")
        time.sleep(0.5)


def _health_log(state: dict) -> str:
    """The last health probes: when each ran, its exit code and what it printed."""
    probes = (state.get("Health") or {}).get("Log") or []
    return "\n".join(f"probe {p['Start'][11:23]}..{p['End'][11:23]} exit {p['ExitCode']}: {p['Output'].strip()[:300]}"
                     for p in probes[-5:])
