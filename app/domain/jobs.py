"""The one job function: run by the executor's workers and by ``aqf fit``.

``run_job(series, config) -> result`` takes plain data (the normalized series of
:mod:`app.domain.ingest` and config of :mod:`app.domain.configs`) and returns the plain
result document of :mod:`app.domain.results`. The workers run :func:`run_job_stored`, the
same computation with the result made in the form the store keeps
(:class:`~app.domain.results.StoredResult`): the per-sample arrays as arrays, no sample times.
"""

from __future__ import annotations

from typing import Any

import numpy as np

import aqf
from aqf.cosinor import cosinor
from aqf.identify import PRIOR_PURPOSE

from .configs import build_model, candidate_models, fit_options, model_arguments, window_samples
from .ingest import series_times
from .results import StoredResult, result_document, stored_result_document


def series_array(series: dict[str, Any]) -> np.ndarray:
    """The values of a normalized series as floats, NaN where a sample is missing."""
    return np.array([np.nan if v is None else float(v) for v in series["values"]], dtype=float)


def run_job(series: dict[str, Any], config: dict[str, Any]) -> dict[str, Any]:
    """Identify theta on the identification window, then estimate the states on the whole series."""
    start, times, times_utc = series_times(series)
    return result_document(times=times, times_utc=times_utc, **_computed(series, config, start))


def run_job_stored(series: dict[str, Any], config: dict[str, Any]) -> StoredResult:
    """:func:`run_job` as the store keeps its result: ``join_result(*run_job_stored(s, c)) == run_job(s, c)``."""
    start = series_times({**series, "values": ()})[0]  # the start only: no sample times
    return stored_result_document(series=series, **_computed(series, config, start))


def _step_scan(model: aqf.Drcm, z: np.ndarray, est: aqf.Estimate, start: Any, interval: float,
               timezone: str | None) -> aqf.StepScan | None:
    """The per-day answers of a series over more than one local day with a constant daily mean:
    the steps at local midnights (:func:`aqf.scan_steps`, its default 5 % false-step rate);
    None for one local day or a drifting mean (the rows are then the estimate's)."""
    if not model.constant_mean or est.days is None or len(est.days) < 2:
        return None
    return aqf.scan_steps(model, z, start=start, tau=interval, tz=timezone)


def _computed(series: dict[str, Any], config: dict[str, Any], start: Any) -> dict[str, Any]:
    """The fit, the estimate and the cosinor of a series: the parts of its result document."""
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
    est = aqf.estimate(model, fit.theta, z, start=start, smooth=True, tau=interval, tz=config.get("timezone"))
    return {"fit": fit, "estimate": est, "model": model, "model_arguments": arguments, "fit_options": options,
            "config": config, "start": start, "zone": series.get("zone"), "identification_samples": n_id,
            "choice": choice, "steps": _step_scan(model, z, est, start, interval, config.get("timezone")),
            "cosinor": cosinor(z, interval_minutes=interval, period=arguments["period"], start=start).to_json()}
