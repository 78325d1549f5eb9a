"""One summary row per subject, for the batch results (JSON pages, CSV) and the CLI's summary.csv.

The row is flat and plain: numbers as floats (None when absent), the acrophase as the local
clock text of the result, warnings as their codes, the failure reason of a failed job.
"""

from __future__ import annotations

import csv
import io
from typing import Any, Iterable, Iterator, Mapping

__all__ = ["SUMMARY_COLUMNS", "csv_header", "csv_line", "csv_lines", "summary_row"]

SUMMARY_COLUMNS = (
    "job_id", "subject_id", "status",
    "lambda", "lambda_se", "sigma", "sigma_se", "noise_std", "noise_std_se",
    "daily_mean", "daily_mean_std", "amplitude", "acrophase_clock",
    "cosinor_mesor", "cosinor_amplitude", "cosinor_acrophase_clock",
    "whiteness_p", "converged", "warnings", "error",
)
#: Columns holding user or free text: a leading = + - @ would make a spreadsheet run a formula.
_TEXT_COLUMNS = ("subject_id", "warnings", "error")
_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def _warning_codes(result: Mapping[str, Any]) -> list[str]:
    return [str(w.get("code") or w.get("message")) if isinstance(w, Mapping) else str(w)
            for w in result.get("warnings") or []]


def _error_reason(error: Mapping[str, Any] | str | None) -> str | None:
    if error is None or isinstance(error, str):
        return error
    return error.get("detail") or error.get("title")


def summary_row(job: Mapping[str, Any], result: Mapping[str, Any] | None,
                subject_id: str | None = None) -> dict[str, Any]:
    """The summary of one job: ``job`` {"id", "status", "error"}, its result document or None."""
    row: dict[str, Any] = dict.fromkeys(SUMMARY_COLUMNS)
    row.update(job_id=job.get("id"), subject_id=subject_id, status=job.get("status"),
               error=_error_reason(job.get("error")))
    if not result:
        return row
    theta, se = result.get("theta") or {}, result.get("std_errors") or {}
    mean, circ = result.get("daily_mean") or {}, result.get("circadian") or {}
    cos = result.get("cosinor") or {}
    white = (result.get("diagnostics") or {}).get("whiteness") or {}
    row.update({
        "lambda": theta.get("lambda"), "lambda_se": se.get("lambda"),
        "sigma": theta.get("sigma"), "sigma_se": se.get("sigma"),
        "noise_std": theta.get("noise_std"), "noise_std_se": se.get("noise_std"),
        "daily_mean": mean.get("value"), "daily_mean_std": mean.get("std"),
        "amplitude": circ.get("amplitude"), "acrophase_clock": circ.get("acrophase_clock"),
        "cosinor_mesor": cos.get("mesor"), "cosinor_amplitude": cos.get("amplitude"),
        "cosinor_acrophase_clock": cos.get("acrophase_clock"),
        "whiteness_p": white.get("p_value"), "converged": result.get("converged"),
        "warnings": ";".join(_warning_codes(result)) or None,
    })
    return row


def _cell(column: str, value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)  # round-trips exactly
    text = str(value)
    if column in _TEXT_COLUMNS and text.startswith(_FORMULA_START):
        return "'" + text
    return text


def _line(cells: Iterable[str]) -> str:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\r\n").writerow(list(cells))
    return buffer.getvalue()


def csv_header() -> str:
    return _line(SUMMARY_COLUMNS)


def csv_line(row: Mapping[str, Any]) -> str:
    """One RFC 4180 line (CRLF) of a summary row."""
    return _line(_cell(c, row.get(c)) for c in SUMMARY_COLUMNS)


def csv_lines(rows: Iterable[Mapping[str, Any]]) -> Iterator[str]:
    """The header, then a line per row, lazily (for a streamed response or a file)."""
    yield csv_header()
    for row in rows:
        yield csv_line(row)
