"""CPU time of a multi-day job with and without its step scan, and with the scan's former route.

    python -m benchmarks.step_scan_cost                  # 2 and 7 days, 3 rounds, seeds 1..
    python -m benchmarks.step_scan_cost --days 7 14 --rounds 5

``app.domain.jobs.run_job`` on the series of ``tests/app_helpers.simulated`` from midnight
UTC (the default config: the AQF fit) in three variants called in turn within each round,
so that the ratios hold on a loaded machine: "no scan" (the scan switched off), "all
refits" (the scan's former route: its own MLE with the start search, theta refitted at
every midnight; ``aqf.steps.scan_fits(refit="all")``) and "job" (the shipped route: the
MLE started at the job's fit, one refit at the best midnight). The memo caches of
:mod:`aqf.functional` are cleared before each call. CPU time (time.process_time), the
best of the rounds. Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path
from unittest import mock

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))


def _former_scan(model, z, fit, est, start, interval, timezone):
    """The job's step scan by the former route (module docstring)."""
    import aqf.steps

    if not model.constant_mean or est.days is None or len(est.days) < 2:
        return None
    return aqf.steps.decide(aqf.steps.scan_fits(model, z, start=start, tau=interval, tz=timezone, refit="all"))


VARIANTS = {"no scan": lambda *args: None, "all refits": _former_scan, "job": None}


def job_cpu(series: dict, variant: str) -> tuple[float, dict]:
    """CPU seconds of one ``run_job`` call of ``variant`` and its result."""
    from app.domain import jobs
    from app.domain.configs import parse_config_json
    from aqf.functional import clear_caches

    clear_caches()
    patch = VARIANTS[variant]
    with contextlib.nullcontext() if patch is None else mock.patch.object(jobs, "_step_scan", patch):
        t0 = time.process_time()
        result = jobs.run_job(series, parse_config_json({}))
        return time.process_time() - t0, result


def main(argv=None) -> int:
    from app_helpers import series_json, simulated

    ap = argparse.ArgumentParser(prog="python -m benchmarks.step_scan_cost", description=__doc__.split("\n")[0])
    ap.add_argument("--days", type=int, nargs="+", default=[2, 7])
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    from app.domain.ingest import parse_series_json

    warm = parse_series_json(series_json(simulated(0, n=2 * 288)), tolerance=0.1)
    for variant in VARIANTS:  # imports and compiled kernels loaded before the first measurement
        job_cpu(warm, variant)
    print("days  seed  " + "  ".join(f"{v} (ms)" for v in VARIANTS) + "  steps (all refits / job)")
    for days in args.days:
        best = {v: float("inf") for v in VARIANTS}
        for seed in range(1, args.rounds + 1):
            series = parse_series_json(series_json(simulated(seed, n=288 * days)), tolerance=0.1)
            cells, found = [], []
            for variant in VARIANTS:
                cpu, result = job_cpu(series, variant)
                best[variant] = min(best[variant], cpu)
                cells.append(f"{1e3 * cpu:.0f}")
                if variant != "no scan":
                    found.append(len(result["steps"]["found"]))
            print(f"{days}  {seed}  " + "  ".join(cells) + f"  {found[0]} / {found[1]}", flush=True)
        print(f"{days}  best  " + "  ".join(f"{1e3 * best[v]:.0f}" for v in VARIANTS), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
