"""Speed of reading uploads: aqf.io parse times and a cohort batch submitted through the API.

    python -m benchmarks.ingest                  # 10 000 subjects x 1 day, 100 000 Observations
    python -m benchmarks.ingest --subjects 1000 --observations 10000   # smaller

Measured, each the best of ``--repeats`` runs (wall clock, time.perf_counter):

1. ``aqf.io.read_csv`` of a cohort CSV (subject_id,time,temperature; one day at 5 min per
   subject: 288 rows each, RFC 3339 times) from bytes;
2. ``aqf.io.read_fhir`` of a collection Bundle of body-temperature Observations
   (valueQuantity in Cel, effectiveDateTime; 100 patients) from bytes;
3. ``POST /v1/batches?config_id=...`` with the cohort CSV through the ASGI app
   (FastAPI TestClient, a fresh store: a SQLite file in a temp dir and a private schema of
   the PostgreSQL server on 127.0.0.1:5432 (``--stores``); an executor that only records
   the submitted ids): from the request to the 202 answer, i.e. parsing, storing every
   series and job, and handing every job to the executor (the fits themselves not included);
   with ``--steps`` also the CPU time of each step of it, called one after another.

Prints the numbers and the load average before and after (the machine's other work
inflates every wall-clock figure). Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

import aqf.io

SEED = 20260101


def cohort_csv(subjects: int, samples: int = 288, interval_minutes: float = 5.0) -> bytes:
    """A cohort CSV: a 24 h rhythm plus noise per subject, 2024-03-01 from 00:00Z."""
    rng = np.random.default_rng(SEED)
    k = np.arange(samples)
    base = np.datetime64("2024-03-01T00:00:00", "s") + (k * interval_minutes * 60).astype("timedelta64[s]")
    times = np.char.add(np.datetime_as_string(base, unit="s").astype(str), "Z")
    rhythm = 36.8 + 0.4 * np.cos(2 * np.pi * (k * interval_minutes - 960.0) / 1440.0)
    lines = ["subject_id,time,temperature"]
    for i in range(subjects):
        values = np.char.mod("%.3f", rhythm + rng.normal(0.0, 0.15, samples))
        sid = f"S{i + 1:05d}"
        lines.extend(f"{sid},{t},{v}" for t, v in zip(times, values))
    return ("\n".join(lines) + "\n").encode()


def fhir_bundle(observations: int, patients: int = 100, interval_minutes: float = 5.0) -> bytes:
    """A collection Bundle of ``observations`` body temperatures spread over ``patients``."""
    rng = np.random.default_rng(SEED)
    per = observations // patients
    start = np.datetime64("2024-03-01T00:00:00", "s")
    entries = []
    for p in range(patients):
        for k in range(per):
            t = start + np.timedelta64(int(k * interval_minutes * 60), "s")
            entries.append({"resource": {
                "resourceType": "Observation", "status": "final",
                "code": {"coding": [{"system": "http://loinc.org", "code": "8310-5"}]},
                "subject": {"reference": f"Patient/p{p:04d}"},
                "effectiveDateTime": f"{t}Z",
                "valueQuantity": {"value": round(36.8 + 0.15 * float(rng.normal()), 3), "unit": "Cel",
                                  "system": "http://unitsofmeasure.org", "code": "Cel"}}})
    return json.dumps({"resourceType": "Bundle", "type": "collection", "entry": entries}).encode()


def best(fn, repeats: int) -> tuple[float, float, object]:
    """The best wall time of ``fn()`` over the repeats, the CPU time of the process in that run
    (all its threads: with the other work of the machine it is what an idle machine's wall time
    would be), and the result."""
    runs, out = [], None
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        runs.append((time.perf_counter() - t0, time.process_time() - c0))
    wall, cpu = min(runs)
    return wall, cpu, out


PG_URL = "postgresql://postgres@127.0.0.1:5432/test"


def _store_url(store: str, tmp: str) -> tuple[str, str | None]:
    """(database URL, schema) of a fresh store: a SQLite file in ``tmp``, or a private PostgreSQL schema."""
    if store == "sqlite":
        return f"sqlite:///{tmp}/bench.sqlite3", None
    return os.environ.get("AQF_BENCH_POSTGRES_URL", PG_URL), f"bench_{os.getpid()}_{int(time.time() * 1e6) % 10**9}"


def api_batch_seconds(body: bytes, subjects: int, store: str, repeats: int) -> tuple[float, float, int]:
    """Best wall time of POST /v1/batches with the cohort CSV (a fresh store each time), the
    CPU time of that run and the jobs submitted."""
    import warnings

    warnings.filterwarnings("ignore", message=".*httpx.*")  # the test client's notice about its HTTP library
    from fastapi.testclient import TestClient

    from app.domain.keys import create_key
    from app.main import create_app
    from app.settings import Settings
    from app.store.sql import SqlStore

    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests"))
    from app_helpers import NullExecutor  # records the submitted ids, runs nothing

    runs, submitted = [], 0
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            url, schema = _store_url(store, tmp)
            # the per-tenant quotas are raised to the batch: they guard a shared service, not a benchmark
            settings = Settings(database_url=url, workers=1, max_body_bytes=len(body) + 1,
                                quota_subjects_per_batch=subjects, quota_queued_jobs=subjects)
            executor = NullExecutor()
            app = create_app(settings, executor=executor, store=SqlStore(url, schema=schema))
            try:
                with TestClient(app, base_url="http://127.0.0.1") as client:
                    client.headers["Authorization"] = "Bearer " + create_key(app.state.store, name="bench",
                                                                             tenant="bench")[1]
                    config_id = client.post("/v1/model-configs", json={}).json()["id"]
                    c0, t0 = time.process_time(), time.perf_counter()
                    r = client.post(f"/v1/batches?config_id={config_id}&unit=Cel", content=body,
                                    headers={"content-type": "text/csv"})
                    runs.append((time.perf_counter() - t0, time.process_time() - c0))
                    if r.status_code != 202:
                        raise SystemExit(f"POST /v1/batches answered {r.status_code}: {r.text[:500]}")
                    submitted = len(executor.submitted)
            finally:
                if schema:
                    SqlStore(url, schema=schema).drop()
    wall, cpu = min(runs)
    return wall, cpu, submitted


def submission_steps(body: bytes, store: str) -> list[tuple[str, float]]:
    """CPU seconds (this thread) of each step of accepting a CSV batch, called one after another as
    the batch route calls them: read the CSV, make the payloads, pair them with the config, store
    the series, store the jobs (a fresh store)."""
    from app.domain.configs import normalize_config
    from app.domain.ingest import from_read_result
    from app.domain.specs import pair_with_config
    from app.schemas import ModelConfigCreate
    from app.store.sql import SqlStore
    from app.store.tenant import TenantStore

    steps = []

    def step(name, fn):
        c0 = time.thread_time()
        out = fn()
        steps.append((name, time.thread_time() - c0))
        return out

    with tempfile.TemporaryDirectory() as tmp:
        url, schema = _store_url(store, tmp)
        sql = SqlStore(url, schema=schema)
        sql.initialize()
        try:
            tenant = TenantStore(sql, "bench")
            config = normalize_config(ModelConfigCreate.model_validate({}))
            config_id = tenant.create_config(config)["id"]
            result = step("aqf.io.read_csv", lambda: aqf.io.read_csv(body, unit="Cel"))
            read = step("payloads", lambda: from_read_result(result, subject_field="subject_id"))
            plan = step("config checks", lambda: pair_with_config(read.payloads, config, config_id=config_id))
            series = step("store the series", lambda: tenant.create_series([s.series for s in plan.specs]))
            step("store the jobs", lambda: tenant.create_jobs([(s["id"], config_id) for s in series], batch=True))
        finally:
            if schema:
                sql.drop()
            sql.dispose()
    return steps


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subjects", type=int, default=10_000, help="subjects of the cohort CSV (one day each)")
    ap.add_argument("--observations", type=int, default=100_000, help="Observations of the FHIR Bundle")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-api", action="store_true", help="parse times only")
    ap.add_argument("--stores", nargs="+", choices=["sqlite", "postgresql"], default=["sqlite", "postgresql"],
                    help="stores of the batch submission (PostgreSQL: a private schema on 127.0.0.1:5432, or "
                         "AQF_BENCH_POSTGRES_URL)")
    ap.add_argument("--steps", action="store_true", help="also the CPU time of each step of the submission")
    args = ap.parse_args(argv)
    print(f"load average (start): {' '.join(f'{x:.2f}' for x in os.getloadavg())}; CPUs: {os.cpu_count()}")
    csv_bytes = cohort_csv(args.subjects)
    wall, cpu, result = best(lambda: aqf.io.read_csv(csv_bytes, unit="Cel"), args.repeats)
    rows = csv_bytes.count(b"\n") - 1
    print(f"aqf.io.read_csv: {args.subjects} subjects, {rows} rows, {len(csv_bytes) / 1e6:.1f} MB: "
          f"{wall:.2f} s wall, {cpu:.2f} s CPU ({len(result)} series read, {len(result.errors)} refused)")
    fhir_bytes = fhir_bundle(args.observations)
    wall, cpu, result = best(lambda: aqf.io.read_fhir(fhir_bytes), args.repeats)
    print(f"aqf.io.read_fhir: {args.observations} Observations, {len(fhir_bytes) / 1e6:.1f} MB: "
          f"{wall:.2f} s wall, {cpu:.2f} s CPU ({len(result)} series read, {len(result.errors)} refused)")
    for store in [] if args.no_api else args.stores:
        wall, cpu, submitted = api_batch_seconds(csv_bytes, args.subjects, store, args.repeats)
        print(f"POST /v1/batches (CSV, {args.subjects} subjects, {store}) -> 202: {wall:.2f} s wall, {cpu:.2f} s CPU "
              f"({submitted} jobs submitted)")
        if args.steps:
            steps = submission_steps(csv_bytes, store)
            print(f"  steps ({store}, CPU s): " + ", ".join(f"{name} {seconds:.2f}" for name, seconds in steps))
    print(f"load average (end): {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
