"""Speed of reading uploads: aqf.io parse times and a cohort batch submitted through the API.

    python -m benchmarks.ingest                  # 10 000 subjects x 1 day, 100 000 Observations
    python -m benchmarks.ingest --subjects 1000 --observations 10000   # smaller

Measured, each the best of ``--repeats`` runs (wall clock, time.perf_counter):

1. ``aqf.io.read_csv`` of a cohort CSV (subject_id,time,temperature; one day at 5 min per
   subject: 288 rows each, RFC 3339 times) from bytes;
2. ``aqf.io.read_fhir`` of a collection Bundle of body-temperature Observations
   (valueQuantity in Cel, effectiveDateTime; 100 patients) from bytes;
3. ``POST /v1/batches?config_id=...`` with the cohort CSV through the ASGI app
   (FastAPI TestClient, a fresh SQLite store in a temp dir, an executor that only records
   the submitted ids): from the request to the 202 answer, i.e. parsing, storing every
   series and job, and handing every job to the executor (the fits themselves not included).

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


def api_batch_seconds(body: bytes, repeats: int) -> tuple[float, float, int]:
    """Best wall time of POST /v1/batches with the cohort CSV (a fresh store each time), the
    CPU time of that run and the jobs submitted."""
    import warnings

    warnings.filterwarnings("ignore", message=".*httpx.*")  # the test client's notice about its HTTP library
    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.settings import Settings

    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests"))
    from app_helpers import NullExecutor  # records the submitted ids, runs nothing

    runs, submitted = [], 0
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            settings = Settings(database_url=f"sqlite:///{tmp}/bench.sqlite3", workers=1,
                                max_body_bytes=len(body) + 1)
            executor = NullExecutor()
            with TestClient(create_app(settings, executor=executor)) as client:
                config_id = client.post("/v1/model-configs", json={}).json()["id"]
                c0, t0 = time.process_time(), time.perf_counter()
                r = client.post(f"/v1/batches?config_id={config_id}&unit=Cel", content=body,
                                headers={"content-type": "text/csv"})
                runs.append((time.perf_counter() - t0, time.process_time() - c0))
                if r.status_code != 202:
                    raise SystemExit(f"POST /v1/batches answered {r.status_code}: {r.text[:500]}")
                submitted = len(executor.submitted)
    wall, cpu = min(runs)
    return wall, cpu, submitted


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subjects", type=int, default=10_000, help="subjects of the cohort CSV (one day each)")
    ap.add_argument("--observations", type=int, default=100_000, help="Observations of the FHIR Bundle")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-api", action="store_true", help="parse times only")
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
    if not args.no_api:
        wall, cpu, submitted = api_batch_seconds(csv_bytes, args.repeats)
        print(f"POST /v1/batches (CSV, {args.subjects} subjects) -> 202: {wall:.2f} s wall, {cpu:.2f} s CPU "
              f"({submitted} jobs submitted)")
    print(f"load average (end): {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
