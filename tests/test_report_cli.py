"""``aqf submit`` against a real server in a subprocess, without and with a terminal (a pty)."""

from __future__ import annotations

import csv
import json
import os
import pty
import re
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest

from app_helpers import REPO, LiveServer, csv_text, simulated


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    folder = tmp_path_factory.mktemp("submit-server")
    # the loopback default without keys (AQF_TOKEN is how `aqf submit` sends one)
    live = LiveServer(f"sqlite:///{folder / 'db.sqlite3'}", folder / "server.log", workers=2,
                      AQF_AUTH="disabled").start()
    yield live
    live.stop()


@pytest.fixture(scope="module")
def cohort(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cohort") / "cohort.csv"
    path.write_text(csv_text({"S/../01": simulated(1, n=288), "S02": simulated(2, n=288), "S03": simulated(3, n=288)},
                             unit_column="Cel"))
    return path


def _command(server, cohort: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "app.cli", "submit", str(cohort), "--server", server.url, "--out", str(out)]


def _check_outputs(out: Path) -> None:
    names = sorted(p.name for p in out.iterdir())
    assert names == ["S02.json", "S02.svg", "S03.json", "S03.svg", "S_.._01.json", "S_.._01.svg", "summary.csv"]
    rows = list(csv.DictReader((out / "summary.csv").open()))
    assert [r["subject_id"] for r in rows] == ["S/../01", "S02", "S03"]
    assert all(r["status"] == "succeeded" for r in rows)
    result = json.loads((out / "S02.json").read_text())
    assert float(rows[1]["lambda"]) == result["theta"]["lambda"] and "cosinor" in result
    assert (out / "S03.svg").read_bytes().lstrip().startswith(b"<?xml")


def test_submit_without_a_terminal_prints_plain_lines(server, cohort, tmp_path):
    out = tmp_path / "answers"
    proc = subprocess.run(_command(server, cohort, out), cwd=REPO, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "NO_COLOR": "1"})
    assert proc.returncode == 0, proc.stderr
    assert "3 job(s) submitted" in proc.stdout and "3 succeeded" in proc.stdout
    lines = proc.stderr.splitlines()
    assert lines and all(line.startswith("batch ") and "finished" in line for line in lines), proc.stderr
    assert lines[-1].split(": ", 1)[1].startswith("3/3 finished")
    assert "\x1b[" not in proc.stderr  # no escape sequences off a terminal
    _check_outputs(out)


def _run_in_pty(command: list[str], env: dict, timeout: float = 300.0) -> tuple[int, str]:
    master, slave = pty.openpty()
    proc = subprocess.Popen(command, cwd=REPO, stdin=slave, stdout=slave, stderr=slave, env=env, close_fds=True)
    os.close(slave)
    chunks, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 0.5)
        if ready:
            try:
                data = os.read(master, 65536)
            except OSError:  # the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
        elif proc.poll() is not None:
            break
    os.close(master)
    return proc.wait(30), b"".join(chunks).decode("utf-8", "replace")


def test_submit_on_a_terminal_draws_a_progress_bar(server, cohort, tmp_path):
    out = tmp_path / "tty-answers"
    env = {k: v for k, v in os.environ.items() if k != "NO_COLOR"}
    status, screen = _run_in_pty(_command(server, cohort, out), {**env, "TERM": "xterm-256color", "COLUMNS": "100"})
    assert status == 0, screen
    assert "━" in screen and "3/3" in screen  # rich's bar and its M/N column
    assert "\x1b[" in screen  # a live display on a terminal
    assert "finished (" not in screen  # not the plain lines
    _check_outputs(out)


def test_submit_reports_a_refused_upload(server, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("subject_id,time,temperature\nS1,not-a-time,36.5\n")
    proc = subprocess.run([sys.executable, "-m", "app.cli", "submit", str(bad), "--server", server.url, "--unit", "Cel"],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "aqf submit: POST /v1/series" in proc.stderr and "422" in proc.stderr


def test_no_color_on_a_terminal_keeps_the_bar_without_colours(server, cohort, tmp_path):
    status, screen = _run_in_pty(_command(server, cohort, tmp_path / "nc"),
                                 {**os.environ, "NO_COLOR": "1", "TERM": "xterm-256color", "COLUMNS": "100"})
    assert status == 0, screen
    assert "━" in screen
    colours = re.findall(r"\x1b\[[0-9;]*(?:3[0-9]|4[0-9]|9[0-7])(?:;[0-9;]*)?m", screen)
    assert not colours, colours[:5]


def test_reports_of_the_live_server_in_chromium(server, cohort, tmp_path):
    """The batch and job report pages as the server sends them, screenshotted in headless Chromium."""
    import httpx
    import numpy as np

    from test_report_chromium import _mask, screenshot
    from aqf.plot import STYLE

    proc = subprocess.run(_command(server, cohort, tmp_path / "live"), cwd=REPO, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    batch_id = proc.stdout.split()[1].rstrip(":")
    job_id = httpx.get(f"{server.url}/v1/jobs", params={"batch": batch_id}).json()["items"][0]["id"]
    page = screenshot(f"{server.url}/v1/batches/{batch_id}/report", 1100, 1200)
    assert _mask(page, STYLE.histogram).sum() > 2000 and _mask(page, STYLE.curve).sum() > 500
    page = screenshot(f"{server.url}/v1/jobs/{job_id}/report", 1100, 1200)
    curve_rows = np.flatnonzero(_mask(page, STYLE.curve).sum(axis=1))
    assert curve_rows.size > 100 and curve_rows.max() < 700


def test_fit_on_a_cohort_writes_the_same_files_locally(cohort, tmp_path):
    out = tmp_path / "local"
    proc = subprocess.run([sys.executable, "-m", "app.cli", "fit", str(cohort), "--out", str(out)], cwd=REPO,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "3 succeeded" in proc.stdout
    lines = proc.stderr.splitlines()
    assert lines[-1] == "aqf fit: 3/3 finished (3 succeeded)", proc.stderr
    names = sorted(p.name for p in out.iterdir())
    assert names == ["S02.json", "S02.svg", "S03.json", "S03.svg", "S_.._01.json", "S_.._01.svg", "summary.csv"]
    rows = list(csv.DictReader((out / "summary.csv").open()))
    assert [r["subject_id"] for r in rows] == ["S/../01", "S02", "S03"]
    assert float(rows[2]["lambda"]) == json.loads((out / "S03.json").read_text())["theta"]["lambda"]
