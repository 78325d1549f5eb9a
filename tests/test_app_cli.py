"""``aqf fit`` runs the same job function as the workers, without a server; ``aqf serve --help``."""

from __future__ import annotations

import json
import subprocess
import sys

import device_files
import pytest
from app_helpers import REPO, csv_text, simulated

from app.domain.configs import parse_config_json
from app.domain.ingest import CSV_FORMAT, Upload, UploadOptions, read_series
from app.domain.jobs import run_job


def test_fit_prints_the_job_result(tmp_path):
    values = simulated(seed=21)
    csv_path = tmp_path / "s.csv"
    csv_path.write_text(csv_text({"A": values}, unit_column="Cel"))
    cfg_path = tmp_path / "c.json"
    cfg_path.write_text(json.dumps({"identification_window": "first 12 h"}))
    p = subprocess.run([sys.executable, "-m", "app.cli", "fit", str(csv_path), "--config", str(cfg_path)],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    upload = Upload(CSV_FORMAT.media_types[0], csv_path.read_bytes(), UploadOptions())
    series = read_series(upload, tolerance=0.1).payloads[0]
    want = run_job(series, parse_config_json({"identification_window": "first 12 h"}))
    assert out["subject_id"] == "A" and out["identification_samples"] == 144
    assert out["theta"] == want["theta"] and out["daily_mean"] == want["daily_mean"]


def test_fit_prints_the_warnings_to_stderr(tmp_path):
    """12 h of data: the fit succeeds, the result lists the warning, stderr says it to a person."""
    csv_path = tmp_path / "short.csv"
    csv_path.write_text(csv_text({"A": simulated(seed=5, n=144)}, unit_column="Cel"))
    p = subprocess.run([sys.executable, "-m", "app.cli", "fit", str(csv_path)], cwd=REPO, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    codes = [w["code"] for w in json.loads(p.stdout)["warnings"]]
    assert "shorter_than_one_period" in codes
    assert "aqf fit: warning (subject 'A'): shorter_than_one_period: " in p.stderr


def test_fit_reports_bad_input_as_a_problem(tmp_path):
    csv_path = tmp_path / "s.csv"
    csv_path.write_text("time,temperature\n2024-03-01T00:00:00Z,36.5\n")
    p = subprocess.run([sys.executable, "-m", "app.cli", "fit", str(csv_path)], cwd=REPO, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 2
    assert json.loads(p.stderr)["errors"][0]["field"] == "unit"


def test_serve_help():
    p = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--help"], cwd=REPO, capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 0 and "--port" in p.stdout and "--host" in p.stdout


# ----------------------------------------------------------------------------- device files, cohorts
def _fit(tmp_path, name: str, content, *flags: str) -> subprocess.CompletedProcess:
    path = tmp_path / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8")
    return subprocess.run([sys.executable, "-m", "app.cli", "fit", str(path), "--compact", *flags], cwd=REPO,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("name,make,flags,subjects", [
    ("berlin.csv", device_files.berlin_local_day,
     ("--time-column", "timestamp", "--value-column", "temp_c", "--unit", "Cel", "--time-format", "local",
      "--timezone", "Europe/Berlin"), [None]),
    ("epoch.csv", lambda: device_files.epoch_ms_cohort({"p-001": 62, "p-002": 68}),
     ("--time_column", "ts", "--value_column", "temp_f", "--subject_column", "patient", "--unit", "degF",
      "--time_format", "epoch_ms"), ["p-001", "p-002"]),
    ("semicolon.csv", device_files.semicolon_comma_day,
     ("--time-column", "Zeit", "--value-column", "Temperatur", "--unit", "°C"), [None]),
    ("utf16.csv", device_files.utf16_tab_cohort, ("--unit", "Cel"), ["K1", "K2"]),
    ("bundle.json", lambda: device_files.fhir_json(device_files.fhir_two_patients()), (),
     ["Patient/alpha", "Patient/beta"]),
])
def test_fit_reads_the_device_files(tmp_path, name, make, flags, subjects):
    p = _fit(tmp_path, name, make(), *flags)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    results = out if isinstance(out, list) else [out]
    assert [r["subject_id"] for r in results] == subjects
    assert all(r["converged"] is not None and r["n_samples"] >= 288 for r in results)
    if name == "berlin.csv":
        assert results[0]["zone"] == "Europe/Berlin" and results[0]["circadian"]["times"][0].endswith("+02:00")


def test_fit_over_a_cohort_fits_the_good_and_names_the_bad(tmp_path):
    subjects = {f"P{i:02d}": simulated(seed=80 + i) for i in range(20)}
    subjects["P13"] = subjects["P13"][:2]
    p = _fit(tmp_path, "cohort.csv", csv_text(subjects), "--unit", "Cel")
    assert p.returncode == 3, p.stderr
    out = json.loads(p.stdout)
    assert len(out) == 19 and "P13" not in [r["subject_id"] for r in out]
    (line,) = p.stderr.strip().splitlines()
    assert line.startswith("aqf fit: subject 'P13' not fitted: ") and "2 observed" in line


def test_fit_with_no_readable_subject_exits_2(tmp_path):
    p = _fit(tmp_path, "bad.csv", csv_text({"A": [36.5, 36.6], "B": [36.5, 36.6, 36.7]}), "--unit", "Cel")
    assert p.returncode == 2
    doc = json.loads(p.stderr)
    assert [e["reason"].split(":")[0] for e in doc["errors"]] == ["subject 'A'", "subject 'B'"]


def test_fit_on_the_short_utf16_fixture_is_a_clean_problem(tmp_path):
    p = _fit(tmp_path, "short.csv", (device_files.DATA / "csv_utf16_tab.csv").read_bytes(), "--unit", "Cel")
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert json.loads(p.stderr)["status"] == 422


def test_fit_refuses_a_latin1_file_naming_the_encoding(tmp_path):
    p = _fit(tmp_path, "latin1.csv", "time,temperature\n2024-03-01T00:00:00Z,36.5 °C\n".encode("latin-1"),
             "--unit", "Cel")
    assert p.returncode == 2 and "not UTF-8" in json.loads(p.stderr)["detail"]


def test_fit_prints_the_day_rows_as_a_table(tmp_path):
    """Two days of samples: the JSON on stdout, a table of the two local days on stderr."""
    values = simulated(seed=22, n=576)
    csv_path = tmp_path / "s.csv"
    csv_path.write_text(csv_text({"A": values}, unit_column="Cel"))
    p = subprocess.run([sys.executable, "-m", "app.cli", "fit", str(csv_path)],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    lines = [x for x in p.stderr.strip().splitlines() if not x.startswith("aqf fit: warning")]
    assert lines[0] == "per-day answers of A (Cel)" and lines[1].split()[:3] == ["date", "mean", "std"]
    rows, steps = lines[2:4], lines[4:]
    assert len(out["days"]) == 2
    for line, day in zip(rows, out["days"]):
        cells = line.split()
        assert cells[0] == day["date"] and float(cells[1]) == round(day["daily_mean"], 3)
        assert cells[-1] == f"{day['n_observed']}/{day['n_samples']}"
    assert steps[0].startswith("steps of the daily mean at 1 local midnight(s), threshold ")
    assert len(steps) == 1 + max(len(out["steps"]["found"]), 1)
