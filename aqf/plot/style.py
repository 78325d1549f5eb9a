"""The one style of every aqf plot: colours, fonts, sizes (readable at 800 px and in print).

Colours are the Okabe-Ito palette (distinguishable with the common colour-vision
deficiencies and in greyscale print by lightness); the band and the missing-sample
shading are opaque tints, not alpha, so that a printer or a pixel count sees one colour.
Sizes are in points at ``dpi`` dots per inch: at 100 dpi a 10 pt label is 14 px high,
legible on an 800 px figure and at 8 cm wide in print.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["PlotStyle", "STYLE"]


@dataclass(frozen=True)
class PlotStyle:
    """Colours (hex sRGB), fonts (points) and line widths of the thermometry plot."""

    measurement: str = "#5a5a5a"
    artefact: str = "#cc79a7"
    missing: str = "#e6e6e6"
    curve: str = "#0072b2"
    daily_mean: str = "#d55e00"
    band: str = "#f7cfb3"
    acrophase: str = "#009e73"
    day_boundary: str = "#b3b3b3"
    grid: str = "#f0f0f0"
    histogram: str = "#56b4e9"
    text: str = "#1a1a1a"
    muted_text: str = "#555555"
    warning_text: str = "#a63d00"
    background: str = "#ffffff"

    font_family: str = "DejaVu Sans"
    font_size: float = 10.0
    small_font_size: float = 8.5
    title_font_size: float = 11.5
    compact_font_size: float = 7.5

    curve_width: float = 1.8
    daily_mean_width: float = 1.6
    acrophase_width: float = 1.4
    marker_size: float = 2.6
    compact_marker_size: float = 1.4
    dpi: float = 100.0

    #: Below either size (px) the plot is a thumbnail: no legend, no caption.
    compact_width: int = 480
    compact_height: int = 260


STYLE = PlotStyle()
