"""The cohort report: a table of every subject of a batch with a small plot, and distributions."""

from __future__ import annotations

from typing import Any, Iterable, Mapping

import aqf.plot

from .common import FOOTER, fmt, png_base64, render, warning_messages

THUMBNAIL_WIDTH, THUMBNAIL_HEIGHT, THUMBNAIL_SCALE = 240, 120, 2.0  # 2x pixels: sharp on HiDPI and in print
DISTRIBUTION_WIDTH, DISTRIBUTION_HEIGHT = 1000, 280
MAX_PLOTS = 100


def _pm(value: Any, std: Any, digits: int, fixed: bool = False) -> dict:
    """{"value", "pm"}: the estimate and "± SE" (empty when there is none) for two lines of a cell."""
    v, s = fmt(value, digits, fixed=fixed), fmt(std, digits, fixed=fixed)
    return {"value": v, "pm": "" if v == "–" or s == "–" else f"± {s}"}


def _row(subject: Mapping[str, Any], with_plot: bool) -> dict:
    result, series = subject.get("result"), subject.get("series") or {}
    row = {"job_id": subject.get("job_id", ""), "subject": series.get("subject_id") or subject.get("subject_id") or "–",
           "status": subject.get("status", ""), "lambda": _pm(None, None, 3), "sigma": _pm(None, None, 3),
           "noise_std": _pm(None, None, 3), "daily_mean": _pm(None, None, 2), "amplitude": "–",
           "acrophase": "–", "warnings": [], "error": subject.get("error"), "thumbnail_png": None}
    if not result:
        return row
    theta, se = result.get("theta") or {}, result.get("std_errors") or {}
    mean, circ = result.get("daily_mean") or {}, result.get("circadian") or {}
    row.update({
        "lambda": _pm(theta.get("lambda"), se.get("lambda"), 3),
        "sigma": _pm(theta.get("sigma"), se.get("sigma"), 3),
        "noise_std": _pm(theta.get("noise_std"), se.get("noise_std"), 3),
        "daily_mean": _pm(mean.get("value"), mean.get("std"), 2, fixed=True),
        "amplitude": fmt(circ.get("amplitude"), 2, fixed=True),
        "acrophase": circ.get("acrophase_clock") or "–",
        "warnings": warning_messages(result),
    })
    if with_plot and series.get("values"):
        data = aqf.plot.plot_data_from_result(result, series)
        row["thumbnail_png"] = png_base64(aqf.plot.render_png(data, THUMBNAIL_WIDTH, THUMBNAIL_HEIGHT,
                                                                       scale=THUMBNAIL_SCALE))
    return row


def cohort_report_html(batch: Mapping[str, Any], subjects: Iterable[Mapping[str, Any]], *,
                       max_plots: int = MAX_PLOTS) -> str:
    """The cohort report page (inline CSS, plots as data: PNG images, no script).

    Parameters
    ----------
    batch : {"id", "created_at", "counts"} of the batch.
    subjects : one mapping per job: {"job_id", "status", "result" (or None), "series"
        (the normalized series, for the plot), "error" (the failure reason, or None)}.
    max_plots : small plots for the first ``max_plots`` subjects with a result.
    """
    rows, columns, plotted = [], {"λ (1/min)": [], "σ (°C)": [], "daily mean (°C)": []}, 0
    for subject in subjects:
        with_plot = bool(subject.get("result")) and plotted < max_plots
        rows.append(_row(subject, with_plot))
        plotted += with_plot
        result = subject.get("result")
        if result:
            columns["λ (1/min)"].append((result.get("theta") or {}).get("lambda"))
            columns["σ (°C)"].append((result.get("theta") or {}).get("sigma"))
            columns["daily mean (°C)"].append((result.get("daily_mean") or {}).get("value"))
    with_result = len(columns["σ (°C)"])
    counts = batch.get("counts") or {}
    view = {
        "batch_id": batch.get("id", ""),
        "created_at": str(batch["created_at"]) if batch.get("created_at") else None,
        "counts_text": ", ".join(f"{n} {status}" for status, n in sorted(counts.items()) if n) or f"{len(rows)} jobs",
        "rows": rows,
        "max_plots": max_plots,
        "plots_omitted": with_result > max_plots,
        "distribution_png": png_base64(aqf.plot.render_distributions_png(
            columns, width=DISTRIBUTION_WIDTH, height=DISTRIBUTION_HEIGHT)) if with_result else None,
        "footer": FOOTER,
    }
    return render("cohort_report.html.j2", view=view)
