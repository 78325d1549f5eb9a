"""The one job function: run by the executor's workers and by ``aqf fit``.

``run_job(series, config) -> result`` takes plain data (the normalized series of
:mod:`app.domain.ingest` and config of :mod:`app.domain.configs`) and returns the plain
result document of :mod:`app.domain.results`. The workers run :func:`run_job_stored`, the
same fit with the result made in the form the store keeps
(:class:`~app.domain.results.StoredResult`): the summary only, from the estimate's summary
(:func:`aqf.estimate_summary`: no per-sample arrays, no smoother for one day of a constant
daily mean). A reader of the whole document gets it from :func:`stored_result`, which
recomputes the per-sample arrays from the stored series and theta (:func:`result_arrays`).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

import aqf
from aqf.cosinor import cosinor
from aqf.identify import PRIOR_PURPOSE

from .configs import build_model, candidate_models, fit_options, model_arguments, window_samples
from .ingest import series_times
from .results import (PER_SAMPLE, StoredResult, join_result, per_sample_arrays, result_document,
                      stored_result_document)


def series_array(series: dict[str, Any]) -> np.ndarray:
    """The values of a normalized series as floats, NaN where a sample is missing."""
    return np.array([np.nan if v is None else float(v) for v in series["values"]], dtype=float)


def run_job(series: dict[str, Any], config: dict[str, Any]) -> dict[str, Any]:
    """Identify theta on the identification window, then estimate the states on the whole series."""
    start, times, times_utc = series_times(series)
    return result_document(times=times, times_utc=times_utc, **_computed(series, config, start, _full_estimate))


def run_job_stored(series: dict[str, Any], config: dict[str, Any]) -> StoredResult:
    """:func:`run_job` as the store keeps its result: its summary, whose per-sample arrays
    :func:`result_arrays` recomputes. ``join_result(summary, result_arrays(s, c, summary))``
    is ``run_job(s, c)``, the smoothed daily mean of one local day of a constant mean aside
    (the filter's value of :func:`aqf.estimate_summary`, within about 1e-13 C)."""
    start = series_times({**series, "values": ()})[0]  # the start only: no sample times
    return stored_result_document(series=series, **_computed(series, config, start, aqf.estimate_summary))


def result_arrays(series: dict[str, Any], config: dict[str, Any], summary: dict[str, Any]) -> dict[str, np.ndarray]:
    """The per-sample arrays of a stored summary, by their stored names: the smoothed estimate
    of the series at the stored theta with the model the job estimated with, the same call
    as :func:`run_job`'s and so the same values (bit for bit on the same machine and libraries)."""
    interval = float(series["interval_minutes"])
    model = build_model(config, interval=interval, harmonics=summary["model"]["harmonics"],
                        drift=summary["model"]["drift"])
    start = series_times({**series, "values": ()})[0]
    theta = np.array(summary[PER_SAMPLE]["theta"], dtype=float)
    # no tau: the per-day rows are in the summary already, and the arrays do not depend on them
    return per_sample_arrays(aqf.estimate(model, theta, series_array(series), start=start, smooth=True,
                                          tz=config.get("timezone")))


def stored_result(store: Any, job: dict[str, Any], series: dict[str, Any] | None = None,
                  summary: dict[str, Any] | None = None) -> dict[str, Any] | None:
    """The whole result document of a succeeded ``job`` from ``store`` (None without a result).

    A summary (``summary``, or read from ``store``) stored without its arrays gets them from
    :func:`result_arrays`, on the job's series (``series``, or read) and config; a result stored with its arrays
    (before they were recomputed) is joined with them. ``store`` is the tenant's view
    (:class:`app.store.tenant.TenantStore`) in the routes: another tenant's job, series or
    config is not found there.
    """
    summary = summary if summary is not None else store.get_result(job["id"])
    if summary is None:
        return None
    if PER_SAMPLE not in summary:
        return join_result(summary, store.get_result_arrays(job["id"]))
    series = series if series is not None else store.get_series(job["series_id"])
    config = store.get_config(job["config_id"])
    if series is None or config is None:  # pragma: no cover - erased with the job
        return None
    return join_result(summary, result_arrays(series, config["config"], summary))


def _step_scan(model: aqf.Drcm, z: np.ndarray, fit: aqf.FitResult, est: aqf.Estimate, start: Any,
               interval: float, timezone: str | None) -> aqf.StepScan | None:
    """The per-day answers of a series over more than one local day with a constant daily mean:
    the steps at local midnights (:func:`aqf.scan_steps`, its default 5 % false-step rate, its
    MLE without a step started at the job's fit); None for one local day or a drifting mean
    (the rows are then the estimate's)."""
    if not model.constant_mean or est.days is None or len(est.days) < 2:
        return None
    return aqf.scan_steps(model, z, start=start, tau=interval, tz=timezone, theta_start=fit.theta)


def _full_estimate(model: aqf.Drcm, theta: np.ndarray, z: np.ndarray, start: Any, *, tau: float,
                   tz: str | None) -> aqf.Estimate:
    return aqf.estimate(model, theta, z, start=start, smooth=True, tau=tau, tz=tz)


def _computed(series: dict[str, Any], config: dict[str, Any], start: Any,
              estimator: Callable[..., Any]) -> dict[str, Any]:
    """The fit, the estimate (:func:`aqf.estimate` with the smoother, or its summary: ``estimator``)
    and the cosinor of a series: the parts of its result document."""
    interval = float(series["interval_minutes"])
    z = series_array(series)
    n_id = window_samples(config, interval=interval, n_total=len(z))
    arguments = model_arguments(config, interval=interval)
    choice = None
    if config.get("harmonics", 1) == "auto":
        window = z[:n_id]
        candidates = candidate_models(config, interval=interval, n_observed=int(np.isfinite(window).sum()))
        choice = aqf.compare(candidates, window, method="mle")
        model = choice.chosen.model
    else:
        model = build_model(config, interval=interval)
    # the model resolved on the window as identify resolves it: the defaults of the parameters
    # the config does not name come from it (the floor of R), and identify is given it, so the
    # prior is computed once
    resolved = model.prior_for(PRIOR_PURPOSE[fit_options(config, model)["method"]], z[:n_id])
    options = fit_options(config, resolved)
    fit = aqf.identify(resolved, z[:n_id], **options)
    est = estimator(model, fit.theta, z, start, tau=interval, tz=config.get("timezone"))
    return {"fit": fit, "estimate": est, "model": model, "model_arguments": arguments, "fit_options": options,
            "config": config, "start": start, "zone": series.get("zone"), "identification_samples": n_id,
            "choice": choice, "steps": _step_scan(model, z, fit, est, start, interval, config.get("timezone")),
            "cosinor": cosinor(z, interval_minutes=interval, period=arguments["period"], start=start).to_json()}
