"""Ingest: uploads (JSON values, JSON samples, CSV) -> validated regular series in Cel.

:func:`read_series` is the one entry point: it picks the reader of the upload's media type
from :data:`FORMATS` (a new input format is one more entry there, no route changes) and
returns the normalized payloads, one per subject. The normalized payload (what the store
keeps and the worker receives) is plain data::

    {"subject_id", "unit", "start" (RFC 3339, original offset kept), "interval_minutes",
     "values" (Cel, None = missing), "n_samples", "n_observed", "missing_samples", "gaps",
     "span_minutes", "end"}
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any, Callable

from pydantic import BaseModel, Field, ValidationError

from ..problems import field_error, invalid, pydantic_errors, unsupported_media_type
from ..schemas import SeriesCreate

PHYSIOLOGICAL_RANGE_CEL = (25.0, 45.0)
MAX_GRID = 2_000_000  # samples; guards against absurd gaps expanding into a huge grid
UNITS = ("Cel", "[degF]")


def to_celsius(value: float, unit: str) -> float:
    if unit == "Cel":
        return float(value)
    if unit == "[degF]":
        return (float(value) - 32.0) * 5.0 / 9.0
    raise ValueError(unit)  # pragma: no cover - validated before


def format_time(t: datetime) -> str:
    return t.isoformat()


def parse_time(text: str) -> datetime:
    """RFC 3339 (a ``Z`` or an offset is required)."""
    s = text.strip()
    t = datetime.fromisoformat(s[:-1] + "+00:00" if s.endswith(("Z", "z")) else s)
    if t.tzinfo is None or t.utcoffset() is None:
        raise ValueError("no UTC offset (RFC 3339 needs 'Z' or '+hh:mm')")
    return t


def _check_values(values_cel: list[float | None], raw: list[float | None], unit: str, fields: list[str]) -> None:
    lo, hi = PHYSIOLOGICAL_RANGE_CEL
    errors = []
    for v, r, f in zip(values_cel, raw, fields):
        if v is None:
            continue
        if not (lo <= v <= hi):
            conv = "" if unit == "Cel" else f" ({r:g} {unit} = {v:.2f} Cel)"
            errors.append(field_error(f, f"{v:.2f} Cel{conv} is outside the physiological range {lo:g}-{hi:g} Cel"))
    if errors:
        raise invalid(errors[:50], detail=f"{len(errors)} value(s) outside {lo:g}-{hi:g} Cel; first: "
                      f"{errors[0]['field']}: {errors[0]['reason']}")


def _summary(subject_id: str | None, unit: str, start: datetime, interval: float,
             values: list[float | None]) -> dict[str, Any]:
    n = len(values)
    missing = sum(v is None for v in values)
    gaps = 0
    prev_missing = False
    for v in values:
        if v is None and not prev_missing:
            gaps += 1
        prev_missing = v is None
    span = interval * (n - 1)
    return {
        "subject_id": subject_id,
        "unit": unit,
        "start": format_time(start),
        "end": format_time(start + timedelta(minutes=span)),
        "interval_minutes": float(interval),
        "span_minutes": float(span),
        "values": values,
        "n_samples": n,
        "n_observed": n - missing,
        "missing_samples": missing,
        "gaps": gaps,
    }


def grid_from_samples(
    times: list[datetime],
    raw_values: list[float | None],
    *,
    unit: str,
    subject_id: str | None,
    interval: float | None,
    tolerance: float,
    time_fields: list[str],
    value_fields: list[str],
    where: str,
) -> dict[str, Any]:
    """Place timestamped samples on the regular grid; gaps of whole intervals become missing."""
    n = len(times)
    if n == 0:
        raise invalid([field_error(where, "empty series: no sample")])
    errors = []
    for i in range(1, n):
        if times[i] == times[i - 1]:
            errors.append(field_error(time_fields[i], f"duplicate timestamp (same as {time_fields[i - 1]})"))
        elif times[i] < times[i - 1]:
            errors.append(field_error(time_fields[i], f"timestamps not increasing: earlier than {time_fields[i - 1]}"))
    if errors:
        raise invalid(errors[:50], detail=f"{len(errors)} non-monotonic or duplicate timestamp(s); first: "
                      f"{errors[0]['field']}: {errors[0]['reason']}")
    offsets = [(t - times[0]).total_seconds() / 60.0 for t in times]
    origin = 0.0
    if interval is None:
        if n < 2:
            raise invalid([field_error("interval_minutes", "cannot infer the interval from one sample; give it")])
        interval, origin, slots = _infer_grid(offsets, tolerance)
    else:
        slots = [round(off / interval) for off in offsets]
    tol = tolerance * interval
    off_grid = []
    for i, (off, k) in enumerate(zip(offsets, slots)):
        if abs(off - origin - k * interval) > tol:
            prev = offsets[i - 1] if i else 0.0
            off_grid.append(field_error(
                time_fields[i],
                f"{off - prev:.3g} min after the previous sample: not a whole multiple of the "
                f"{interval:g} min interval (tolerance {tol:.3g} min)"))
    if off_grid:
        raise invalid(off_grid[:50], detail=(
            f"irregular sampling: {len(off_grid)} of {n} timestamps are off the regular {interval:g} min grid "
            f"by more than {tol:.3g} min; first: {off_grid[0]['field']}: {off_grid[0]['reason']}"))
    for i in range(1, n):
        if slots[i] == slots[i - 1]:
            errors.append(field_error(time_fields[i], f"falls on the same {interval:g} min slot as {time_fields[i - 1]}"))
    if errors:
        raise invalid(errors[:50])
    size = slots[-1] + 1
    if size > MAX_GRID:
        raise invalid([field_error(where, f"the samples span {size} intervals of {interval:g} min (max {MAX_GRID})")])
    cel = [None if v is None else to_celsius(v, unit) for v in raw_values]
    _check_values(cel, raw_values, unit, value_fields)
    grid: list[float | None] = [None] * size
    for k, v in zip(slots, cel):
        grid[k] = v
    if all(v is None for v in grid):
        raise invalid([field_error(where, "empty series: every value is missing")])
    return _summary(subject_id, unit, times[0], interval, grid)


def _infer_grid(offsets: list[float], tolerance: float) -> tuple[float, float, list[int]]:
    """The interval, the grid origin and the slot of every sample, from the timestamps alone.

    A first interval from the differences that are whole multiples of their median; slots
    counted from the last on-grid sample; then the interval and origin are the least-squares
    line through (slot, time) of the on-grid samples. Off-grid samples are left for the caller
    to report.
    """
    steps = [b - a for a, b in zip(offsets, offsets[1:])]
    median = sorted(steps)[len(steps) // 2]
    used = []  # first estimate: the differences that are 1-3 times the median (long gaps are placed below)
    for d in steps:
        m = round(d / median)
        if 1 <= m <= 3 and abs(d - m * median) <= tolerance * median:
            used.append((d, m))
    count = float(sum(m for _, m in used))
    interval = sum(d for d, _ in used) / count if count else median
    # devices sample at round intervals: take the roundest value the estimate cannot tell apart
    # (3 standard errors), so that long gaps still land on the right slot despite jitter
    if len(used) >= 3:
        res = [d - m * interval for d, m in used]
        sd = math.sqrt(sum(r * r for r in res) / (len(res) - 1))
        uncertainty = 3.0 * sd * math.sqrt(len(res)) / count
    else:
        uncertainty = tolerance * interval
    for unit in (1.0, 1.0 / 6.0, 1.0 / 60.0):  # whole minutes, 10 s, whole seconds
        nice = round(interval / unit) * unit
        if nice > 0 and abs(nice - interval) <= uncertainty:
            interval = nice
            break
    # slots relative to the last on-grid sample: jitter does not accumulate, and an off-grid
    # sample does not shift the ones after it
    slots, regular = [0], [0]
    anchor = 0
    for i in range(1, len(offsets)):
        d = offsets[i] - offsets[anchor]
        m = max(1, round(d / interval))
        slots.append(slots[anchor] + m)
        if abs(d - m * interval) <= tolerance * interval:
            regular.append(i)
            anchor = i
    origin = 0.0
    if len(regular) >= 2 and slots[regular[-1]] > 0:
        ks = [slots[i] for i in regular]
        ts = [offsets[i] for i in regular]
        km, tm = sum(ks) / len(ks), sum(ts) / len(ts)
        var = sum((k - km) ** 2 for k in ks)
        if var > 0:
            interval = sum((k - km) * (t - tm) for k, t in zip(ks, ts)) / var
            origin = tm - interval * km
    # report a round value when that moves no sample by more than a quarter of the tolerance
    for unit in (1.0, 1.0 / 6.0, 1.0 / 60.0, 1.0 / 60000.0):  # minutes, 10 s, seconds, milliseconds
        nice = round(interval / unit) * unit
        if nice > 0 and abs(nice - interval) * max(slots[-1], 1) <= 0.25 * tolerance * interval:
            return nice, origin, slots
    return round(interval * 60000.0) / 60000.0, origin, slots


def normalize_json(body: SeriesCreate, *, tolerance: float, prefix: str = "") -> dict[str, Any]:
    """One validated JSON series (``values`` on a grid, or timestamped ``samples``) -> its payload."""
    p = prefix + "." if prefix else ""
    if (body.values is None) == (body.samples is None):
        raise invalid([field_error(f"{p}values", "give exactly one of 'values' (with start and interval_minutes) "
                                   "or 'samples'")])
    if body.values is not None:
        errors = []
        if body.start is None:
            errors.append(field_error(f"{p}start", "required with 'values'"))
        if body.interval_minutes is None:
            errors.append(field_error(f"{p}interval_minutes", "required with 'values'"))
        if errors:
            raise invalid(errors)
        if len(body.values) == 0:
            raise invalid([field_error(f"{p}values", "empty series: no value")])
        if len(body.values) > MAX_GRID:
            raise invalid([field_error(f"{p}values", f"more than {MAX_GRID} values")])
        cel = [None if v is None else to_celsius(v, body.unit) for v in body.values]
        _check_values(cel, body.values, body.unit, [f"{p}values[{i}]" for i in range(len(cel))])
        if all(v is None for v in cel):
            raise invalid([field_error(f"{p}values", "empty series: every value is null")])
        return _summary(body.subject_id, body.unit, body.start, float(body.interval_minutes), cel)
    samples = body.samples or []
    return grid_from_samples(
        [s.time for s in samples],
        [s.value for s in samples],
        unit=body.unit,
        subject_id=body.subject_id,
        interval=body.interval_minutes,
        tolerance=tolerance,
        time_fields=[f"{p}samples[{i}].time" for i in range(len(samples))],
        value_fields=[f"{p}samples[{i}].value" for i in range(len(samples))],
        where=f"{p}samples",
    )


def parse_series_json(data: Any, *, tolerance: float, prefix: str = "") -> dict[str, Any]:
    """Decoded JSON data of one series -> its payload (422 naming the field on bad input)."""
    try:
        body = SeriesCreate.model_validate(data)
    except ValidationError as e:
        raise invalid(pydantic_errors(e.errors(), prefix)) from None
    return normalize_json(body, tolerance=tolerance, prefix=prefix)


def parse_series_csv(
    text: str, *, unit: str | None, interval: float | None, tolerance: float
) -> list[dict[str, Any]]:
    """CSV with columns ``time, temperature`` and optional ``subject_id``, ``unit``.

    One series per subject (in order of first appearance). Missing temperature cells are
    missing samples. Fields in errors are named ``line N.column``.
    """
    if unit is not None and unit not in UNITS:
        raise invalid([field_error("unit", f"unknown unit {unit!r}; use 'Cel' or '[degF]'")])
    if text.startswith("\ufeff"):
        text = text[1:]
    try:
        rows = list(csv.reader(io.StringIO(text)))
    except csv.Error as e:
        raise invalid([field_error("csv", f"malformed CSV: {e}")], status=400) from None
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise invalid([field_error("csv", "empty CSV: no header and no rows")], status=400)
    header = [h.strip().lower() for h in rows[0]]
    for col in ("time", "temperature"):
        if col not in header:
            raise invalid([field_error(f"csv.{col}", f"malformed CSV: the header has no {col!r} column "
                                       f"(found {', '.join(header) or 'nothing'})")], status=400)
    if len(set(header)) != len(header):
        raise invalid([field_error("csv", "malformed CSV: duplicate column names in the header")], status=400)
    ti, vi = header.index("time"), header.index("temperature")
    si = header.index("subject_id") if "subject_id" in header else None
    ui = header.index("unit") if "unit" in header else None
    if len(rows) == 1:
        raise invalid([field_error("csv", "empty series: the CSV has a header but no rows")])
    groups: dict[str | None, dict[str, list]] = {}
    errors = []
    for line_no, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            errors.append(field_error(f"line {line_no}", f"malformed CSV: {len(row)} cells, the header has {len(header)}"))
            continue
        subject = row[si].strip() or None if si is not None else None
        g = groups.setdefault(subject, {"times": [], "values": [], "tf": [], "vf": [], "units": set()})
        try:
            t = parse_time(row[ti])
        except ValueError as e:
            errors.append(field_error(f"line {line_no}.time", f"not an RFC 3339 time ({e})"))
            continue
        cell = row[vi].strip()
        if cell == "" or cell.lower() in ("null", "na"):
            v = None
        else:
            try:
                v = float(cell)
            except ValueError:
                errors.append(field_error(f"line {line_no}.temperature", "not a number"))
                continue
            if not math.isfinite(v):
                errors.append(field_error(f"line {line_no}.temperature", "NaN or infinite value"))
                continue
        if ui is not None:
            g["units"].add(row[ui].strip())
        g["times"].append(t)
        g["values"].append(v)
        g["tf"].append(f"line {line_no}.time")
        g["vf"].append(f"line {line_no}.temperature")
    if errors:
        status = 400 if all("malformed" in e["reason"] for e in errors) else 422
        raise invalid(errors[:50], status=status, detail=f"{len(errors)} bad CSV row(s); first: "
                      f"{errors[0]['field']}: {errors[0]['reason']}")
    out = []
    for subject, g in groups.items():
        u = unit
        if g["units"]:
            if len(g["units"]) > 1:
                raise invalid([field_error("csv.unit", f"several units for one subject: {sorted(g['units'])}")])
            (cu,) = g["units"]
            if cu not in UNITS:
                raise invalid([field_error("csv.unit", f"unknown unit {cu!r}; use 'Cel' or '[degF]'")])
            if u is not None and u != cu:
                raise invalid([field_error("unit", f"query unit {u!r} contradicts the CSV unit column {cu!r}")])
            u = cu
        if u is None:
            raise invalid([field_error("unit", "unit missing: pass ?unit=Cel or ?unit=[degF] (or a 'unit' column)")])
        out.append(grid_from_samples(
            g["times"], g["values"], unit=u, subject_id=subject, interval=interval, tolerance=tolerance,
            time_fields=g["tf"], value_fields=g["vf"], where="csv",
        ))
    return out


# ----------------------------------------------------------------------------- uploads
class UploadOptions(BaseModel):
    """How to read an uploaded file (query parameters, multipart fields and CLI flags alike)."""

    unit: str | None = Field(default=None, description="unit of a CSV upload: Cel or [degF]")
    interval_minutes: float | None = Field(
        default=None, gt=0, allow_inf_nan=False,
        description="CSV: the sampling interval (inferred from the timestamps when absent)")


@dataclass(frozen=True)
class Upload:
    """A body as received: its media type (lower case, no parameters), its bytes, the reading options."""

    media_type: str
    content: bytes
    options: UploadOptions


def decode_json(content: bytes) -> Any:
    """The JSON document of a body; 400 naming ``body`` when it is not JSON."""
    try:
        return json.loads(content)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise invalid([field_error("body", f"malformed JSON: {e}")], status=400) from None


def decode_csv_text(content: bytes) -> str:
    """The text of a CSV body; 400 when it is not UTF-8."""
    try:
        return content.decode("utf-8")
    except UnicodeDecodeError:
        raise invalid([field_error("csv", "malformed CSV: not UTF-8 text")], status=400) from None


def _read_json(upload: Upload, tolerance: float) -> list[dict[str, Any]]:
    return [parse_series_json(decode_json(upload.content), tolerance=tolerance)]


def _read_csv(upload: Upload, tolerance: float) -> list[dict[str, Any]]:
    return parse_series_csv(decode_csv_text(upload.content), unit=upload.options.unit,
                            interval=upload.options.interval_minutes, tolerance=tolerance)


@dataclass(frozen=True)
class SeriesFormat:
    """One input format: the media types it is sent as (the first is documented) and its reader."""

    media_types: tuple[str, ...]
    read: Callable[[Upload, float], list[dict[str, Any]]]
    schema: dict[str, Any]
    """The OpenAPI schema of the body."""


JSON_FORMAT = SeriesFormat(("application/json",), _read_json, {"$ref": "#/components/schemas/SeriesCreate"})
CSV_FORMAT = SeriesFormat(("text/csv", "application/csv", "text/plain"), _read_csv, {"type": "string", "description": (
    "columns time (RFC 3339), temperature, optional subject_id and unit; one series per subject")})
#: Every input format, in the order the API documents them.
FORMATS: tuple[SeriesFormat, ...] = (JSON_FORMAT, CSV_FORMAT)


def format_of(media_type: str) -> SeriesFormat | None:
    """The format of a media type; any other ``+json`` type is read as the JSON series document."""
    for fmt in FORMATS:
        if media_type in fmt.media_types:
            return fmt
    return JSON_FORMAT if media_type.endswith("+json") else None


def accepted_media_types(*more: str) -> str:
    """``"application/json or text/csv"``: the documented media types (and ``more``), for a 415."""
    names = [f.media_types[0] for f in FORMATS] + list(more)
    return ", ".join(names[:-1]) + " or " + names[-1]


def read_series(upload: Upload, *, tolerance: float) -> list[dict[str, Any]]:
    """The normalized payloads of an upload, one per subject; 415 for an unknown media type."""
    fmt = format_of(upload.media_type)
    if fmt is None:
        raise unsupported_media_type(upload.media_type, accepted_media_types())
    return fmt.read(upload, tolerance)
