"""End-to-end throughput of the service: local executor against Celery workers, in one run.

    python -m benchmarks.run --executor local celery                  # 2000 one-day subjects
    python -m benchmarks.run --executor celery --brokers redis --workers 2 --chunk-sizes 1 5 25 100
    python -m benchmarks.run --executor celery --submit-subjects 10000 --subjects 0

Every configuration gets a fresh PostgreSQL database on 127.0.0.1:5432, one API process
(``aqf serve``) and, for Celery, ``aqf worker`` processes of one process each (a private
redis-server, or the machine's RabbitMQ in a private vhost). A batch of one-day subjects
(5-min sampling, the same simulated series for every configuration) is posted as one CSV;
the clock runs from the POST until the batch is done (polled every 0.25 s). The reference
is ``aqf.identify_many`` on the same series and the same number of processes (identify
only: no estimate, no store). Then, optionally, the time to accept a large CSV batch, and
the store's size per subject-day. Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from app_helpers import (CeleryWorker, LiveServer, PrivateRedis, csv_text, postgres_database,  # noqa: E402
                         rabbitmq_vhost, wait_batch)

import aqf  # noqa: E402

from .cpu import CpuMeter, postgres_backends, processes_named  # noqa: E402


#: The model config of the timed batch: the model the reference ``identify_many`` fits (the
#: 4dDRCM with the paper's noise R = 0.125^2 fixed), so that both sides run the same fit. The
#: service's default config estimates R too: a fit of three parameters, ~1.4x the CPU.
BENCHMARK_CONFIG = {"noise": "fixed", "R": 0.125**2}


def cohort(n: int, seed: int = 20260101) -> dict[str, list[float]]:
    model = aqf.Drcm4(tau=5.0, period=1440.0, R=0.125**2, u_star=36.0)
    return {f"S{i:05d}": [round(float(v), 4) for v in aqf.simulate(model, theta=(0.01, 0.3), n=288, seed=seed + i)]
            for i in range(n)}


def identify_many_rate(subjects: dict[str, list[float]], n_jobs: int) -> tuple[float, float]:
    """Fits per second of ``aqf.identify_many`` and its CPU ms per fit (this process and its pool)."""
    import resource

    import numpy as np

    model = aqf.Drcm4(tau=5.0, period=1440.0, R=0.125**2)
    series = [np.asarray(v) for v in subjects.values()]
    aqf.identify_many(model, series[: 2 * n_jobs], n_jobs=n_jobs)  # pool start-up and warm kernels

    def cpu() -> float:
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        return time.process_time() + children.ru_utime + children.ru_stime

    c0, t0 = cpu(), time.perf_counter()
    aqf.identify_many(model, series, n_jobs=n_jobs)
    return len(series) / (time.perf_counter() - t0), 1e3 * (cpu() - c0) / len(series)


def run_config(tmp: Path, csv: str, n: int, *, executor: str, broker: str | None, workers: int,
               chunk_size: int, store: str = "postgresql", submit_only: bool = False) -> dict:
    with ExitStack() as stack:
        if store == "sqlite":
            db = f"sqlite:///{tmp / f'bench-{time.monotonic_ns()}.sqlite3'}"
        else:
            db, drop = postgres_database("aqf_bench")
            stack.callback(drop)
        # the per-tenant quotas are raised to the batch: they guard a shared service, not a benchmark
        env = {"AQF_EXECUTOR": executor, "AQF_CHUNK_SIZE": str(chunk_size), "AQF_MAX_BODY_BYTES": str(2**31 - 1),
               "AQF_QUOTA_SUBJECTS_PER_BATCH": str(max(n, 1)), "AQF_QUOTA_QUEUED_JOBS": str(max(n, 1)),
               "AQF_QUOTA_REQUESTS_PER_MINUTE": str(10**6)}
        if broker == "redis":
            redis = PrivateRedis(tmp).start()
            stack.callback(redis.stop)
            env["AQF_BROKER_URL"] = redis.url
        elif broker == "rabbitmq":
            url, drop_vhost = rabbitmq_vhost()
            stack.callback(drop_vhost)
            env["AQF_BROKER_URL"] = url
        api = LiveServer(db, tmp / "api.log", workers=workers if executor == "local" else 1, **env)
        stack.callback(api.stop)
        pool = [] if executor == "local" or submit_only else [
            CeleryWorker(env | {"AQF_DATABASE_URL": db}, tmp / f"worker{i}.log", concurrency=1).launch()
            for i in range(workers)]
        for w in pool:
            stack.callback(w.stop)
        api.start(timeout=120)
        for w in pool:
            w.wait_ready()
        meter = _meter(api, pool, db, broker, redis if broker == "redis" else None)
        with api.client() as c:
            c.timeout = 600
            cid = c.post("/v1/model-configs", json=BENCHMARK_CONFIG).json()["id"]
            cpu0, t0 = meter.snapshot(), time.perf_counter()
            r = c.post(f"/v1/batches?config_id={cid}&unit=Cel", content=csv, headers={"content-type": "text/csv"})
            t_submit = time.perf_counter() - t0
            assert r.status_code == 202, r.text[:500]
            cpu1 = meter.snapshot()
            out = {"submit_s": t_submit,
                   "accept_cpu_s": {k: round(v, 2) for k, v in CpuMeter.between(cpu0, cpu1).items() if v}}
            if submit_only:
                return out
            b = wait_batch(c, r.json()["id"], timeout=3600)
            elapsed = time.perf_counter() - t0
            cpu2 = meter.snapshot()
            out.update(elapsed_s=elapsed, rate=n / elapsed, counts=b["counts"],
                       cpu_ms_per_job={k: round(1e3 * v / n, 2) for k, v in CpuMeter.between(cpu1, cpu2).items()})
            if store != "sqlite":
                out.update(store_sizes(db, n))
            return out


def _meter(api: LiveServer, pool: list[CeleryWorker], db: str, broker: str | None,
           redis: PrivateRedis | None) -> CpuMeter:
    """The processes of one configuration: the API process, its pool (local executor), each
    Celery worker's consumer and pool process, the database backends, the broker, this client.

    RabbitMQ is the machine's server (``beam.smp``), shared with whatever else uses it."""
    meter = CpuMeter()
    meter.add_tree("API process", api.proc.pid, children=False)
    meter.add_tree("local pool", api.proc.pid, itself=False)
    for i, w in enumerate(pool):
        meter.add_tree(f"celery {i} consumer", w.proc.pid, children=False)
        meter.add_tree(f"celery {i} pool", w.proc.pid, itself=False)
    if db.startswith("postgresql"):
        name = db.rsplit("/", 1)[1]
        meter.add("postgres backends", lambda: postgres_backends(name))
    if redis is not None:
        meter.add_tree("redis-server", redis.proc.pid)
    if broker == "rabbitmq":
        meter.add("rabbitmq-server", lambda: processes_named("beam.smp"))
    meter.add_tree("benchmark client", os.getpid(), children=False)
    return meter


def store_sizes(db: str, subject_days: int) -> dict:
    from sqlalchemy import create_engine, text

    eng = create_engine(db)
    try:
        with eng.connect() as c:
            size = {t: c.execute(text(f"SELECT pg_total_relation_size('{t}')")).scalar_one()
                    for t in ("series", "jobs", "results", "result_arrays")}
    finally:
        eng.dispose()
    return {"bytes_per_subject_day": {t: round(v / subject_days) for t, v in size.items()}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.run --executor ...", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--executor", nargs="+", choices=["local", "celery"], required=True)
    ap.add_argument("--subjects", type=int, default=2000, help="one-day subjects of the timed batch")
    ap.add_argument("--brokers", nargs="+", choices=["redis", "rabbitmq"], default=["redis", "rabbitmq"])
    ap.add_argument("--workers", nargs="+", type=int, default=[1, 2], help="Celery worker processes to compare")
    ap.add_argument("--local-workers", type=int, default=2, help="processes of the local executor")
    ap.add_argument("--stores", nargs="+", choices=["sqlite", "postgresql"], default=["postgresql"],
                    help="stores of the local executor (Celery runs on PostgreSQL)")
    ap.add_argument("--chunk-sizes", nargs="+", type=int, default=[25], help="AQF_CHUNK_SIZE values to compare")
    ap.add_argument("--submit-subjects", type=int, default=0, help="also time accepting a CSV batch of this many")
    ap.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    args = ap.parse_args(argv)
    print("load before:", os.getloadavg())
    rows, numbers = [], {"subjects": args.subjects}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if args.subjects:
            subjects = cohort(args.subjects)
            csv = csv_text(subjects)
            ref, ref_cpu = identify_many_rate(subjects, args.local_workers)
            numbers["identify_many"], numbers["identify_many_cpu_ms_per_fit"] = ref, ref_cpu
            print(f"  identify_many: {ref:.1f} fits/s, CPU {ref_cpu:.1f} ms per fit", flush=True)
            rows.append((f"identify_many, {args.local_workers} processes (identify only)", ref, None, ""))
            for executor in args.executor:
                configs = [(st, None, args.local_workers, 0) for st in args.stores] if executor == "local" else [
                    ("postgresql", b, w, ch) for b in args.brokers for w in args.workers for ch in args.chunk_sizes]
                for store, broker, workers, chunk in configs:
                    label = (f"local executor, {workers} processes, {store}" if executor == "local"
                             else f"celery/{broker}, {workers} worker(s), chunk {chunk}")
                    res = run_config(tmp, csv, args.subjects, executor=executor, broker=broker, workers=workers,
                                     chunk_size=chunk or 1, store=store)
                    numbers[label] = res
                    rows.append((label, res["rate"], res["submit_s"], json.dumps(res.get("bytes_per_subject_day", ""))))
                    print(f"  {label}: {res['rate']:.1f} subject-days/s (submit {res['submit_s']:.2f} s)", flush=True)
                    print("    CPU ms per job: " + ", ".join(f"{k} {v:.1f}" for k, v in res["cpu_ms_per_job"].items())
                          + f"; total {sum(res['cpu_ms_per_job'].values()):.1f}", flush=True)
        if args.submit_subjects:
            big = csv_text(cohort(args.submit_subjects, seed=7))
            for executor in args.executor:
                broker = None if executor == "local" else args.brokers[0]
                for store in (args.stores if executor == "local" else ["postgresql"]):
                    res = run_config(tmp, big, args.submit_subjects, executor=executor, broker=broker, workers=1,
                                     chunk_size=args.chunk_sizes[0], store=store, submit_only=True)
                    label = f"accept a {args.submit_subjects}-subject CSV ({len(big) / 1e6:.0f} MB), {executor}, {store}"
                    numbers[label] = res
                    rows.append((label, None, res["submit_s"], ""))
                    print(f"  {label}: {res['submit_s']:.2f} s; CPU s while accepting: "
                          + ", ".join(f"{k} {v:.2f}" for k, v in res["accept_cpu_s"].items()), flush=True)
    print("load after:", os.getloadavg())
    print(f"\n{'configuration':58s} {'subject-days/s':>15s} {'vs identify_many':>17s} {'submit s':>9s}  store bytes/subject-day")
    ref = numbers.get("identify_many")
    for label, rate, submit, sizes in rows:
        ratio = f"{rate / ref:.2f}x" if rate and ref else ""
        print(f"{label:58s} {rate or 0:15.1f} {ratio:>17s} {submit or 0:9.2f}  {sizes}")
    if args.json:
        Path(args.json).write_text(json.dumps(numbers, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
