"""Distributions over a cohort: one histogram panel per quantity (lambda, sigma, daily mean).

Each panel shows the histogram of the finite values, a rug of the individual subjects
(a cohort of a dozen is better seen as points than as bars) and the median, with the
median and interquartile range written above it.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..errors import InputError
from .render import check_size, figure_bytes
from .style import STYLE, PlotStyle

__all__ = ["distribution_figure", "render_distributions_png", "render_distributions_svg"]


def _values(label: str, values: Sequence[float | None]) -> np.ndarray:
    a = np.array([np.nan if v is None else v for v in values], dtype=float)
    if a.ndim != 1:
        raise InputError(f"the values of {label!r} must be a vector", field="columns")
    return a[np.isfinite(a)]


def _panel(ax, index: int, label: str, values: np.ndarray, style: PlotStyle, font: float) -> None:
    ax.set_title(label, fontsize=font * 1.1, color=style.text, family=style.font_family, loc="left",
                 pad=font * 1.9, weight="bold")
    for side in ("top", "right", "left"):
        ax.spines[side].set_visible(False)
    ax.set_yticks([])
    ax.tick_params(labelsize=font * 0.9, colors=style.text, length=3, pad=9)
    if values.size == 0:
        ax.text(0.5, 0.5, "no value", transform=ax.transAxes, ha="center", va="center",
                fontsize=font, color=style.muted_text, family=style.font_family)
        ax.set_xticks([])
        return
    bins = int(min(20, max(3, math.ceil(math.sqrt(values.size)))))
    _, _, bars = ax.hist(values, bins=bins, color=style.histogram, edgecolor=style.background, lw=0.6)
    for k, bar in enumerate(bars):
        bar.set_gid(f"histogram-{index}-{k}")
    ax.plot(values, np.full(values.size, -0.04), "|", ms=7, mew=1.0, color=style.text, clip_on=False,
            transform=ax.get_xaxis_transform(), gid=f"rug-{index}")
    q1, median, q3 = np.percentile(values, [25, 50, 75])
    ax.axvline(median, color=style.daily_mean, lw=1.6, gid=f"median-{index}")
    ax.text(0.0, 1.0, f"median {median:.4g} (IQR {q1:.4g}–{q3:.4g}), n = {values.size}",
            transform=ax.transAxes, ha="left", va="bottom", fontsize=font * 0.85, color=style.muted_text,
            family=style.font_family)


def distribution_figure(columns: Mapping[str, Sequence[float | None]], *, width: int = 900, height: int = 260,
                        style: PlotStyle = STYLE) -> Figure:
    """One panel per ``label -> values`` entry (None and non-finite values are left out)."""
    width, height, _ = check_size(width, height, None)
    if not columns:
        raise InputError("no quantity to plot", field="columns")
    fig = Figure(figsize=(width / style.dpi, height / style.dpi), dpi=style.dpi, facecolor=style.background)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(columns), squeeze=False)[0]
    fig.subplots_adjust(left=0.03, right=0.98, bottom=0.17, top=0.76, wspace=0.18)
    for index, (ax, (label, values)) in enumerate(zip(axes, columns.items())):
        _panel(ax, index, label, _values(label, values), style, style.small_font_size)
    return fig


def render_distributions_png(columns, *, width: int = 900, height: int = 260, style: PlotStyle = STYLE) -> bytes:
    """:func:`distribution_figure` as PNG bytes."""
    return figure_bytes(lambda: distribution_figure(columns, width=width, height=height, style=style), "png", style)


def render_distributions_svg(columns, *, width: int = 900, height: int = 260, style: PlotStyle = STYLE) -> bytes:
    """:func:`distribution_figure` as SVG bytes."""
    return figure_bytes(lambda: distribution_figure(columns, width=width, height=height, style=style), "svg", style)
