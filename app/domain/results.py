"""The result document of a job, and the problem document of a failed one.

Both are plain JSON-ready data (no NaN: a missing number is ``None``) and carry no
measurement values in their messages.
"""

from __future__ import annotations

import math
from datetime import datetime
from typing import Any

import aqf

from ..problems import TYPE_BASE, UNOBSERVABLE_TYPE, field_error, problem_document


def _num(x: Any) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _nums(a: Any) -> list[float | None]:
    return [_num(v) for v in a]


def _pair(values: Any, names: tuple[str, ...], convert=_num) -> dict[str, Any]:
    return {name: convert(v) for name, v in zip(names, values)}


def clock_utc(acrophase_minutes: float | None, start: datetime) -> str | None:
    """"HH:MM" in UTC of a clock time given in minutes after midnight in the zone of ``start``
    (its UTC offset at the start: the offset the local acrophase is counted in)."""
    if acrophase_minutes is None:
        return None
    offset = start.utcoffset()
    minutes = (acrophase_minutes - (offset.total_seconds() / 60.0 if offset else 0.0)) % 1440.0
    return f"{int(minutes // 60):02d}:{int(minutes % 60):02d}"


def result_document(*, fit: aqf.FitResult, estimate: aqf.Estimate, model: aqf.Drcm, model_arguments: dict[str, Any],
                    fit_options: dict[str, Any], config: dict[str, Any], times: list[str],
                    identification_samples: int, start: datetime, zone: str | None = None,
                    times_utc: list[str] | None = None, choice: aqf.Comparison | None = None) -> dict[str, Any]:
    """What ``GET /v1/jobs/{id}/result`` shows (``ResultPublic`` without the ids).

    ``times`` are the RFC 3339 times of the samples in the series' zone ``zone`` (the offset in
    force at each), ``times_utc`` the same in UTC, ``start`` the aware time of the first;
    ``model_arguments`` and ``fit_options`` are what :class:`aqf.Drcm` and
    :func:`aqf.identify` were given (``theta0`` None: the model's default); ``choice`` is the
    comparison of ``"harmonics": "auto"``. The acrophase is a clock time in the series' zone
    (``acrophase_clock``, counted in the offset of the start) and in UTC.
    """
    w = estimate.whiteness
    names = model.param_names
    theta0 = fit_options["theta0"] if fit_options["theta0"] is not None else model.default_theta0()
    acrophase = _num(estimate.acrophase_minutes)
    return {
        "unit": "Cel",
        "zone": zone,
        "theta": _pair(fit.theta, names),
        "std_errors": _pair(fit.std_errors, names),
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
        "identification_samples": int(identification_samples),
        "n_samples": len(times),
        "model": {
            "name": "drcm4" if model.harmonics == 1 and not model.drift else "drcm",
            "harmonics": int(model.harmonics),
            "drift": bool(model.drift),
            "tau": model_arguments["tau"],
            "period": model_arguments["period"],
            "R": model_arguments["R"],
            "prior": model_arguments["prior"],
            "theta0": _pair(theta0, names, float),
            "bounds": config.get("bounds"),
            "identification_window": config.get("identification_window"),
            "timezone": config.get("timezone"),
        },
        "daily_mean": {
            "value": _num(estimate.daily_mean_final),
            "std": _num(estimate.daily_mean_final_std),
            "track": {"times": times, "values": _nums(estimate.daily_mean), "std": _nums(estimate.daily_mean_std)},
            "smoothed_value": _num(estimate.smoothed_daily_mean_overall),
            "smoothed_std": _num(estimate.smoothed_daily_mean_overall_std),
            "smoothed_track": None if estimate.smoothed_daily_mean is None else {
                "times": times, "values": _nums(estimate.smoothed_daily_mean),
                "std": _nums(estimate.smoothed_daily_mean_std)},
        },
        "circadian": {
            "times": times,
            "curve": _nums(estimate.curve),
            "predicted_curve": _nums(estimate.predicted_curve),
            "component": _nums(estimate.circadian),
            "amplitude": _num(estimate.amplitude),
            "acrophase_clock": estimate.acrophase_clock,
            "acrophase_clock_utc": clock_utc(acrophase, start) if estimate.acrophase_clock else None,
            "acrophase_minutes": acrophase,
            "times_utc": times_utc if times_utc is not None else [],
            "smoothed_curve": _opt_nums(estimate.smoothed_curve),
        },
        "diagnostics": {
            "whiteness": {
                "statistic": _num(w.statistic),
                "p_value": _num(w.p_value),
                "lags": None if w.lags is None else int(w.lags),
                "mean": _num(w.mean),
                "variance": _num(w.variance),
            },
            "standardized_innovations": _nums(estimate.standardized_innovations),
        },
        "days": _days(estimate.days),
        "model_choice": None if choice is None else [
            {"harmonics": int(c.model.harmonics), "drift": bool(c.model.drift), "loglike": _num(c.loglike),
             "bic": _num(c.bic), "whiteness_p": _num(c.whiteness_p)}
            for c in choice.candidates
        ],
    }


def _opt_nums(a: Any) -> list[float | None] | None:
    return None if a is None else _nums(a)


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
    return "\n".join(lines) + "\n"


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
