"""The plain-data record a thermometry plot is drawn from, and its two builders.

A library user builds it from an :class:`aqf.Estimate` and the series; the service builds
it from a stored result document and the stored series. Both go through
:func:`plot_data`, so the two draw the same picture from the same numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import datetime, timedelta, tzinfo
from typing import Any, Mapping, Sequence

import numpy as np

from ..cosinor import clock_text
from ..errors import InputError

__all__ = ["PlotData", "caption_lines", "plot_data", "plot_data_from_estimate", "plot_data_from_result",
           "warning_messages"]


@dataclass(frozen=True)
class PlotData:
    """Everything the plot shows, as plain arrays and strings.

    Attributes
    ----------
    start : aware datetime of sample 0; sample k is at start + k * interval_minutes.
    interval_minutes : the sampling interval tau.
    measurements : (N,) C, NaN where missing.
    artefact : (N,) bool, samples flagged as artefacts (drawn apart, not fitted).
    curve : (N,) the fitted temperature curve; ``curve_kind`` says "smoothed" or "filtered".
    daily_mean, daily_mean_std : (N,) the daily-mean estimate and its standard deviation.
    acrophase_minutes : clock time of the peak of the fitted wave, minutes after local
        midnight, or None when it is not known as a clock time.
    acrophase_clock : the same as "HH:MM", as the source reports it (the legend shows it).
    zone : the local clock of the x axis (the series' own UTC offset unless given).
    title : first line above the plot (subject, dates).
    short_title : the title of a thumbnail (the subject, else the first date).
    caption : lines below the plot (theta, daily mean, rhythm).
    warnings : warning messages, printed below the caption.
    """

    start: datetime
    interval_minutes: float
    measurements: np.ndarray
    artefact: np.ndarray
    curve: np.ndarray
    curve_kind: str
    daily_mean: np.ndarray
    daily_mean_std: np.ndarray
    acrophase_minutes: float | None
    acrophase_clock: str | None
    zone: tzinfo
    title: str
    short_title: str
    caption: tuple[str, ...] = ()
    warnings: tuple[str, ...] = field(default_factory=tuple)

    @property
    def missing(self) -> np.ndarray:
        """(N,) bool, samples without a measurement."""
        return ~np.isfinite(self.measurements)

    @property
    def times(self) -> list[datetime]:
        """The N sample times on the local clock."""
        step = timedelta(minutes=self.interval_minutes)
        return [(self.start + k * step).astimezone(self.zone) for k in range(self.measurements.size)]


def _array(name: str, values, n: int | None = None) -> np.ndarray:
    a = np.array([np.nan if v is None else v for v in values], dtype=float)
    if a.ndim != 1 or (n is not None and a.size != n):
        raise InputError(f"{name} must be a vector of {n} values, got shape {a.shape}", field=name)
    return a


def _fmt(x: float | None, digits: int) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _pm(value: float | None, se: float | None, digits: int) -> str:
    return _fmt(value, digits) if se is None or not math.isfinite(se) else f"{_fmt(value, digits)} ± {_fmt(se, digits)}"


def caption_lines(theta: Sequence[float], std_errors: Sequence[float | None] | None, daily_mean: float,
                  daily_mean_std: float, amplitude: float | None, acrophase_clock: str | None,
                  curve_kind: str) -> tuple[str, ...]:
    """Two caption lines: theta with its standard errors; the daily mean and the rhythm."""
    lam, sig = float(theta[0]), float(theta[1])
    se_lam, se_sig = (None, None) if std_errors is None else std_errors
    first = (f"λ = {_pm(lam, se_lam, 4)} /min (decay time {_fmt(1.0 / lam if lam > 0 else None, 0)} min), "
             f"σ = {_pm(sig, se_sig, 3)} °C")
    second = f"daily mean {_pm(daily_mean, daily_mean_std, 2)} °C"
    if amplitude is not None:
        second += f", amplitude {_fmt(amplitude, 2)} °C"
    if acrophase_clock is not None:
        second += f", acrophase {acrophase_clock}"
    second += f"; {curve_kind} curve"
    return (first, second)


def plot_data(*, start: datetime, interval_minutes: float, measurements, curve, daily_mean, daily_mean_std,
              acrophase_minutes: float | None, acrophase_clock: str | None = None, caption: Sequence[str] = (), warnings: Sequence[str] = (),
              curve_kind: str = "filtered", artefact=None, zone: tzinfo | None = None,
              subject: str | None = None) -> PlotData:
    """Check and assemble a :class:`PlotData` (all arrays of one length N).

    The title is the local date range, after ``subject`` when one is given; the acrophase
    clock text defaults to ``acrophase_minutes`` rounded to the minute.
    """
    if start.tzinfo is None or start.utcoffset() is None:
        raise InputError("start must be an aware datetime (with a UTC offset)", field="start")
    if not (math.isfinite(interval_minutes) and interval_minutes > 0):
        raise InputError(f"interval_minutes must be positive, got {interval_minutes!r}", field="interval_minutes")
    z = _array("measurements", measurements)
    n = z.size
    if n < 2:
        raise InputError("a plot needs at least 2 samples", field="measurements")
    mask = np.zeros(n, dtype=bool) if artefact is None else np.asarray(artefact, dtype=bool)
    if mask.shape != (n,):
        raise InputError(f"artefact must be a vector of {n} flags, got shape {mask.shape}", field="artefact")
    if curve_kind not in ("smoothed", "filtered"):
        raise InputError(f"curve_kind must be 'smoothed' or 'filtered', got {curve_kind!r}", field="curve_kind")
    zone = zone or start.tzinfo
    end = (start + timedelta(minutes=interval_minutes * (n - 1))).astimezone(zone)
    title = f"{start.astimezone(zone):%d %b %Y %H:%M} – {end:%d %b %Y %H:%M}"
    if subject:
        title = f"{subject}: {title}"
    return PlotData(
        start=start, interval_minutes=float(interval_minutes), measurements=z, artefact=mask,
        curve=_array("curve", curve, n), curve_kind=curve_kind,
        daily_mean=_array("daily_mean", daily_mean, n), daily_mean_std=_array("daily_mean_std", daily_mean_std, n),
        acrophase_minutes=None if acrophase_minutes is None else float(acrophase_minutes) % 1440.0,
        acrophase_clock=acrophase_clock if acrophase_minutes is None or acrophase_clock else clock_text(acrophase_minutes),
        zone=zone, title=title, short_title=subject or f"{start.astimezone(zone):%d %b %Y}", caption=tuple(caption), warnings=tuple(warnings),
    )


def plot_data_from_estimate(est, z, *, start: datetime, interval_minutes: float, theta,
                            std_errors=None, warnings: Sequence[str] = (), artefact=None,
                            zone: tzinfo | None = None, subject: str | None = None) -> PlotData:
    """The plot of one series from :func:`aqf.estimate` (called with the same ``start``).

    Parameters
    ----------
    est : :class:`aqf.Estimate`; its filtered curve and daily-mean track are drawn.
    z : (N,) the measurements given to :func:`aqf.estimate`, NaN for missing samples.
    start, interval_minutes : time of z[0] (aware) and the sampling interval.
    theta, std_errors : the identified (lambda, sigma) and their standard errors.
    warnings : messages to print below the caption.
    artefact : (N,) bool, samples flagged as artefacts, optional.
    zone : local clock of the x axis; default start's own offset.
    subject : the subject's name for the title, optional.
    """
    caption = caption_lines(theta, std_errors, est.daily_mean_final, est.daily_mean_final_std,
                            est.amplitude, est.acrophase_clock, "filtered")
    return plot_data(start=start, interval_minutes=interval_minutes, measurements=z, curve=est.curve,
                     daily_mean=est.daily_mean, daily_mean_std=est.daily_mean_std,
                     acrophase_minutes=est.acrophase_minutes if est.acrophase_clock is not None else None,
                     acrophase_clock=est.acrophase_clock,
                     caption=caption, warnings=warnings, artefact=artefact, zone=zone, subject=subject)


def warning_messages(result: Mapping[str, Any]) -> list[str]:
    """The messages of a result document's ``warnings`` ({code, message} items, or plain text)."""
    return [w["message"] if isinstance(w, Mapping) else str(w) for w in result.get("warnings") or []]


def plot_data_from_result(result: Mapping[str, Any], series: Mapping[str, Any], *,
                          zone: tzinfo | None = None) -> PlotData:
    """The plot of one job from its result document and its normalized series.

    The curve is ``circadian.smoothed_curve`` where the result has one, else the filtered
    ``circadian.curve``. With a smoothed curve the daily-mean band is the smoothed value
    ``daily_mean.smoothed_value +- smoothed_std``: in the constant-mean model every sample's
    smoothed daily mean is that one number (x4 has no process noise), so the band is flat.
    """
    text = series["start"]
    start = datetime.fromisoformat(text[:-1] + "+00:00" if text.endswith(("Z", "z")) else text)
    circ, mean = result["circadian"], result["daily_mean"]
    n = len(series["values"])
    smoothed = circ.get("smoothed_curve")
    if smoothed is not None and mean.get("smoothed_value") is not None:
        kind, curve = "smoothed", smoothed
        dm_value, dm_std = mean["smoothed_value"], mean.get("smoothed_std")
        track, track_std = [dm_value] * n, [dm_std] * n
    else:
        kind, curve = "filtered", circ["curve"]
        dm_value, dm_std = mean["value"], mean.get("std")
        track, track_std = mean["track"]["values"], mean["track"]["std"]
    theta = result["theta"]
    se = result.get("std_errors") or {}
    caption = caption_lines((theta["lambda"], theta["sigma"]), (se.get("lambda"), se.get("sigma")),
                            dm_value, dm_std, circ.get("amplitude"), circ.get("acrophase_clock"), kind)
    clock = circ.get("acrophase_clock")
    acrophase = circ.get("acrophase_minutes") if clock is not None else None
    return plot_data(start=start, interval_minutes=float(series["interval_minutes"]), measurements=series["values"],
                     curve=curve, daily_mean=track, daily_mean_std=track_std, acrophase_minutes=acrophase,
                     acrophase_clock=clock,
                     caption=caption, warnings=warning_messages(result), curve_kind=kind,
                     artefact=series.get("artefact"), zone=zone, subject=series.get("subject_id"))

