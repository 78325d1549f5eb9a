"""What both reports share: the template environment, the stylesheet, number formats."""

from __future__ import annotations

import base64
import math
import re
from functools import lru_cache
from pathlib import Path
from typing import Any

from jinja2 import Environment, FileSystemLoader, StrictUndefined, select_autoescape
from markupsafe import Markup

from aqf.cosinor import Z_95
from aqf.plot.data import warning_messages

__all__ = ["FOOTER", "Z_95", "finite", "fmt", "fmt_interval", "inline_svg", "normal_interval", "png_base64", "render",
           "warning_messages"]

TEMPLATES = Path(__file__).with_name("templates")
FOOTER = ("Identification of the 4dDRCM by the auxiliary quality functional with the adaptive UD filter; "
          "the method is described in docs/method.md of aqf-thermometry.")


@lru_cache(maxsize=1)
def environment() -> Environment:
    """Autoescaping on for every template: subject ids and messages are user text."""
    return Environment(loader=FileSystemLoader(TEMPLATES), autoescape=select_autoescape(default=True),
                       undefined=StrictUndefined, trim_blocks=False, lstrip_blocks=False)


@lru_cache(maxsize=1)
def stylesheet() -> Markup:
    return Markup((TEMPLATES / "report.css").read_text(encoding="utf-8"))


def render(template: str, **context: Any) -> str:
    return environment().get_template(template).render(css=stylesheet(), **context)


_SVG_PROLOGUE = re.compile(r"^\s*(<\?xml[^>]*\?>\s*)?(<!DOCTYPE[^>]*>\s*)?", re.S)


def inline_svg(svg: bytes) -> Markup:
    """An SVG document as an element to place in HTML (its XML prologue and DOCTYPE removed).

    The SVG comes from :mod:`aqf.plot`, which draws every text as paths: no user text
    reaches the markup unescaped.
    """
    return Markup(_SVG_PROLOGUE.sub("", svg.decode("utf-8"), count=1))


def png_base64(png: bytes) -> str:
    return base64.b64encode(png).decode("ascii")


def finite(x: Any) -> float | None:
    if x is None or isinstance(x, bool):
        return None
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def fmt(x: Any, digits: int = 3, *, fixed: bool = False) -> str:
    """``digits`` significant figures (or decimals when ``fixed``); an en dash when absent."""
    v = finite(x)
    if v is None:
        return "–"
    return f"{v:.{digits}f}" if fixed else f"{v:.{digits}g}"


def fmt_interval(lo: Any, hi: Any, digits: int = 3, *, fixed: bool = False) -> str:
    if finite(lo) is None or finite(hi) is None:
        return "–"
    return f"{fmt(lo, digits, fixed=fixed)} – {fmt(hi, digits, fixed=fixed)}"


def normal_interval(value: Any, se: Any, digits: int = 3, *, fixed: bool = False, positive: bool = False) -> str:
    """value +- 1.96 SE, cut at 0 for a positive quantity."""
    v, s = finite(value), finite(se)
    if v is None or s is None:
        return "–"
    lo = v - Z_95 * s
    return fmt_interval(max(lo, 0.0) if positive else lo, v + Z_95 * s, digits, fixed=fixed)
