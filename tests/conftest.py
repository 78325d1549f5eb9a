"""Fixtures of the numerical tests (the constants themselves live in tests/constants.py), and
how the suite is split over parallel workers (pytest-xdist; scripts/test.sh runs ``-n``).

Parallel workers share nothing a test writes: every store is a fresh SQLite file under the
test's tmp_path, a PostgreSQL database or schema of a random name, every broker a private
redis-server or a RabbitMQ vhost of a random name, every server a free loopback port, every
Docker image, container, volume and compose project a name of its own. What they do share is
the numba cache of the kernels (compiled once, :func:`_compile_kernels_once`) and the Docker
engine's layer cache (the docker tests run in one worker, one after the other).
"""

from __future__ import annotations

import fcntl
import functools
import hashlib
import os
import tempfile
from pathlib import Path

import pytest

import aqf
from constants import N_DAY, SEED_DAY, THETA_TRUE, U_STAR

# The docker tests (the image build and run, the compose stack) are one xdist group, scheduled
# first: the compose build reuses the image build's layers up to the compiled kernels, and while
# that worker waits on the Docker engine for minutes the others run the rest of the suite.
DOCKER_GROUP = "docker"


@pytest.fixture(scope="module")
def day() -> aqf.functional.Problem:
    """The seeded simulated day (N_DAY samples at THETA_TRUE) prepared with the paper's prior."""
    model = aqf.Drcm4(u_star=U_STAR)
    return aqf.prepare(model, aqf.simulate(model, THETA_TRUE, N_DAY, seed=SEED_DAY))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Group the tests for ``--dist loadgroup`` and put the docker group first.

    The tests of a module that use its module- or class-scoped fixtures are one group (one per
    parameter of such a fixture): the fixture (a live server, a Celery cluster, a fitted
    cohort) is then set up once, by one worker, not once on each. Every other test is
    scheduled on its own. With ``--no-loadscope-reorder`` (scripts/test.sh) the groups are
    handed out in this order.
    """
    for item in items:
        if item.get_closest_marker("docker") is not None:
            item.add_marker(pytest.mark.xdist_group(DOCKER_GROUP))
        elif (group := _shared_fixture_group(item)) is not None:
            item.add_marker(pytest.mark.xdist_group(group))
    items.sort(key=lambda item: item.get_closest_marker("docker") is None)  # stable: the rest keeps its order


def _shared_fixture_group(item: pytest.Item) -> str | None:
    """``module`` (``module[param,...]`` for a parametrized fixture) when the test uses a module- or class-scoped fixture, else None."""
    fixtures = getattr(item, "_fixtureinfo", None)
    if fixtures is None:
        return None
    shared = sorted(name for name, defs in fixtures.name2fixturedefs.items()
                    if defs and defs[-1].scope in ("module", "class"))
    if not shared:
        return None
    params = getattr(getattr(item, "callspec", None), "params", {})
    values = [str(params[name]) for name in shared if name in params]
    return item.module.__name__ + (f"[{','.join(values)}]" if values else "")


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    """Under pytest-xdist: every kernel compiled (or loaded) before a worker sets up its first test.

    The workers share the kernels' numba cache; without this each would compile the same
    kernels at the same time on a cold cache, and so would the servers a module-scoped
    fixture starts (a hook, not a fixture: it runs before the fixtures of every scope).
    The docker tests need no kernel in the worker.
    """
    if "PYTEST_XDIST_WORKER" in os.environ and item.get_closest_marker("docker") is None:
        _compile_kernels_once()


@functools.cache
def _compile_kernels_once() -> None:
    """``aqf.warmup(all_sizes=True)`` under an exclusive lock shared by the workers of this checkout.

    The first worker compiles into the cache while the others wait; they then load from it.
    The lock is a file in the temp dir named after the package's location, so other checkouts
    (with caches of their own) are not held up.
    """
    package = Path(aqf.__file__).resolve().parent
    name = hashlib.sha1(str(package).encode()).hexdigest()[:16]
    with open(Path(tempfile.gettempdir()) / f"aqf-warmup-{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            aqf.warmup(all_sizes=True)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
