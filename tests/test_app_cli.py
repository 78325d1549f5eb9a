"""``aqf fit`` runs the same job function as the workers, without a server; ``aqf serve --help``."""

from __future__ import annotations

import json
import subprocess
import sys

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
