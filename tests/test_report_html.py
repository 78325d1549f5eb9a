"""The HTML reports as documents: self-contained, escaped, with every section and sentence."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from html.parser import HTMLParser

import numpy as np
import pytest

import aqf
from app.domain.configs import parse_config_json
from app.domain.ingest import parse_series_json
from app.domain.jobs import run_job
from app.render import cohort_report_html, diagnostics, job_report_html

HOSTILE = '--><script>alert("x")</script>&'  # also ends the comment matplotlib writes into its SVG


def make_series(seed: int, subject: str, *, gaps: bool = False, n: int = 576) -> dict:
    z = aqf.simulate(aqf.Drcm4(u_star=36.6), (0.01, 0.3), n, seed=seed)
    if gaps:
        z[100:160] = np.nan
    return parse_series_json({"subject_id": subject, "start": "2026-03-02T00:00:00+01:00", "interval_minutes": 5,
                              "unit": "Cel", "values": [None if not np.isfinite(v) else round(float(v), 3) for v in z]},
                             tolerance=0.1)


def make_result(series: dict, config: dict) -> dict:
    return run_job(series, config)


@pytest.fixture(scope="module")
def config() -> dict:
    return parse_config_json({})


@pytest.fixture(scope="module")
def subject(config):
    series = make_series(1, HOSTILE, gaps=True)
    return series, make_result(series, config)


class _Collect(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags, self.attrs, self.text = [], [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        self.attrs.append((tag, dict(attrs)))

    def handle_data(self, data):
        self.text.append(data)


def parse(html: str) -> _Collect:
    c = _Collect()
    c.feed(html)
    return c


def assert_self_contained(page: _Collect) -> None:
    assert "script" not in page.tags
    assert not any(tag == "link" for tag in page.tags)
    for tag, attrs in page.attrs:
        for key in ("src", "href", "xlink:href"):
            value = attrs.get(key)
            if value is None:
                continue
            assert value.startswith(("data:", "#")), (tag, key, value[:60])


def test_job_report_is_self_contained_and_escapes_user_text(subject, config):
    series, result = subject
    html = job_report_html(result, series, job={"id": "job_1", "status": "succeeded"}, config=config)
    page = parse(html)
    assert_self_contained(page)
    assert "<script>alert" not in html and "--&gt;&lt;script&gt;alert(&#34;x&#34;)&lt;/script&gt;&amp;" in html
    assert "--><" not in html
    assert page.tags.count("svg") == 1 and "style" in page.tags
    for section in ("plot", "estimates", "cosinor", "diagnostics", "configuration"):
        assert f'id="{section}"' in html
    svg = html[html.index("<svg"):html.index("</svg>") + 6]
    ET.fromstring(svg)  # the inline plot is well-formed XML
    text = " ".join(page.text)
    assert "λ (1/min)" in text and "95 % interval" in text and "MESOR" in text
    assert "516 of 576 samples observed every 5 min (60 missing in 1 gap(s))" in text
    assert "Ljung-Box" in text and "converged" in text
    assert '"drcm4"' in text and "least_squares" in text  # the configuration used


def test_numbers_in_the_report_are_the_results(subject):
    series, result = subject
    html = job_report_html(result, series)
    lam, se = result["theta"]["lambda"], result["std_errors"]["lambda"]
    assert f"{lam:.3g}" in html and f"{se:.3g}" in html
    assert f"{lam - 1.959963984540054 * se:.3g}" in html or f"{max(lam - 1.96 * se, 0):.3g}" in html
    assert f"{result['daily_mean']['value']:.2f}" in html
    assert result["circadian"]["acrophase_clock"] in html
    lo, hi = result["cosinor"]["ci95"]["acrophase_clock"]
    assert f"{lo} – {hi}" in html


def test_diagnostics_in_words_flag_problems(subject):
    series, result = subject
    bad = {**result, "converged": False, "message": "iteration limit", "on_bound": {"lambda": False, "sigma": True},
           "scale_calibrated": True, "warnings": [{"code": "x", "message": "two probes disagree"}],
           "diagnostics": {"whiteness": {"statistic": 80.0, "p_value": 1e-6, "lags": 20, "mean": 0.1,
                                         "variance": 2.4}}}
    items = diagnostics(bad, series)
    warn = " ".join(i["text"] for i in items if i["level"] == "warn")
    assert "did not converge (iteration limit)" in warn
    assert "σ ended on a bound" in warn
    assert "unit variance" in warn
    assert "fail the Ljung-Box test" in warn and "variance is 2.40" in warn
    assert "two probes disagree" in warn
    assert not any(i["level"] == "warn" for i in diagnostics(result, series)[:2])


def test_smoothed_results_are_reported_as_smoothed(subject):
    series, result = subject
    smoothed = {**result, "circadian": {**result["circadian"], "smoothed_curve": result["circadian"]["curve"]},
                "daily_mean": {**result["daily_mean"], "smoothed_value": 36.61, "smoothed_std": 0.03}}
    html = job_report_html(smoothed, series)
    assert "the smoothed temperature curve" in html and "36.61" in html and "all samples seen" in html


def test_cohort_report_table_plots_and_failures(config):
    subjects = []
    for k in range(3):
        s = make_series(20 + k, f"p-{k}")
        subjects.append({"job_id": f"job_{k}", "status": "succeeded", "result": make_result(s, config), "series": s,
                         "error": None})
    subjects.append({"job_id": "job_9", "status": "failed", "result": None, "series": {"subject_id": HOSTILE},
                     "error": "series too short: 12 samples"})
    html = cohort_report_html({"id": "bat_1", "counts": {"succeeded": 3, "failed": 1}}, subjects, max_plots=2)
    page = parse(html)
    assert_self_contained(page)
    assert "<script>alert" not in html
    images = [a for tag, a in page.attrs if tag == "img"]
    assert len(images) == 3  # the distributions and the first two subjects (max_plots)
    assert all(a["src"].startswith("data:image/png;base64,") for a in images)
    assert "Small plots are shown for the first 2 subjects" in html
    assert len(re.findall(r"<tr>", html)) == 1 + 4
    assert "series too short: 12 samples" in html and "1 failed, 3 succeeded" in html
    assert f"{subjects[1]['result']['theta']['sigma']:.3g}" in html
    assert "noise std (°C)" in html and f"{subjects[1]['result']['theta']['noise_std']:.3g}" in html


def test_cohort_report_without_results():
    html = cohort_report_html({"id": "bat_2", "counts": {"queued": 2}},
                              [{"job_id": "j", "status": "queued", "result": None, "series": None, "error": None}])
    assert "No subject has a result yet." in html and "2 queued" in html
