"""The job report: one self-contained HTML page for one subject's result."""

from __future__ import annotations

import json
from typing import Any, Mapping

import aqf.plot

from .common import (FOOTER, finite, fmt, fmt_interval, inline_svg, normal_interval, render,
                     warning_messages)

PLOT_WIDTH, PLOT_HEIGHT = 900, 460

#: How each identified parameter is named and explained; other parameters keep their key.
PARAMETERS = {
    "lambda": ("λ (1/min)", "decay rate of the thermoregulation deviation"),
    "sigma": ("σ (°C)", "intensity of the deviation (its stationary standard deviation)"),
    "noise_std": ("noise std (°C)", "standard deviation of the measurement noise, estimated (sqrt R)"),
}


def _estimate_rows(result: Mapping[str, Any]) -> list[dict]:
    theta, se = result.get("theta") or {}, result.get("std_errors") or {}
    rows = []
    for key, value in theta.items():
        name, meaning = PARAMETERS.get(key, (key, "model parameter"))
        if key == "lambda" and finite(value):
            meaning += f"; correlation time 1/λ = {1.0 / value:.0f} min"
        rows.append({"name": name, "value": fmt(value), "se": fmt(se.get(key)),
                     "ci": normal_interval(value, se.get(key), positive=True), "meaning": meaning})
    mean, circ = result.get("daily_mean") or {}, result.get("circadian") or {}
    smoothed = mean.get("smoothed_value") is not None
    dm, dm_std = (mean.get("smoothed_value"), mean.get("smoothed_std")) if smoothed else (mean.get("value"), mean.get("std"))
    rows.append({"name": "daily mean (°C)", "value": fmt(dm, 2, fixed=True), "se": fmt(dm_std, 2, fixed=True),
                 "ci": normal_interval(dm, dm_std, 2, fixed=True),
                 "meaning": "the constant level u* the daily curve oscillates about ("
                            + ("smoothed: all samples seen" if smoothed else "filtered, at the last sample") + ")"})
    rows.append({"name": "amplitude (°C)", "value": fmt(circ.get("amplitude"), 2, fixed=True), "se": "–", "ci": "–",
                 "meaning": "half the peak-to-trough range of the fitted circadian wave"})
    rows.append({"name": "acrophase", "value": circ.get("acrophase_clock") or "–", "se": "–", "ci": "–",
                 "meaning": "local clock time of the peak of the fitted circadian wave"})
    return rows


def _cosinor_rows(cosinor: Mapping[str, Any] | None) -> list[dict]:
    if not cosinor:
        return []
    ci, se = cosinor.get("ci95") or {}, cosinor.get("std_errors") or {}

    def interval(key, digits=2):
        pair = ci.get(key)
        return "–" if not pair else fmt_interval(pair[0], pair[1], digits, fixed=True)

    clock = ci.get("acrophase_clock")
    se_peak = finite(se.get("acrophase_minutes"))
    return [
        {"name": "MESOR (°C)", "value": fmt(cosinor.get("mesor"), 2, fixed=True),
         "se": fmt(se.get("mesor"), 2, fixed=True), "ci": interval("mesor"),
         "meaning": "rhythm-adjusted mean (compare with the daily mean)"},
        {"name": "amplitude (°C)", "value": fmt(cosinor.get("amplitude"), 2, fixed=True),
         "se": fmt(se.get("amplitude"), 2, fixed=True), "ci": interval("amplitude"),
         "meaning": "half the peak-to-trough range of the fitted cosine"},
        {"name": "acrophase", "value": cosinor.get("acrophase_clock") or fmt(cosinor.get("acrophase_minutes"), 0, fixed=True),
         "se": "–" if se_peak is None else f"{se_peak:.0f} min",
         "ci": f"{clock[0]} – {clock[1]}" if clock else "whole cycle (no clear rhythm)",
         "meaning": "clock time of the peak of the fitted cosine"},
    ]


def _data_sentence(result: Mapping[str, Any], series: Mapping[str, Any]) -> dict:
    n = int(series.get("n_samples") or len(series.get("values") or []))
    observed = series.get("n_observed", n)
    interval = finite(series.get("interval_minutes")) or 0.0
    n_id = result.get("identification_samples")
    text = (f"{observed} of {n} samples observed every {interval:g} min"
            + (f" ({series.get('missing_samples')} missing in {series.get('gaps')} gap(s))" if observed != n else "")
            + (f"; θ was identified on the first {n_id} samples ({n_id * interval / 60:.1f} h) and the curve"
               f" estimated on all {n}." if n_id else "."))
    return {"level": "info", "text": text}


def _fit_sentences(result: Mapping[str, Any]) -> list[dict]:
    out = []
    method, optimizer = str(result.get("method", "")).upper(), result.get("optimizer", "")
    if result.get("converged"):
        out.append({"level": "ok", "text": f"The {method} fit converged after {result.get('iterations')} iterations "
                                           f"({result.get('evaluations')} evaluations, optimizer {optimizer})."})
    else:
        out.append({"level": "warn", "text": f"The {method} fit did not converge ({result.get('message')}): the "
                                             "numbers are the last iterate and should not be reported."})
    for key, on_bound in (result.get("on_bound") or {}).items():
        if on_bound:
            name = PARAMETERS.get(key, (key,))[0].split(" ")[0]
            out.append({"level": "warn", "text": f"{name} ended on a bound of its search interval: this series "
                                                 "does not determine it well."})
    if result.get("scale_calibrated"):
        out.append({"level": "warn", "text": "The AQF did not identify the noise scale; σ was fixed by the condition "
                                             "that the standardized innovations have unit variance."})
    return out


def _whiteness_sentences(result: Mapping[str, Any]) -> list[dict]:
    w = (result.get("diagnostics") or {}).get("whiteness") or {}
    p, q, lags = finite(w.get("p_value")), finite(w.get("statistic")), w.get("lags")
    if p is None:
        return []
    out = []
    if p >= 0.05:
        out.append({"level": "ok", "text": f"The standardized innovations pass the Ljung-Box test of whiteness "
                                           f"(Q = {q:.1f} over {lags} lags, p = {p:.2f}): the model accounts for "
                                           "the serial correlation of the series."})
    else:
        out.append({"level": "warn", "text": f"The standardized innovations fail the Ljung-Box test of whiteness "
                                             f"(Q = {q:.1f} over {lags} lags, p = {p:.3g}): structure is left that the "
                                             "model does not explain (artefacts, a change of the daily level, a "
                                             "second harmonic); read the standard errors as optimistic."})
    var = finite(w.get("variance"))
    if var is not None and abs(var - 1.0) > 0.5:
        out.append({"level": "warn", "text": f"Their variance is {var:.2f} instead of 1: the measurement noise R or "
                                             "σ does not match the data."})
    return out


def diagnostics(result: Mapping[str, Any], series: Mapping[str, Any]) -> list[dict]:
    """The diagnostics in words, each {"level": "ok" | "warn" | "info", "text"}."""
    items = [_data_sentence(result, series), *_fit_sentences(result), *_whiteness_sentences(result)]
    items += [{"level": "warn", "text": message} for message in warning_messages(result)]
    return items


def _configuration(result: Mapping[str, Any], config: Mapping[str, Any] | None) -> list[tuple[str, str]]:
    """The model as resolved for this series, then the submitted settings it does not show."""
    resolved = dict(result.get("model") or {})
    resolved.update(method=result.get("method"), optimizer=result.get("optimizer"))
    submitted = {k: v for k, v in (config or {}).items() if v is not None and k not in resolved}
    return [(k, json.dumps(v, ensure_ascii=False, sort_keys=True)) for k, v in {**resolved, **submitted}.items()]


def job_report_html(result: Mapping[str, Any], series: Mapping[str, Any], *, job: Mapping[str, Any] | None = None,
                    config: Mapping[str, Any] | None = None) -> str:
    """The job report page (inline CSS, the plot as inline SVG, no script, no external asset).

    Parameters
    ----------
    result : the result document of the job (as stored; ``cosinor`` and ``warnings`` optional).
    series : the normalized series (``start``, ``interval_minutes``, ``values``, ...).
    job : {"id", "status", "finished_at"} of the job, optional.
    config : the model configuration as submitted, optional (the resolved model is in the result).
    """
    job = job or {}
    data = aqf.plot.plot_data_from_result(result, series)
    view = {
        "job_id": job.get("id") or result.get("job_id") or "",
        "subject": series.get("subject_id"),
        "status": job.get("status"),
        "finished_at": str(job["finished_at"]) if job.get("finished_at") else None,
        "period_text": data.title.split(": ", 1)[-1],
        "curve_kind": data.curve_kind,
        "estimates": _estimate_rows(result),
        "cosinor": _cosinor_rows(result.get("cosinor")),
        "cosinor_lags": (result.get("cosinor") or {}).get("maxlags"),
        "diagnostics": diagnostics(result, series),
        "configuration": _configuration(result, config),
        "footer": FOOTER,
    }
    svg = aqf.plot.render_svg(data, PLOT_WIDTH, PLOT_HEIGHT)
    return render("job_report.html.j2", view=view, plot_svg=inline_svg(svg))
