"""The HTML reports as a browser shows them: headless Chromium screenshots, checked by pixels.

Needs Debian's ``chromium`` at /usr/bin/chromium (``.ci/run`` installs it); without it the
tests skip with the reason, except under CI=true where a missing browser is a failure.
Nothing is installed at run time.
"""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from matplotlib import colors as mcolors
from matplotlib import image as mimage

from aqf.plot import STYLE
from app.render import cohort_report_html, job_report_html

from test_report_html import make_result, make_series

CHROMIUM = Path("/usr/bin/chromium")
WIDTH = 1100

#: RGB distance (0..1) within which a screenshot pixel has a style colour (Chromium's
#: anti-aliasing and colour management shift line colours by a few levels).
COLOUR_DISTANCE = 0.08


def _require_chromium() -> None:
    if CHROMIUM.exists():
        return
    reason = f"{CHROMIUM} is absent (Debian package 'chromium'; .ci/run installs it)"
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(reason)
    pytest.skip(reason)


def screenshot(target: str, width: int, height: int) -> np.ndarray:
    """(height, width, 3) RGB in 0..1 of ``target`` (a file:// or http:// URL) in headless Chromium."""
    _require_chromium()
    profile = tempfile.mkdtemp(prefix="aqf-chromium-")
    out = Path(profile) / "shot.png"
    try:
        subprocess.run(
            [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--hide-scrollbars", f"--user-data-dir={profile}", f"--screenshot={out}",
             f"--window-size={width},{height}", target],
            check=True, timeout=120, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        return mimage.imread(io.BytesIO(out.read_bytes()), format="png")[..., :3]
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def _mask(pixels: np.ndarray, colour: str, distance: float = COLOUR_DISTANCE) -> np.ndarray:
    return np.linalg.norm(pixels - np.array(mcolors.to_rgb(colour)), axis=-1) <= distance


def _table_header_rows(pixels: np.ndarray) -> np.ndarray:
    """Rows where most of the page width is the table header's grey (#f6f6f6, a fill: exact),
    in runs of at least 5 rows (a header cell is taller; a 1-pixel grid line of the plot in
    a similar grey is not a header)."""
    rows = np.flatnonzero(_mask(pixels, "#f6f6f6", 0.01).mean(axis=1) > 0.6)
    if rows.size == 0:
        return rows
    runs = np.split(rows, np.flatnonzero(np.diff(rows) > 1) + 1)
    kept = [r for r in runs if r.size >= 5]
    return np.concatenate(kept) if kept else rows[:0]


@pytest.fixture(scope="module")
def pages(tmp_path_factory):
    from app.domain.configs import parse_config_json

    config = parse_config_json({})
    folder = tmp_path_factory.mktemp("reports")
    series = make_series(2, "sim-2d", gaps=True)
    result = make_result(series, config)
    job = folder / "job.html"
    job.write_text(job_report_html(result, series, job={"id": "job_1", "status": "succeeded"}, config=config),
                   encoding="utf-8")
    subjects = [{"job_id": "job_1", "status": "succeeded", "result": result, "series": series, "error": None}]
    for k in range(3):
        s = make_series(30 + k, f"p-{k}")
        subjects.append({"job_id": f"job_{k + 2}", "status": "succeeded", "result": make_result(s, config),
                         "series": s, "error": None})
    subjects.append({"job_id": "job_9", "status": "failed", "result": None, "series": {"subject_id": "p-bad"},
                     "error": "series too short"})
    cohort = folder / "cohort.html"
    cohort.write_text(cohort_report_html({"id": "bat_1", "counts": {"succeeded": 4, "failed": 1}}, subjects),
                      encoding="utf-8")
    return {"job": job, "cohort": cohort}


def test_job_report_screenshot_has_the_plot_and_the_tables(pages):
    pixels = screenshot(pages["job"].as_uri(), WIDTH, 1800)
    assert pixels.shape == (1800, WIDTH, 3)
    assert (pixels.min(axis=-1) < 0.9).mean() > 0.05  # not blank
    curve = _mask(pixels, STYLE.curve)
    band = _mask(pixels, STYLE.band)
    rows = np.flatnonzero(curve.sum(axis=1))
    assert curve.sum() > 2000 and band.sum() > 3000
    assert rows.min() > 60 and rows.max() < 620  # the plot sits below the heading, above the tables
    headers = _table_header_rows(pixels)
    assert headers.size and headers.min() > rows.max()  # the estimates table follows the plot
    # several tables (estimates, cosinor, configuration): separate runs of header rows
    assert np.count_nonzero(np.diff(headers) > 5) >= 1


def test_cohort_report_screenshot_has_distributions_and_a_row_per_subject(pages):
    pixels = screenshot(pages["cohort"].as_uri(), WIDTH, 1400)
    assert (pixels.min(axis=-1) < 0.9).mean() > 0.05
    histogram_rows = np.flatnonzero(_mask(pixels, STYLE.histogram).sum(axis=1) > 20)
    assert histogram_rows.size > 50
    headers = _table_header_rows(pixels)
    assert headers.size and headers.min() > histogram_rows.max()  # the table follows the distributions
    # one thumbnail per subject with a result: four separate bands of curve pixels below the header
    curve_rows = np.flatnonzero(_mask(pixels[headers.max():], STYLE.curve).sum(axis=1) > 3)
    bands = 1 + np.count_nonzero(np.diff(curve_rows) > 10)
    assert bands == 4, bands
    assert _mask(pixels, "#a63d00").sum() > 30  # the failed subject's status and reason


def test_a_missing_browser_skips_locally_and_fails_under_ci(monkeypatch, tmp_path):
    import test_report_chromium as harness

    monkeypatch.setattr(harness, "CHROMIUM", tmp_path / "no-chromium")
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="is absent"):
        harness._require_chromium()
    monkeypatch.setenv("CI", "false")
    with pytest.raises(pytest.skip.Exception, match="is absent"):
        harness._require_chromium()
