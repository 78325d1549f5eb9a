"""The thermometry plot: pixels of the PNG, elements of the SVG, the two builders, sizes."""

from __future__ import annotations

import io
import subprocess
import sys
import xml.etree.ElementTree as ET
from concurrent.futures import ThreadPoolExecutor
from datetime import datetime, timedelta, timezone

import numpy as np
import pytest
from matplotlib import colors as mcolors
from matplotlib import dates as mdates
from matplotlib import image as mimage

import aqf
import aqf.plot as aplot
from aqf.errors import InputError

TAU = 5.0
THETA = (0.01, 0.3)
START = datetime(2026, 3, 2, 0, 0, tzinfo=timezone(timedelta(hours=1)))
WARNINGS = ("sigma is on its upper bound", "the standardized innovations are not white (Ljung-Box p = 0.003)")
SVG = "{http://www.w3.org/2000/svg}"

#: A pixel "has" a style colour when it lies within this RGB distance (0..1 scale) of it:
#: anti-aliased edges blend into the background, line centres and fills keep the colour.
COLOUR_DISTANCE = 0.06
#: Thin dashed lines (1.4 pt = 2 px) are blended with the background over their width.
THIN_LINE_COLOUR_DISTANCE = 0.25


def _model():
    return aqf.Drcm4(tau=TAU, period=1440.0, R=0.125**2)


@pytest.fixture(scope="module")
def two_days() -> aplot.PlotData:
    z = aqf.simulate(aqf.Drcm4(u_star=36.6), THETA, 576, seed=4)
    est = aqf.estimate(_model(), THETA, z, start=START)
    return aplot.plot_data_from_estimate(est, z, start=START, interval_minutes=TAU, theta=THETA,
                                         std_errors=(0.002, 0.03), subject="sim-2d")


@pytest.fixture(scope="module")
def gappy() -> aplot.PlotData:
    z = aqf.simulate(aqf.Drcm4(u_star=36.6), THETA, 576, seed=5)
    z[100:160] = np.nan
    z[420:424] = np.nan
    artefact = np.zeros(576, dtype=bool)
    artefact[300:306] = True
    z[300:306] = 31.5  # a probe off the skin
    est = aqf.estimate(_model(), THETA, np.where(artefact, np.nan, z), start=START)
    return aplot.plot_data_from_estimate(est, z, start=START, interval_minutes=TAU, theta=THETA,
                                         std_errors=(0.002, 0.03), warnings=WARNINGS, artefact=artefact,
                                         subject="icu-17")


def _png_pixels(png: bytes) -> np.ndarray:
    return mimage.imread(io.BytesIO(png), format="png")[..., :3]


def _mask(pixels: np.ndarray, colour: str, distance: float = COLOUR_DISTANCE) -> np.ndarray:
    return np.linalg.norm(pixels - np.array(mcolors.to_rgb(colour)), axis=-1) <= distance


def _plot_area(data, width, height, days=None) -> tuple[slice, slice]:
    """Rows and columns (in image coordinates) of the axes of the same figure."""
    fig = aplot.figure(data, width=width, height=height, days=days)
    box = fig.axes[0].get_window_extent()
    return slice(int(height - box.y1) + 1, int(height - box.y0) - 1), slice(int(box.x0) + 1, int(box.x1) - 1)


def _strips(mask: np.ndarray, n: int) -> list[int]:
    return [int(s.sum()) for s in np.array_split(mask, n, axis=1)]


def test_png_of_a_two_day_subject_shows_curve_band_and_dots(two_days):
    png = aplot.render_png(two_days, 800, 400)
    pixels = _png_pixels(png)
    assert pixels.shape == (400, 800, 3)
    rows, cols = _plot_area(two_days, 800, 400)
    area = pixels[rows, cols]
    style = aplot.STYLE
    curve = _mask(area, style.curve)
    # the curve runs over the whole window: every 20th of the width holds curve pixels
    assert min(_strips(curve, 20)) > 15, _strips(curve, 20)
    band = _mask(area, style.band)
    assert band.sum() > 2000
    assert _mask(area, style.daily_mean).sum() > 400
    assert _mask(area, style.measurement).sum() > 500
    peaks = _mask(area, style.acrophase, THIN_LINE_COLOUR_DISTANCE)
    assert peaks.sum() > 150  # one dashed line per day, over the plot's height
    columns = np.flatnonzero(peaks.sum(axis=0) > 0.3 * area.shape[0])
    assert columns.size >= 2 and columns.max() - columns.min() > area.shape[1] / 3  # on both days
    # nothing is missing: no column is shaded (anti-aliased edges of grey dots are a few pixels)
    assert _mask(area, style.missing).mean(axis=0).max() < 0.1
    below = pixels[rows.stop + 5:]
    assert _mask(below, style.warning_text).sum() == 0  # no warnings in the caption
    assert _mask(below, style.text).sum() > 300  # the caption is there


def test_png_of_a_subject_with_gaps_and_warnings(gappy):
    png = aplot.render_png(gappy, 800, 440)
    pixels = _png_pixels(png)
    rows, cols = _plot_area(gappy, 800, 440)
    area = pixels[rows, cols]
    style = aplot.STYLE
    missing = _mask(area, style.missing)
    # samples 100-159 of 576 are missing: the shading fills that part of the width
    first, last = int(100 / 575 * area.shape[1]) + 3, int(159 / 575 * area.shape[1]) - 3
    column_share = missing[:, first:last].mean(axis=0)
    assert column_share.min() > 0.5, column_share.min()
    assert column_share.min() > 0.5, column_share.min()
    assert missing[:, : first - 10].mean(axis=0).max() < 0.1
    assert _mask(area, style.curve).sum() > 1000
    assert _mask(area, style.band).sum() > 2000
    assert _mask(pixels[rows.start - 2:rows.stop + 8, cols], style.artefact).sum() > 10
    below = pixels[rows.stop + 5:]
    assert _mask(below, style.warning_text).sum() > 200  # the two warnings are printed


def test_svg_parses_and_names_its_layers(gappy, two_days):
    root = ET.fromstring(aplot.render_svg(gappy, 800, 440))
    assert root.tag == SVG + "svg"
    assert root.get("width").startswith("576") and root.get("height").startswith("316.8")  # 800 x 440 px in pt
    ids = {g.get("id") for g in root.iter(SVG + "g")}
    assert {"curve", "daily-mean", "daily-mean-band", "measurements", "artefacts", "missing", "acrophase",
            "title", "day-boundaries"} <= ids
    captions = sorted(i for i in ids if i and i.startswith("caption-"))
    assert len(captions) == 4  # theta, daily mean and rhythm, two warnings
    paths = [p for g in root.iter(SVG + "g") if g.get("id") == "curve" for p in g.iter(SVG + "path")]
    assert paths and len(paths[0].get("d")) > 1000
    ids = {g.get("id") for g in ET.fromstring(aplot.render_svg(two_days)).iter(SVG + "g")}
    assert "missing" not in ids and "artefacts" not in ids


def test_days_shows_the_last_local_days(two_days):
    fig = aplot.figure(two_days, width=800, height=400, days=1)
    lo, hi = fig.axes[0].get_xlim()
    zone = two_days.zone
    assert mdates.num2date(lo, tz=zone) == datetime(2026, 3, 3, 0, 0, tzinfo=zone)
    assert mdates.num2date(hi, tz=zone) == datetime(2026, 3, 3, 23, 55, tzinfo=zone)
    full = aplot.figure(two_days, width=800, height=400, days=5).axes[0].get_xlim()
    assert mdates.num2date(full[0], tz=zone) == START


def test_the_x_axis_is_the_local_clock_of_a_given_zone(two_days):
    from zoneinfo import ZoneInfo

    berlin = ZoneInfo("Europe/Berlin")
    data = aplot.plot_data(start=datetime(2026, 3, 28, 12, 0, tzinfo=timezone.utc), interval_minutes=10.0,
                           measurements=np.full(288, 36.5), curve=np.full(288, 36.5),
                           daily_mean=np.full(288, 36.5), daily_mean_std=np.full(288, 0.05),
                           acrophase_minutes=16 * 60, zone=berlin)
    fig = aplot.figure(data, width=800, height=400)
    ax = fig.axes[0]
    labels = [ax.xaxis.get_major_formatter()(x, k) for k, x in enumerate(ax.get_xticks())]
    assert mdates.num2date(ax.get_xlim()[0], tz=berlin).strftime("%H:%M") == "13:00"  # 12:00 UTC is 13:00 CET
    assert labels[0] == "18:00"
    assert any(label.startswith("00:00\nSun 29 Mar") for label in labels)
    assert "CEST" in ax.get_xlabel() or "CET" in ax.get_xlabel()


def test_thumbnail_drops_legend_and_caption(gappy):
    fig = aplot.figure(gappy, width=320, height=160)
    assert not fig.legends
    assert [t.get_gid() for t in fig.texts] == ["title"]
    assert _png_pixels(aplot.render_png(gappy, 320, 160)).shape == (160, 320, 3)


def test_result_document_builder_draws_the_same_picture(two_days):
    n = two_days.measurements.size
    times = [t.isoformat() for t in two_days.times]
    series = {"subject_id": "sim-2d", "start": START.isoformat(), "interval_minutes": TAU,
              "values": [None if not np.isfinite(v) else float(v) for v in two_days.measurements],
              "end": two_days.times[-1].isoformat()}
    result = {
        "theta": {"lambda": THETA[0], "sigma": THETA[1]},
        "std_errors": {"lambda": 0.002, "sigma": 0.03},
        "daily_mean": {"value": float(two_days.daily_mean[-1]), "std": float(two_days.daily_mean_std[-1]),
                       "track": {"times": times, "values": list(two_days.daily_mean),
                                 "std": list(two_days.daily_mean_std)}},
        "circadian": {"times": times, "curve": list(two_days.curve), "amplitude": 0.5,
                      "acrophase_clock": two_days.acrophase_clock,
                      "acrophase_minutes": two_days.acrophase_minutes},
        "warnings": [{"code": "sigma-on-bound", "message": WARNINGS[0]}],
    }
    from_doc = aplot.plot_data_from_result(result, series)
    assert from_doc.title == two_days.title
    for name in ("measurements", "curve", "daily_mean", "daily_mean_std"):
        np.testing.assert_array_equal(getattr(from_doc, name), getattr(two_days, name))
    assert from_doc.warnings == (WARNINGS[0],) and from_doc.curve_kind == "filtered"
    result["circadian"]["smoothed_curve"] = list(two_days.curve + 0.01)
    result["daily_mean"].update(smoothed_value=36.6, smoothed_std=0.02)
    smoothed = aplot.plot_data_from_result(result, series)
    assert smoothed.curve_kind == "smoothed"
    assert np.all(smoothed.daily_mean == 36.6) and np.all(smoothed.daily_mean_std == 0.02)
    assert "smoothed curve" in smoothed.caption[1]
    assert n == smoothed.curve.size


def test_rendering_holds_no_global_state_and_is_thread_safe(gappy):
    serial = aplot.render_png(gappy, 640, 320)
    with ThreadPoolExecutor(4) as pool:
        parallel = list(pool.map(lambda _: aplot.render_png(gappy, 640, 320), range(8)))
    assert all(p == serial for p in parallel)
    code = ("import sys, numpy as np, aqf.plot as p; from datetime import datetime, timezone; "
            "d = p.plot_data(start=datetime(2026,1,1,tzinfo=timezone.utc), interval_minutes=5.0, "
            "measurements=np.full(50, 36.5), curve=np.full(50, 36.5), daily_mean=np.full(50, 36.5), "
            "daily_mean_std=np.full(50, .1), acrophase_minutes=None); p.render_svg(d); p.render_png(d); "
            "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"width": 99}, "width"), ({"width": 800.5}, "width"), ({"height": 5000}, "height"),
     ({"days": 0}, "days"), ({"days": True}, "days"), ({"height": 262}, "height")],
)
def test_bad_sizes_raise_with_field(gappy, kwargs, field):
    with pytest.raises(InputError) as info:
        aplot.render_png(gappy, **{"width": 800, "height": 400, **kwargs})
    assert info.value.field == field


def test_bad_data_raise_with_field():
    ok = dict(start=START, interval_minutes=TAU, measurements=np.ones(10), curve=np.ones(10),
              daily_mean=np.ones(10), daily_mean_std=np.ones(10), acrophase_minutes=None)
    for change, field in (({"start": START.replace(tzinfo=None)}, "start"), ({"curve": np.ones(9)}, "curve"),
                          ({"artefact": np.ones(3, bool)}, "artefact"), ({"interval_minutes": 0.0}, "interval_minutes"),
                          ({"curve_kind": "raw"}, "curve_kind")):
        with pytest.raises(InputError) as info:
            aplot.plot_data(**{**ok, **change})
        assert info.value.field == field


def test_scale_multiplies_the_pixels_only(gappy):
    double = _png_pixels(aplot.render_png(gappy, 240, 120, scale=2.0))
    assert double.shape == (240, 480, 3)
    with pytest.raises(InputError) as info:
        aplot.render_png(gappy, 240, 120, scale=10)
    assert info.value.field == "scale"


def test_distribution_panels(two_days):
    root = ET.fromstring(aplot.render_distributions_svg(
        {"λ (1/min)": [0.01, 0.012, None, 0.02], "σ (°C)": [0.3, 0.31, 0.28], "daily mean (°C)": []}))
    ids = [g.get("id") for g in root.iter(SVG + "g")]
    assert {"rug-0", "median-0", "rug-1", "median-1", "histogram-0-0", "histogram-1-0"} <= set(ids)
    assert "rug-2" not in ids  # the empty panel says "no value"
    assert len([i for i in ids if i]) == len({i for i in ids if i})  # ids are unique
    pixels = _png_pixels(aplot.render_distributions_png({"x": np.random.default_rng(0).normal(size=50)}))
    assert _mask(pixels, aplot.STYLE.histogram).sum() > 5000
    with pytest.raises(InputError):
        aplot.render_distributions_png({})
