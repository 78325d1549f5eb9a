"""Load on a real ``aqf serve``: concurrent clients submit jobs and poll them to the end.

``.venv/bin/python -m benchmarks.service_load [--clients 50] [--jobs 2000] [--workers 2]
[--database-url URL]`` starts the service on a free loopback port (SQLite in a temporary
directory unless ``--database-url``), makes an API key, and runs ``--clients`` threads that
together submit ``--jobs`` jobs (``POST /v1/jobs`` with one simulated day inline, each with
an ``Idempotency-Key``) and poll ``GET /v1/jobs/{id}`` every 0.25 s until the job finishes.
It prints the count of errors (answers other than 2xx) and of lost jobs (not succeeded),
p50/p99 of the submit and status latencies, the wall time and the load average. Not a test:
nothing is asserted; the numbers go to docs/performance.md.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))


def percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(q * (len(s) - 1))))]


def main(argv: list[str] | None = None) -> int:
    from app_helpers import LiveServer, series_json, simulated

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--clients", type=int, default=50)
    p.add_argument("--jobs", type=int, default=2000)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--database-url")
    args = p.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="aqf-load-"))
    url = args.database_url or f"sqlite:///{tmp / 'load.sqlite3'}"
    server = LiveServer(url, tmp / "server.log", workers=args.workers, AQF_QUOTA_REQUESTS_PER_MINUTE="10000000",
                        AQF_QUOTA_QUEUED_JOBS=str(args.jobs + 1)).start()
    bodies = [{"series": series_json(simulated(seed=1000 + i % 20), subject=f"L{i % 20:02d}"), "config": {}}
              for i in range(20)]
    submit_ms: list[float] = []
    status_ms: list[float] = []
    errors: list[str] = []
    outcomes: dict[str, int] = {}
    lock = threading.Lock()
    local = threading.local()

    def client() -> httpx.Client:
        if not hasattr(local, "client"):
            local.client = server.client()
        return local.client

    def one(i: int) -> None:
        c = client()
        t0 = time.perf_counter()
        r = c.post("/v1/jobs", json=bodies[i % len(bodies)], headers={"Idempotency-Key": str(uuid.uuid4())})
        with lock:
            submit_ms.append(1000 * (time.perf_counter() - t0))
        if r.status_code != 202:
            with lock:
                errors.append(f"submit {r.status_code}")
            return
        job_id = r.json()["id"]
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline:
            t0 = time.perf_counter()
            r = c.get(f"/v1/jobs/{job_id}")
            with lock:
                status_ms.append(1000 * (time.perf_counter() - t0))
            if r.status_code != 200:
                with lock:
                    errors.append(f"status {r.status_code}")
                return
            status = r.json()["status"]
            if status in ("succeeded", "failed", "canceled"):
                with lock:
                    outcomes[status] = outcomes.get(status, 0) + 1
                return
            time.sleep(0.25)
        with lock:
            outcomes["timeout"] = outcomes.get("timeout", 0) + 1

    load_before = os.getloadavg()
    t0 = time.perf_counter()
    try:
        with ThreadPoolExecutor(args.clients) as pool:
            list(pool.map(one, range(args.jobs)))
    finally:
        wall = time.perf_counter() - t0
        load_after = os.getloadavg()
        server.stop()
    lost = args.jobs - outcomes.get("succeeded", 0)
    print(f"clients {args.clients}, jobs {args.jobs}, server workers {args.workers}, store {url.split(':')[0]}")
    print(f"wall {wall:.1f} s ({args.jobs / wall:.1f} jobs/s); outcomes {outcomes}; errors {len(errors)} "
          f"{sorted(set(errors))[:5]}; lost {lost}")
    for name, xs in (("submit", submit_ms), ("status", status_ms)):
        if xs:
            print(f"{name}: n {len(xs)}, p50 {percentile(xs, 0.5):.1f} ms, p99 {percentile(xs, 0.99):.1f} ms, "
                  f"mean {statistics.fmean(xs):.1f} ms")
    print(f"load average before {load_before[0]:.2f} / after {load_after[0]:.2f} (1 min), "
          f"{os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
