"""The per-subject summary rows and their CSV form."""

from __future__ import annotations

import csv
import io

from app.render.table import SUMMARY_COLUMNS, csv_lines, summary_row

RESULT = {
    "theta": {"lambda": 0.012345678901234567, "sigma": 0.3, "noise_std": 0.02},
    "std_errors": {"lambda": 0.0021, "sigma": None, "noise_std": 0.001},
    "daily_mean": {"value": 36.61, "std": 0.04},
    "circadian": {"amplitude": 0.51, "acrophase_clock": "16:05"},
    "cosinor": {"mesor": 36.6, "amplitude": 0.49, "acrophase_clock": "16:10"},
    "diagnostics": {"whiteness": {"p_value": 0.4}},
    "converged": True,
    "warnings": [{"code": "sigma-on-bound", "message": "..."}, {"code": "not-white", "message": "..."}],
}


def test_row_of_a_succeeded_and_of_a_failed_job():
    row = summary_row({"id": "job_1", "status": "succeeded"}, RESULT, "p-1")
    assert list(row) == list(SUMMARY_COLUMNS)
    assert row["lambda"] == RESULT["theta"]["lambda"] and row["sigma_se"] is None
    assert row["acrophase_clock"] == "16:05" and row["warnings"] == "sigma-on-bound;not-white"
    assert row["noise_std"] == 0.02 and row["noise_std_se"] == 0.001
    fixed = summary_row({"id": "job_3", "status": "succeeded"}, {**RESULT, "theta": {"lambda": 0.01, "sigma": 0.3}})
    assert fixed["noise_std"] is None  # a fixed noise is the config's, not a result
    failed = summary_row({"id": "job_2", "status": "failed", "error": {"title": "Computation failed",
                                                                       "detail": "series too short"}}, None, "p-2")
    assert failed["error"] == "series too short" and failed["lambda"] is None


def test_csv_round_trips_numbers_and_neutralises_formulas():
    rows = [summary_row({"id": "job_1", "status": "succeeded"}, RESULT, "=HYPERLINK(\"x\")"),
            summary_row({"id": "job_2", "status": "failed", "error": "-bad, \"quoted\"\nline"}, None, "p,2")]
    text = "".join(csv_lines(rows))
    assert text.count("\r\n") >= 3
    parsed = list(csv.DictReader(io.StringIO(text)))
    assert float(parsed[0]["lambda"]) == RESULT["theta"]["lambda"]  # repr round-trips
    assert parsed[0]["subject_id"] == "'=HYPERLINK(\"x\")" and parsed[0]["converged"] == "true"
    assert parsed[1]["subject_id"] == "p,2" and parsed[1]["error"] == "'-bad, \"quoted\"\nline"
    assert parsed[1]["lambda"] == ""
