"""The one job function: run by the executor's workers and by ``aqf fit``.

``run_job(series, config) -> result`` takes plain data (the normalized series of
:mod:`app.domain.ingest` and config of :mod:`app.domain.configs`) and returns the plain
result document of :mod:`app.domain.results`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

import aqf
from aqf.cosinor import cosinor

from .configs import build_model, candidate_models, fit_options, model_arguments, window_samples
from .ingest import series_times
from .results import result_document


def series_array(series: dict[str, Any]) -> np.ndarray:
    """The values of a normalized series as floats, NaN where a sample is missing."""
    return np.array([np.nan if v is None else float(v) for v in series["values"]], dtype=float)


def run_job(series: dict[str, Any], config: dict[str, Any]) -> dict[str, Any]:
    """Identify theta on the identification window, then estimate the states on the whole series."""
    interval = float(series["interval_minutes"])
    start, times, times_utc = series_times(series)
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
    # the defaults of the parameters the config does not name, on this series (the floor of R)
    options = fit_options(config, model.prior_for("aqf", z[:n_id]))
    fit = aqf.identify(model, z[:n_id], **options)
    est = aqf.estimate(model, fit.theta, z, start=start, smooth=True, tau=interval, tz=config.get("timezone"))
    document = result_document(fit=fit, estimate=est, model=model, model_arguments=arguments, fit_options=options,
                               config=config, times=times, times_utc=times_utc, start=start, zone=series.get("zone"),
                               identification_samples=n_id, choice=choice)
    document["cosinor"] = cosinor(z, interval_minutes=interval, period=arguments["period"], start=start).to_json()
    return document
