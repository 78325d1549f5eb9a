"""Drawing the thermometry plot (the paper's Fig. 1 layout) to PNG or SVG bytes.

Each call builds its own :class:`matplotlib.figure.Figure` on the Agg/SVG canvas; pyplot
and its global figure manager are never imported, so nothing survives between calls.
Matplotlib's font and text caches are shared and not thread-safe, so the drawing itself
holds one lock: concurrent requests render one after another instead of corrupting
each other's glyphs.
"""

from __future__ import annotations

import io
import textwrap
import threading
from dataclasses import dataclass
from datetime import datetime, time, timedelta

import numpy as np
from matplotlib import dates as mdates
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import FixedLocator, FuncFormatter

from ..cosinor import Z_95
from ..errors import InputError
from .data import PlotData
from .style import STYLE, PlotStyle

__all__ = ["MAX_PX", "MIN_PX", "check_size", "figure", "figure_bytes", "render_png", "render_svg"]

MIN_PX = 100
MAX_PX = 4000
_DRAW_LOCK = threading.Lock()
#: Legend entries by their first word: the data, then what is fitted to them.
_LEGEND_ORDER = ("measurements", "artefacts", "missing", "filtered", "smoothed", "daily", "acrophase")


def check_size(width, height, days) -> tuple[int, int, int | None]:
    """Validate the requested size in pixels and the number of days shown."""
    for name, value in (("width", width), ("height", height)):
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or not MIN_PX <= value <= MAX_PX:
            raise InputError(f"{name} must be an integer number of pixels in [{MIN_PX}, {MAX_PX}], got {value!r}",
                             field=name)
    if days is not None and (not isinstance(days, (int, np.integer)) or isinstance(days, bool) or days < 1):
        raise InputError(f"days must be a positive integer, got {days!r}", field="days")
    return int(width), int(height), None if days is None else int(days)


@dataclass(frozen=True)
class _Window:
    """The samples shown: the last ``days`` local calendar days of the series."""

    index: slice
    times: list[datetime]
    x: np.ndarray  # matplotlib date numbers
    midnights: list[datetime]


def _local_midnight(t: datetime) -> datetime:
    return datetime.combine(t.date(), time(0), tzinfo=t.tzinfo)


def _window(data: PlotData, days: int | None) -> _Window:
    times = data.times
    first = 0
    if days is not None:
        last_day = times[-1].date()
        cut = datetime.combine(last_day - timedelta(days=days - 1), time(0), tzinfo=data.zone)
        first = next(k for k, t in enumerate(times) if t >= cut)
    shown = times[first:]
    midnight = _local_midnight(shown[0]) + timedelta(days=1)
    midnights = []
    while midnight <= shown[-1]:
        midnights.append(midnight)
        midnight = datetime.combine(midnight.date() + timedelta(days=1), time(0), tzinfo=data.zone)
    return _Window(slice(first, None), shown, mdates.date2num(shown), midnights)


def _acrophase_times(data: PlotData, window: _Window) -> list[datetime]:
    if data.acrophase_minutes is None:
        return []
    hours, minutes = divmod(int(round(data.acrophase_minutes)) % 1440, 60)
    day, out = window.times[0].date(), []
    while day <= window.times[-1].date():
        peak = datetime.combine(day, time(hours, minutes), tzinfo=data.zone)
        if window.times[0] <= peak <= window.times[-1]:
            out.append(peak)
        day += timedelta(days=1)
    return out


def _y_limits(z, curve, lo, hi) -> tuple[float, float]:
    values = np.concatenate([v[np.isfinite(v)] for v in (z, curve, lo, hi)])
    if values.size == 0:
        return 35.0, 38.0
    bottom, top = float(values.min()), float(values.max())
    pad = max(0.08 * (top - bottom), 0.1)
    if top - bottom + 2 * pad < 0.5:
        pad = (0.5 - (top - bottom)) / 2
    return bottom - pad, top + pad


def _tick_hours(span_hours: float, compact: bool) -> int:
    for limit, step in ((14, 2), (30, 3), (74, 6), (8 * 24, 12)):
        if span_hours <= limit * (0.5 if compact else 1.0):
            return step
    return 24


def _clock_axis(ax, data: PlotData, window: _Window, style: PlotStyle, compact: bool, font: float) -> None:
    span_hours = (window.times[-1] - window.times[0]).total_seconds() / 3600.0
    step = _tick_hours(span_hours, compact)
    t = _local_midnight(window.times[0])
    ticks = []
    while t <= window.times[-1]:
        if t >= window.times[0]:
            ticks.append(t)
        t = (t + timedelta(hours=step)) if step < 24 else datetime.combine(t.date() + timedelta(days=1), time(0),
                                                                         tzinfo=data.zone)
        t = t.astimezone(data.zone)

    def label(x, _pos):
        local = mdates.num2date(x, tz=data.zone)
        if local.hour == 0 and local.minute == 0 and not compact:
            return f"00:00\n{local:%a %d %b}"
        return f"{local:%H:%M}"

    ax.xaxis.set_major_locator(FixedLocator(mdates.date2num(ticks)))
    ax.xaxis.set_major_formatter(FuncFormatter(label))
    ax.tick_params(labelsize=font, colors=style.text, length=3)
    ax.set_xlim(window.x[0], window.x[-1])
    if not compact:
        zone_name = window.times[0].tzname() or "local"
        ax.set_xlabel(f"local time ({zone_name})", fontsize=font, color=style.muted_text, family=style.font_family)
        ax.set_ylabel("temperature (°C)", fontsize=font, color=style.muted_text, family=style.font_family)


def _draw_series(ax, data: PlotData, window: _Window, style: PlotStyle, compact: bool) -> dict:
    """The layers, back to front; returns the legend handles of what is present."""
    sl, x = window.index, window.x
    z, artefact, missing = data.measurements[sl], data.artefact[sl], data.missing[sl]
    mean, std = data.daily_mean[sl], data.daily_mean_std[sl]
    lo, hi = mean - Z_95 * std, mean + Z_95 * std
    ymin, ymax = _y_limits(np.where(artefact, np.nan, z), data.curve[sl], lo, hi)
    handles = {}
    if missing.any():
        ax.fill_between(x, 0, 1, where=missing, step="mid", transform=ax.get_xaxis_transform(),
                        color=style.missing, lw=0, zorder=0, gid="missing")
        handles["missing samples"] = Patch(color=style.missing)
    if window.midnights:
        ax.vlines(mdates.date2num(window.midnights), 0, 1, transform=ax.get_xaxis_transform(),
                  colors=style.day_boundary, lw=0.8, zorder=0.5, gid="day-boundaries")
    ax.fill_between(x, lo, hi, color=style.band, lw=0, zorder=1, gid="daily-mean-band")
    handles["daily mean, 95 % band"] = (Patch(color=style.band), Line2D([], [], color=style.daily_mean,
                                                                         lw=style.daily_mean_width))
    ms = style.compact_marker_size if compact else style.marker_size
    good = np.isfinite(z) & ~artefact
    ax.plot(x[good], z[good], "o", ms=ms, mew=0, color=style.measurement, zorder=2, gid="measurements")
    handles["measurements"] = Line2D([], [], ls="", marker="o", ms=ms + 1, mew=0, color=style.measurement)
    if artefact.any():
        ax.plot(x[artefact], np.clip(z[artefact], ymin, ymax), "x", ms=ms + 2, mew=1.2, color=style.artefact,
                zorder=2.5, clip_on=False, gid="artefacts")
        handles["artefacts (not fitted)"] = Line2D([], [], ls="", marker="x", ms=ms + 2, mew=1.2,
                                                   color=style.artefact)
    ax.plot(x, mean, "-", lw=style.daily_mean_width, color=style.daily_mean, zorder=3, gid="daily-mean")
    ax.plot(x, data.curve[sl], "-", lw=style.curve_width, color=style.curve, zorder=4, gid="curve")
    handles[f"{data.curve_kind} curve"] = Line2D([], [], color=style.curve, lw=style.curve_width)
    peaks = _acrophase_times(data, window)
    if peaks:
        ax.vlines(mdates.date2num(peaks), 0, 1, transform=ax.get_xaxis_transform(), colors=style.acrophase,
                  lw=style.acrophase_width, linestyles=(0, (4, 3)), zorder=5, gid="acrophase")
        handles[f"acrophase {data.acrophase_clock}"] = Line2D(
            [], [], color=style.acrophase, lw=style.acrophase_width, ls=(0, (4, 3)))
    ax.set_ylim(ymin, ymax)
    return dict(sorted(handles.items(), key=lambda item: _LEGEND_ORDER.index(item[0].split(" ")[0])))


def _legend(fig: Figure, handles: dict, left: float, top: float, available_px: float, style: PlotStyle):
    """The legend in as few rows as fit in ``available_px`` (measured, not guessed)."""
    renderer = fig.canvas.get_renderer()
    for ncol in range(len(handles), 0, -1):
        legend = fig.legend(list(handles.values()), list(handles), loc="upper left", ncol=ncol, frameon=False,
                            bbox_to_anchor=(left, top), handlelength=1.8, columnspacing=1.2, borderaxespad=0,
                            prop={"family": style.font_family, "size": style.small_font_size})
        if legend.get_window_extent(renderer).width <= available_px or ncol == 1:
            return legend
        legend.remove()
    return None


def _caption_text(data: PlotData, width_px: int, style: PlotStyle) -> list[tuple[str, str]]:
    chars = max(40, int((width_px - 30) / (style.small_font_size * style.dpi / 72.0 * 0.56)))
    lines = [(line, style.text) for text in data.caption for line in textwrap.wrap(text, chars)]
    for message in data.warnings:
        for k, line in enumerate(textwrap.wrap(f"warning: {message}", chars)):
            lines.append(("  " + line if k else line, style.warning_text))
    return lines


def _draw_texts(fig: Figure, title: str, caption: list[tuple[str, str]], left_px: float, width: int, height: int,
                compact: bool, style: PlotStyle) -> None:
    """The bold title above the legend and the caption lines at the bottom."""
    fig.text(left_px / width, 1 - 4 / height, title, ha="left", va="top", color=style.text,
             fontsize=style.compact_font_size if compact else style.title_font_size, family=style.font_family,
             weight="bold", gid="title")
    line_px = style.small_font_size * style.dpi / 72.0 * 1.35
    for k, (line, colour) in enumerate(caption):
        y = (len(caption) - k - 0.4) * line_px + 2
        fig.text(10 / width, y / height, line, ha="left", va="baseline", color=colour,
                 fontsize=style.small_font_size, family=style.font_family, gid=f"caption-{k}")


def figure(data: PlotData, *, width: int = 800, height: int = 400, days: int | None = None,
           style: PlotStyle = STYLE) -> Figure:
    """The plot as a new :class:`~matplotlib.figure.Figure` of ``width`` x ``height`` pixels.

    Thumbnails (below ``style.compact_width`` or ``style.compact_height``) keep the title,
    the data and the axes and drop the legend and the caption.
    """
    width, height, days = check_size(width, height, days)
    compact = width < style.compact_width or height < style.compact_height
    px = style.dpi / 72.0  # pixels per point
    fig = Figure(figsize=(width / style.dpi, height / style.dpi), dpi=style.dpi, facecolor=style.background)
    FigureCanvasAgg(fig)
    window = _window(data, days)
    font = style.compact_font_size if compact else style.font_size
    caption = [] if compact else _caption_text(data, width, style)
    line_px = style.small_font_size * px * 1.35
    left_px, right_px = (font * px * 4.2 if compact else font * px * 5.8), 14
    ax = fig.add_axes((0, 0, 1, 1))  # placed below, once the legend's height is known
    handles = _draw_series(ax, data, window, style, compact)
    title_px = style.title_font_size * px * 1.6
    legend_px = 0.0
    if not compact:
        legend = _legend(fig, handles, (left_px - 8) / width, 1 - title_px / height, width - left_px, style)
        legend_px = legend.get_window_extent(fig.canvas.get_renderer()).height + 4
    top_px = title_px + legend_px + 6
    bottom_px = (font * px * (1.5 if compact else 4.6)) + len(caption) * line_px + (4 if compact else 10)
    if height - top_px - bottom_px < 60:
        raise InputError(f"height {height} px leaves no room for the plot with {len(caption)} caption lines",
                         field="height")
    ax.set_position((left_px / width, bottom_px / height, 1 - (left_px + right_px) / width,
                     1 - (top_px + bottom_px) / height))
    ax.set_facecolor(style.background)
    for side in ("top", "right"):
        ax.spines[side].set_visible(False)
    ax.grid(axis="y", color=style.grid, lw=0.7, zorder=-1)
    ax.set_axisbelow(True)
    _clock_axis(ax, data, window, style, compact, font)
    _draw_texts(fig, data.short_title if compact else data.title, caption, left_px, width, height, compact, style)
    return fig


def figure_bytes(build, fmt: str, style: PlotStyle = STYLE, scale: float = 1.0) -> bytes:
    """Run ``build() -> Figure`` and save it as "png" or "svg", under the drawing lock.

    ``scale`` multiplies the pixels of a PNG and nothing else (the layout is in points and
    figure fractions): scale 2 is the same picture for a HiDPI screen or print.
    """
    if not (isinstance(scale, (int, float)) and not isinstance(scale, bool) and 0.5 <= scale <= 4.0):
        raise InputError(f"scale must be a number in [0.5, 4], got {scale!r}", field="scale")
    buffer = io.BytesIO()
    with _DRAW_LOCK:
        fig = build()
        metadata = {"Date": None} if fmt == "svg" else {"Software": None}
        fig.savefig(buffer, format=fmt, dpi=style.dpi * scale, facecolor=style.background, metadata=metadata)
    return buffer.getvalue()


def render_png(data: PlotData, width: int = 800, height: int = 400, days: int | None = None,
               style: PlotStyle = STYLE, scale: float = 1.0) -> bytes:
    """The plot as PNG bytes of exactly ``scale * width`` x ``scale * height`` pixels."""
    return figure_bytes(lambda: figure(data, width=width, height=height, days=days, style=style), "png", style,
                        scale)


def render_svg(data: PlotData, width: int = 800, height: int = 400, days: int | None = None,
               style: PlotStyle = STYLE) -> bytes:
    """The plot as a standalone SVG document (text drawn as paths: no font needed to view it)."""
    return figure_bytes(lambda: figure(data, width=width, height=height, days=days, style=style), "svg", style)
