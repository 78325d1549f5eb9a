"""The result document of a job, and the problem document of a failed one.

Both are plain JSON-ready data (no NaN: a missing number is ``None``) and carry no
measurement values in their messages.
"""

from __future__ import annotations

import copy
import math
from datetime import datetime
from typing import Any, Callable, NamedTuple

import numpy as np

import aqf

from ..problems import TYPE_BASE, UNOBSERVABLE_TYPE, field_error, problem_document
from .ingest import series_times


def _num(x: Any) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _nums(a: Any) -> list[float | None]:
    return [_num(v) for v in a]


def _pair(values: Any, names: tuple[str, ...], convert=_num) -> dict[str, Any]:
    return {name: convert(v) for name, v in zip(names, values)}


#: How the result names an estimated measurement noise: its std sqrt(R), in Cel like sigma.
NOISE_STD = "noise_std"


def public_names(model: aqf.Drcm) -> tuple[str, ...]:
    """The parameter names of the result: ``model.param_names``, the noise variance R shown as ``noise_std``."""
    names = list(model.param_names)
    if model.noise_parameter is not None:
        names[model.noise_parameter] = NOISE_STD
    return tuple(names)


def public_values(model: aqf.Drcm, theta: Any, std_errors: Any = None) -> tuple[list[float], list[float] | None]:
    """theta (and its standard errors) as the result shows them: an estimated R as the std
    sqrt(R), its SE by the delta method, SE(sqrt R) = SE(R) / (2 sqrt R)."""
    values = [float(v) for v in theta]
    errors = None if std_errors is None else [float(v) for v in std_errors]
    k = model.noise_parameter
    if k is not None:
        std = math.sqrt(values[k]) if values[k] >= 0 else math.nan
        values[k] = std
        if errors is not None:
            errors[k] = errors[k] / (2.0 * std) if std > 0 else math.nan
    return values, errors


def clock_utc(acrophase_minutes: float | None, start: datetime) -> str | None:
    """"HH:MM" in UTC of a clock time given in minutes after midnight in the zone of ``start``
    (its UTC offset at the start: the offset the local acrophase is counted in)."""
    if acrophase_minutes is None:
        return None
    offset = start.utcoffset()
    minutes = (acrophase_minutes - (offset.total_seconds() / 60.0 if offset else 0.0)) % 1440.0
    return f"{int(minutes // 60):02d}:{int(minutes % 60):02d}"


class StoredResult(NamedTuple):
    """A result as the store keeps it (what :func:`split_result` makes of a document): the
    summary, without the per-sample arrays and the sample times, and the arrays by name
    (float64, NaN for a missing value)."""

    summary: dict[str, Any]
    arrays: dict[str, Any]


def result_document(*, times: list[str], times_utc: list[str] | None = None, **parts: Any) -> dict[str, Any]:
    """What ``GET /v1/jobs/{id}/result`` shows (``ResultPublic`` without the ids).

    ``times`` are the RFC 3339 times of the samples in the series' zone ``parts["zone"]``
    (the offset in force at each), ``times_utc`` the same in UTC; ``parts`` are the keyword
    arguments of :func:`_document`, whose ``estimate`` is the whole :class:`aqf.Estimate`.
    """
    return _document(times=times, times_utc=times_utc, n_samples=len(times),
                     samples=per_sample_arrays(parts["estimate"], _nums), **parts)


#: The key of a stored summary that says how its per-sample arrays are recomputed: the fit's
#: theta as float64 values (the summary shows an estimated R as its std, which would not give
#: the same bits back). A summary without it was stored with its arrays.
PER_SAMPLE = "per_sample"


def stored_result_document(*, series: dict[str, Any], **parts: Any) -> StoredResult:
    """The result as the store keeps it: the summary of :func:`result_document` (what
    :func:`split_result` leaves of it, with the time axis) and no arrays, made from the
    estimate's summary (:func:`aqf.estimate_summary`); its per-sample arrays are recomputed
    when read, from the series and ``summary["per_sample"]["theta"]``
    (:func:`app.domain.jobs.stored_result`)."""
    summary = _document(times=None, times_utc=None, n_samples=len(series["values"]), samples=None, **parts)
    summary["time_axis"] = _time_axis(series)
    summary[PER_SAMPLE] = {"theta": [float(v) for v in parts["fit"].theta]}
    return StoredResult(summary, {})


def _float64(a: Any) -> Any:
    return np.asarray(a, dtype=float)


def per_sample_arrays(estimate: aqf.Estimate, array: Callable[[Any], Any] = _float64) -> dict[str, Any]:
    """The per-sample arrays of a result document by their stored names (``ARRAY_FIELDS``,
    and ``OPTIONAL_ARRAY_FIELDS`` when the estimate was smoothed), each made by ``array``."""
    arrays = {
        "daily_mean.track.values": array(estimate.daily_mean),
        "daily_mean.track.std": array(estimate.daily_mean_std),
        "circadian.curve": array(estimate.curve),
        "circadian.predicted_curve": array(estimate.predicted_curve),
        "circadian.component": array(estimate.circadian),
        "diagnostics.standardized_innovations": array(estimate.standardized_innovations),
    }
    if estimate.smoothed_daily_mean is not None:
        arrays.update({"daily_mean.smoothed_track.values": array(estimate.smoothed_daily_mean),
                       "daily_mean.smoothed_track.std": array(estimate.smoothed_daily_mean_std),
                       "circadian.smoothed_curve": array(estimate.smoothed_curve)})
    return arrays


def _document(*, fit: aqf.FitResult, estimate: aqf.Estimate | aqf.EstimateSummary, model: aqf.Drcm,
              model_arguments: dict[str, Any], fit_options: dict[str, Any], config: dict[str, Any],
              times: list[str] | None, times_utc: list[str] | None, n_samples: int, samples: dict[str, Any] | None,
              identification_samples: int, start: datetime, cosinor: dict[str, Any],
              zone: str | None = None, choice: aqf.Comparison | None = None,
              steps: aqf.StepScan | None = None) -> dict[str, Any]:
    """The result document with the per-sample arrays ``samples`` (:func:`per_sample_arrays`),
    or without them (``samples`` None: the summary as :func:`split_result` leaves it, of a
    smoothed estimate, whose ``estimate`` may then be an :class:`aqf.EstimateSummary`).

    ``start`` is the aware time of the first sample; ``model_arguments`` and ``fit_options``
    are what :class:`aqf.Drcm` and :func:`aqf.identify` were given (``theta0`` None: the
    model's default); ``cosinor`` is the cosinor fit of the series (``aqf.cosinor``, as
    JSON); ``choice`` is the comparison of ``"harmonics": "auto"``; ``steps`` the step scan of a
    multi-day constant-mean series, whose rows are then the ``days``. The acrophase is a clock
    time in the series' zone (``acrophase_clock``, counted in the offset of the start) and in
    UTC.
    """
    w = estimate.whiteness
    names = public_names(model)
    theta, std_errors = public_values(model, fit.theta, fit.std_errors)
    theta0, _ = public_values(model, fit_options["theta0"] if fit_options["theta0"] is not None
                              else model.default_theta0())
    acrophase = _num(estimate.acrophase_minutes)
    return {
        "unit": "Cel",
        "zone": zone,
        "theta": _pair(theta, names),
        "std_errors": _pair(std_errors, names),
        "method": str(fit.method),
        "optimizer": str(fit.optimizer),
        "objective": _num(fit.objective),
        "gradient_norm": _num(fit.gradient_norm),
        "iterations": int(fit.n_iterations),
        "evaluations": int(fit.n_evaluations),
        "converged": bool(fit.converged),
        "message": str(fit.message),
        "on_bound": _pair(fit.on_bound, names, bool),
        "scale_calibrated": bool(fit.scale_calibrated),
        "warnings": [warning.as_dict() for warning in fit.warnings],
        "identification_samples": int(identification_samples),
        "n_samples": int(n_samples),
        "model": {
            "name": "drcm4" if model.harmonics == 1 and not model.drift else "drcm",
            "harmonics": int(model.harmonics),
            "drift": bool(model.drift),
            "tau": model_arguments["tau"],
            "period": model_arguments["period"],
            "noise": "estimate" if model.noise_parameter is not None else "fixed",
            "R": None if model.noise_parameter is not None else model_arguments["R"],
            "prior": model_arguments["prior"],
            "theta0": _pair(theta0, names, float),
            "bounds": config.get("bounds"),
            "identification_window": config.get("identification_window"),
            "timezone": config.get("timezone"),
        },
        "daily_mean": {
            "value": _num(estimate.daily_mean_final),
            "std": _num(estimate.daily_mean_final_std),
            "track": {} if samples is None else _track(samples, "daily_mean.track", times),
            "smoothed_value": _num(estimate.smoothed_daily_mean_overall),
            "smoothed_std": _num(estimate.smoothed_daily_mean_overall_std),
            "smoothed_track": {"times": None} if samples is None else (
                _track(samples, "daily_mean.smoothed_track", times)
                if "daily_mean.smoothed_track.values" in samples else None),
        },
        "circadian": {
            **({} if samples is None else {"times": times, "curve": samples["circadian.curve"],
                                           "predicted_curve": samples["circadian.predicted_curve"],
                                           "component": samples["circadian.component"]}),
            "amplitude": _num(estimate.amplitude),
            "acrophase_clock": estimate.acrophase_clock,
            "acrophase_clock_utc": clock_utc(acrophase, start) if estimate.acrophase_clock else None,
            "acrophase_minutes": acrophase,
            **({} if samples is None else {"times_utc": times_utc if times_utc is not None else [],
                                           "smoothed_curve": samples.get("circadian.smoothed_curve")}),
        },
        "diagnostics": {
            "whiteness": {
                "statistic": _num(w.statistic),
                "p_value": _num(w.p_value),
                "lags": None if w.lags is None else int(w.lags),
                "mean": _num(w.mean),
                "variance": _num(w.variance),
            },
            **({} if samples is None else
               {"standardized_innovations": samples["diagnostics.standardized_innovations"]}),
        },
        "days": _days(estimate.days if steps is None else steps.days),
        "steps": _steps(model, steps),
        "model_choice": None if choice is None else [
            {"harmonics": int(c.model.harmonics), "drift": bool(c.model.drift), "loglike": _num(c.loglike),
             "bic": _num(c.bic), "whiteness_p": _num(c.whiteness_p)}
            for c in choice.candidates
        ],
        "cosinor": cosinor,
    }


def _track(samples: dict[str, Any], name: str, times: list[str] | None) -> dict[str, Any]:
    """A track of the document: its times, the values and their std (``name + ".values"``, ``".std"``)."""
    return {"times": times, "values": samples[name + ".values"], "std": samples[name + ".std"]}


def _days(rows: tuple[aqf.DayRow, ...] | None) -> list[dict[str, Any]] | None:
    """The per-day rows when the series spans more than one local day, else None."""
    if rows is None or len(rows) < 2:
        return None
    return [
        {
            "date": r.date.isoformat(), "daily_mean": _num(r.daily_mean), "daily_mean_std": _num(r.daily_mean_std),
            "change": _num(r.change), "change_std": _num(r.change_std), "amplitude": _num(r.amplitude),
            "acrophase_clock": r.acrophase_clock, "n_observed": int(r.n_observed), "n_samples": int(r.n_samples),
        }  # fmt: skip
        for r in rows
    ]


def _steps(model: aqf.Drcm, scan: aqf.StepScan | None) -> dict[str, Any] | None:
    """The step scan of the per-day rows: its threshold, the theta of its rows and the steps found."""
    if scan is None:
        return None
    theta, _ = public_values(model, scan.theta)
    return {
        "false_step_rate": float(scan.false_step_rate), "threshold": _num(scan.threshold),
        "candidates": len(scan.candidates), "theta": _pair(theta, public_names(model)),
        "found": [{"date": s.date.isoformat(), "size": _num(s.size), "std": _num(s.std), "ci_low": _num(s.interval[0]),
                   "ci_high": _num(s.interval[1]), "statistic": _num(s.statistic)} for s in scan.steps],
    }  # fmt: skip


def day_table(result: dict[str, Any], subject: str | None = None) -> str:
    """The ``days`` of a result document as a plain-text table ("" without day rows)."""
    rows = result.get("days")
    if not rows:
        return ""

    def f(v, fmt):  # "-" for a missing number, in the column's width
        return format(v, fmt) if v is not None else "-".rjust(int(fmt.lstrip("+").split(".")[0]))

    head = f"per-day answers{'' if subject is None else ' of ' + str(subject)} (Cel)"
    lines = [head, f"{'date':<10}  {'mean':>7}  {'std':>6}  {'change':>7}  {'std':>6}  {'amplitude':>9}  "
                   f"{'acrophase':>9}  {'observed':>8}"]  # fmt: skip
    for r in rows:
        lines.append(
            f"{r['date']:<10}  {f(r['daily_mean'], '7.3f')}  {f(r['daily_mean_std'], '6.3f')}  "
            f"{f(r['change'], '+7.3f')}  {f(r['change_std'], '6.3f')}  {f(r['amplitude'], '9.3f')}  "
            f"{r['acrophase_clock'] or '-':>9}  {r['n_observed']:>4}/{r['n_samples']:<3}"
        )
    return "\n".join(lines + _step_lines(result.get("steps"))) + "\n"


def _step_lines(scan: dict[str, Any] | None) -> list[str]:
    """The steps of a result's step scan under its day table (none: no scan ran)."""
    if not scan:
        return []
    if not scan["candidates"]:
        return ["steps of the daily mean: no local midnight has measured samples on both sides"]
    head = (f"steps of the daily mean at {scan['candidates']} local midnight(s), threshold {scan['threshold']:.2f} "
            f"({100 * scan['false_step_rate']:g} % false steps per series):")  # fmt: skip
    found = [f"  from {s['date']}: {s['size']:+.3f} +- {s['std']:.3f} (95 % interval {s['ci_low']:+.3f} to "
             f"{s['ci_high']:+.3f}, statistic {s['statistic']:.2f})" for s in scan["found"]]  # fmt: skip
    return [head] + (found or ["  none"])


# The per-sample arrays of a result document, stored apart from its summary (see
# ``split_result``): (section path, key). The sample times are not stored at all; they are
# regenerated from the series' start and interval, the same expression that made them.
ARRAY_FIELDS = (
    (("daily_mean", "track"), "values"),
    (("daily_mean", "track"), "std"),
    (("circadian",), "curve"),
    (("circadian",), "predicted_curve"),
    (("circadian",), "component"),
    (("diagnostics",), "standardized_innovations"),
)
TIME_FIELDS = (("daily_mean", "track"), ("circadian",))
# present when the smoother ran (None otherwise: then they stay in the summary as they are)
OPTIONAL_ARRAY_FIELDS = (
    (("daily_mean", "smoothed_track"), "values"),
    (("daily_mean", "smoothed_track"), "std"),
    (("circadian",), "smoothed_curve"),
)
OPTIONAL_TIME_FIELDS = (("daily_mean", "smoothed_track"),)


def _section(doc: dict[str, Any], path: tuple[str, ...]) -> dict[str, Any]:
    for key in path:
        doc = doc[key]
    return doc


def _optional_section(doc: dict[str, Any], path: tuple[str, ...]) -> dict[str, Any] | None:
    try:
        section = _section(doc, path)
    except (KeyError, TypeError):
        return None
    return section if isinstance(section, dict) else None


def _copy_sections(doc: dict[str, Any], paths: set[tuple[str, ...]]) -> dict[str, Any]:
    """``doc`` with the dicts along ``paths`` copied (one level each), the rest shared.

    What :func:`split_result` pops from is a copy, so the document it was given stays whole,
    without a deep copy of every array.
    """
    out = dict(doc)
    for path in paths:
        parent = out
        for key in path:
            child = parent.get(key) if isinstance(parent, dict) else None
            if not isinstance(child, dict):
                break
            parent[key] = child = dict(child)
            parent = child
    return out


def split_result(result: dict[str, Any] | StoredResult,
                 series: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """A result document -> (summary without per-sample arrays, the arrays by name).

    The summary keeps everything a query needs (theta, SEs, daily mean, rhythm, warnings,
    diagnostics) and the time axis (``start``, ``interval_minutes``, ``zone``) the sample
    times are made from. A document of another shape is kept whole; a :class:`StoredResult`
    is split already.
    """
    if isinstance(result, StoredResult):
        return result
    summary = _copy_sections(result, {path for path, _ in ARRAY_FIELDS + OPTIONAL_ARRAY_FIELDS} | set(TIME_FIELDS))
    arrays = {}
    try:
        for path, key in ARRAY_FIELDS:
            arrays[".".join((*path, key))] = _section(summary, path).pop(key)
        for path in TIME_FIELDS:
            _section(summary, path).pop("times")
        summary["circadian"].pop("times_utc")
    except (KeyError, TypeError, AttributeError):
        return result, {}
    for path, key in OPTIONAL_ARRAY_FIELDS:
        section = _optional_section(summary, path)
        if section is not None and section.get(key) is not None:
            arrays[".".join((*path, key))] = section.pop(key)
    for path in OPTIONAL_TIME_FIELDS:
        section = _optional_section(summary, path)
        if section is not None:
            section["times"] = None  # regenerated on reading
    summary["time_axis"] = _time_axis(series)
    return summary, arrays


def _time_axis(series: dict[str, Any]) -> dict[str, Any]:
    """What the sample times of a stored result are made from (:func:`join_result`)."""
    return {"start": series["start"], "interval_minutes": float(series["interval_minutes"]), "zone": series.get("zone")}


def join_result(summary: dict[str, Any], arrays: dict[str, Any] | None) -> dict[str, Any]:
    """The full result document again: the inverse of :func:`split_result`."""
    if "time_axis" not in summary or arrays is None:
        return summary
    doc = copy.deepcopy(summary)
    axis = doc.pop("time_axis")
    doc.pop(PER_SAMPLE, None)
    for path, key in ARRAY_FIELDS + OPTIONAL_ARRAY_FIELDS:
        name = ".".join((*path, key))
        if name in arrays:
            _section(doc, path)[key] = _nums(arrays[name])
    _, times, times_utc = series_times({**axis, "values": [None] * int(doc["n_samples"])})
    for path in TIME_FIELDS:
        _section(doc, path)["times"] = times
    for path in OPTIONAL_TIME_FIELDS:
        section = _optional_section(doc, path)
        if section is not None and "times" in section:
            section["times"] = times
    doc["circadian"]["times_utc"] = times_utc
    return doc


#: The problem type of each library error a job can fail with (subclasses before their bases).
_FAILURE_TYPES: tuple[tuple[type[aqf.AqfError], str], ...] = (
    (aqf.SeriesTooShortError, TYPE_BASE + "series-too-short"),
    (aqf.ParameterDomainError, TYPE_BASE + "parameter-domain"),
    (aqf.UnobservableError, UNOBSERVABLE_TYPE),
    (aqf.NotPositiveDefiniteError, TYPE_BASE + "not-positive-definite"),
    (aqf.InputError, TYPE_BASE + "input-error"),
)


def failure_document(exc: BaseException) -> dict[str, Any]:
    """The problem document stored on a failed job: 422 for a library error, 500 for anything else."""
    name = type(exc).__name__
    if isinstance(exc, aqf.AqfError):
        type_ = next((t for cls, t in _FAILURE_TYPES if isinstance(exc, cls)), TYPE_BASE + "computation-failed")
        return problem_document(422, str(exc) or name, type_=type_, title=f"Computation failed ({name})",
                                errors=[field_error(exc.field or "job", str(exc) or name)])
    return problem_document(500, f"{name}: {exc}"[:2000], type_=TYPE_BASE + "computation-failed",
                            title="Computation failed", errors=[field_error("job", name)])
