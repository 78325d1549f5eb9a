"""CPU time of each stage of the service's job on one-day subjects, in the worker and in the writer.

    python -m benchmarks.job_stages                 # 200 one-day subjects of benchmarks/service.py
    python -m benchmarks.job_stages --subjects 500

The stages of ``app.domain.jobs.run_job_stored`` called one after another on the cohort and
config of the service benchmark (the 4dDRCM with R fixed): the prior resolved for the fit,
the fit, the estimate's parts (its prior, the filter pass, the filtered states, the
whiteness test, the smoother, the per-day rows, the smoothed daily mean's variance), the
cosinor and the result document; then what the answer costs on its way to the store (the
pipe's pickling both ways, packing the arrays, the summary's JSON). Then the whole job in
one call and ``aqf.identify`` of the reference's model (what ``identify_many`` runs per
subject) in the same process, so their ratio holds on a loaded machine. CPU time
(time.process_time), summed over the subjects. Not a test: nothing is asserted.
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
    from app.store.sql import pack_arrays
    from aqf.cosinor import cosinor
    from aqf.days import day_rows
    from aqf.functional import prepare, run_filter
    from aqf.identify import PRIOR_PURPOSE
    from aqf.smoother import linear_functional_variance, ud_rts_smoother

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
        stage("estimate: its prior (prepare)")
        system, run = run_filter(problem, fit.theta, sensitivities=False)
        stage("estimate: the filter pass")
        *_, innovations = est._filtered(problem.z[:, 0], system.H[0], run)
        stage("estimate: the filtered states")
        est.ljung_box(innovations)
        stage("estimate: whiteness (Ljung-Box)")
        smoothed = ud_rts_smoother(system, run, problem.z)
        stage("estimate: the smoother")
        day_rows(problem.model, smoothed, problem.z, tau=interval, start=start, tz=config.get("timezone"))
        stage("estimate: the per-day rows")
        n = problem.z.shape[0]
        linear_functional_variance(smoothed, np.full(n, 1.0 / n), problem.model.readout.daily_mean)
        smoothed.covariance  # noqa: B018 - what the estimate multiplies out
        stage("estimate: the smoothed mean's variance, covariances")
        estimate = aqf.estimate(model, fit.theta, z, start=start, smooth=True, tau=interval,
                                tz=config.get("timezone"))
        stage("(the estimate in one call)")
        cos = cosinor(z, interval_minutes=interval, period=arguments["period"], start=start).to_json()
        stage("cosinor")
        stored = stored_result_document(series=s, fit=fit, estimate=estimate, model=model, model_arguments=arguments,
                                        fit_options=options, config=config, start=start, zone=s.get("zone"),
                                        identification_samples=n_id, choice=None, cosinor=cos)
        stage("the result document")
        message = pickle.dumps(("succeeded", "job", {"result": stored.summary, "arrays": stored.arrays}))
        stage("answer: pickled for the pipe")
        pickle.loads(message)
        stage("answer: unpickled by the parent")
        pack_arrays(stored.arrays)
        stage("writer: the arrays packed")
        json.dumps(stored.summary)
        stage("writer: the summary's JSON")
    return spent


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
    print(f"  {'sum of the stages (without the estimate in one call)':55s} {1e3 * summed / n:7.3f} ms")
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
    print(f"load after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
