"""CPU time of each stage of the service's job on one-day subjects, in the worker and in the writer.

    python -m benchmarks.job_stages                 # 200 one-day subjects of benchmarks/service.py
    python -m benchmarks.job_stages --subjects 500

The stages of ``app.domain.jobs.run_job_stored`` called one after another on the cohort and
config of the service benchmark (the 4dDRCM with R fixed): the prior resolved for the fit,
the fit, the parts of the estimate's summary (``aqf.estimate_summary``: its prior, the
filter pass, the last filtered state and the innovations, the whiteness test; one local
day of a constant mean runs no smoother), the cosinor and the summary document; then what
the answer costs on its way to the store (the pipe's pickling both ways, the summary's
JSON). Then the whole job in one call and ``aqf.identify`` of the reference's model (what
``identify_many`` runs per subject) in the same process, so their ratio holds on a loaded
machine, and what a reader of the whole document pays once per read (the per-sample arrays
recomputed: ``app.domain.jobs.result_arrays``). CPU time (time.process_time), summed over
the subjects. Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import pickle
import sys
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import numpy as np  # noqa: E402

import aqf  # noqa: E402
import aqf.io  # noqa: E402

from .service import BENCHMARK_CONFIG, cohort  # noqa: E402


def _series(n: int) -> tuple[list[dict], list[np.ndarray]]:
    from app_helpers import csv_text

    from app.domain.ingest import series_payload

    subjects = cohort(n)
    recordings = aqf.io.read_csv(csv_text(subjects), unit="Cel").recordings
    return [series_payload(r) for r in recordings], [np.asarray(v) for v in subjects.values()]


def stage_times(series: list[dict], config: dict) -> dict[str, float]:
    """Seconds of CPU per stage, summed over ``series`` (the job's calls, one after another)."""
    from app.domain.configs import build_model, fit_options, model_arguments, window_samples
    from app.domain.ingest import series_times
    from app.domain.jobs import series_array
    from app.domain.results import stored_result_document
    from aqf.cosinor import cosinor
    from aqf.functional import prepare, run_filter
    from aqf.identify import PRIOR_PURPOSE

    est = importlib.import_module("aqf.estimate")
    spent: dict[str, float] = defaultdict(float)
    for s in series:
        clock = [time.process_time()]

        def stage(name: str) -> None:
            now = time.process_time()
            spent[name] += now - clock[0]
            clock[0] = now

        start = series_times({**s, "values": ()})[0]
        interval, z = float(s["interval_minutes"]), series_array(s)
        n_id = window_samples(config, interval=interval, n_total=len(z))
        arguments, model = model_arguments(config, interval=interval), build_model(config, interval=interval)
        stage("inputs and the model")
        resolved = model.prior_for(PRIOR_PURPOSE[fit_options(config, model)["method"]], z[:n_id])
        options = fit_options(config, resolved)
        stage("fit: the prior resolved on the window")
        fit = aqf.identify(resolved, z[:n_id], **options)
        stage("fit: identify")
        problem = prepare(model, z, purpose="estimate")
        stage("estimate summary: its prior (prepare)")
        system, run = run_filter(problem, fit.theta, sensitivities=False)
        stage("estimate summary: the filter pass")
        *_, innovations = est._filtered(problem.z[:, 0], system.H[0], run, last_only=True)
        stage("estimate summary: the last filtered state, the innovations")
        est.ljung_box(innovations)
        stage("estimate summary: whiteness (Ljung-Box)")
        summary = aqf.estimate_summary(model, fit.theta, z, start=start, tau=interval, tz=config.get("timezone"))
        stage("(the estimate summary in one call)")
        cos = cosinor(z, interval_minutes=interval, period=arguments["period"], start=start).to_json()
        stage("cosinor")
        stored = stored_result_document(series=s, fit=fit, estimate=summary, model=model, model_arguments=arguments,
                                        fit_options=options, config=config, start=start, zone=s.get("zone"),
                                        identification_samples=n_id, choice=None, cosinor=cos)
        stage("the summary document")
        message = pickle.dumps(("succeeded", "job", {"result": stored.summary, "arrays": stored.arrays}))
        stage("answer: pickled for the pipe")
        pickle.loads(message)
        stage("answer: unpickled by the parent")
        json.dumps(stored.summary)
        stage("writer: the summary's JSON")
    return spent


def reading_times(series: list[dict], config: dict) -> float:
    """Seconds of CPU to recompute the per-sample arrays of each job's stored summary (a read)."""
    from app.domain.jobs import result_arrays, run_job_stored

    summaries = [json.loads(json.dumps(run_job_stored(s, config).summary)) for s in series]
    t0 = time.process_time()
    for s, summary in zip(series, summaries):
        result_arrays(s, config, summary)
    return time.process_time() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.job_stages", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subjects", type=int, default=200, help="one-day subjects")
    args = ap.parse_args(argv)
    from app.domain.configs import parse_config_json
    from app.domain.jobs import run_job_stored

    series, values = _series(args.subjects)
    config = parse_config_json(BENCHMARK_CONFIG)
    aqf.warmup()
    stage_times(series[:3], config)  # first calls out of the way
    print(f"load before: {os.getloadavg()}")
    spent = stage_times(series, config)
    n = len(series)
    for name, seconds in spent.items():
        print(f"  {name:55s} {1e3 * seconds / n:7.3f} ms")
    summed = sum(v for k, v in spent.items() if not k.startswith("("))
    print(f"  {'sum of the stages (without the call in parentheses)':55s} {1e3 * summed / n:7.3f} ms")
    t0 = time.process_time()
    for s in series:
        run_job_stored(s, config)
    job = (time.process_time() - t0) / n
    reference = aqf.Drcm4(tau=5.0, period=1440.0, R=BENCHMARK_CONFIG["R"])
    t0 = time.process_time()
    for z in values:
        aqf.identify(reference, z)
    fit = (time.process_time() - t0) / n
    print(f"  run_job_stored in one call {1e3 * job:.2f} ms; identify of the reference's model {1e3 * fit:.2f} ms; "
          f"ratio {job / fit:.2f}")
    reading = reading_times(series, config) / n
    print(f"  a read of the whole document: the per-sample arrays recomputed {1e3 * reading:.2f} ms")
    print(f"load after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
