"""Ingest: uploads (JSON series, CSV, FHIR R4) -> validated regular series in Cel, one per subject.

Every byte of an upload is read by :mod:`aqf.io` (the same readers a notebook uses): grid
placement, interval inference, resampling, size limits, units, artefacts, time zones and
daylight saving. This module only chooses the reader of the media type, hands it the
request's options, turns each :class:`aqf.io.Recording` into the stored payload and each
library error into a problem document named by the request's fields.

:func:`read_series` is the one entry point: it picks the reader from :data:`FORMATS` (a new
input format is one more entry there, no route changes) and returns a :class:`SeriesRead`:
the payloads of the subjects that could be read and, for a multi-subject file, the subjects
that could not, each with its problem. The payload (what the store keeps and the worker
receives) is plain data: :meth:`aqf.io.Recording.summary` (``subject_id, unit, zone, start,
end, interval_minutes, span_minutes, n_samples, n_observed, missing_samples, gaps,
dst_notes, resampled_from, samples_per_slot_max, artefacts, artefact_slots, skipped``) with
``values`` (Cel, None = missing) and ``samples_per_slot`` (None unless resampled).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone, tzinfo
from typing import Any, Callable, Literal

import numpy as np
from pydantic import BaseModel, Field, ValidationError

import aqf.io
from aqf.errors import AqfError, InputErrors
from aqf.io.recording import ReadOptions, build_recording
from aqf.io.timeparse import zone_info

from ..problems import ProblemError, field_error, invalid, pydantic_errors, unsupported_media_type
from ..schemas import SUBJECT_ID_MAX_LENGTH, SeriesCreate
from ..store.sql import values_list

#: Most (field, reason) pairs one problem document lists; its detail gives the full count.
MAX_LISTED = 50
#: Most skipped input items kept on a series record (the count is kept too).
MAX_SKIPPED_KEPT = 50

#: The options that only a CSV upload reads.
CSV_ONLY_OPTIONS = ("time_column", "value_column", "subject_column", "time_format", "unit")


# ----------------------------------------------------------------------------- options
class UploadOptions(BaseModel):
    """How to read an uploaded file: the query parameters, the multipart fields and the
    ``aqf fit`` flags, with the same names."""

    time_column: str = Field(default="time", min_length=1, max_length=200,
                             description="CSV: header of the timestamps (case-insensitive)")
    value_column: str = Field(default="temperature", min_length=1, max_length=200,
                              description="CSV: header of the temperatures")
    subject_column: str | None = Field(
        default=None, min_length=1, max_length=200,
        description="CSV: header of the subject ids (default: a 'subject_id' column if there is one, "
                    "else the file is one series)")
    timezone: str | None = Field(
        default=None, max_length=64,
        description="IANA zone (e.g. Europe/Berlin): required with time_format=local; otherwise the zone "
                    "the series is shown in (default: the UTC offset of its first timestamp)")
    time_format: Literal["rfc3339", "local", "epoch_s", "epoch_ms"] = Field(
        default="rfc3339",
        description="CSV: rfc3339 (with Z or an offset), local (wall time in `timezone`; daylight-saving "
                    "gaps and repeats resolved and reported), epoch_s or epoch_ms (since 1970-01-01Z)")
    unit: str | None = Field(
        default=None, max_length=40,
        description="CSV: Cel or [degF], or a synonym (C, °C, degC, celsius, F, °F, degF); else a 'unit' "
                    "column must give it")
    interval_minutes: float | None = Field(
        default=None, gt=0, allow_inf_nan=False,
        description="the sampling interval tau (inferred from the timestamps when absent; required with "
                    "resample)")
    resample: bool = Field(
        default=False,
        description="average irregular samples onto the grid of interval_minutes (mean of the samples in "
                    "each slot, empty slots missing) instead of refusing them")
    artefacts: Literal["mark", "keep"] = Field(
        default="mark",
        description="mark: probe detachments (below 34 Cel or falling faster than physiology allows) and "
                    "isolated spikes become missing samples; keep: fit every value")

    def read_options(self, tolerance: float, interval_minutes: float | None = None) -> ReadOptions:
        """The library's options (``interval_minutes`` overrides the query's, e.g. from a JSON body)."""
        return ReadOptions(interval_minutes=interval_minutes if interval_minutes is not None else
                           self.interval_minutes, resample=self.resample, artefacts=self.artefacts,
                           tolerance=tolerance)


@dataclass(frozen=True)
class Upload:
    """A body as received: its media type (lower case, no parameters), its bytes, the reading options."""

    media_type: str
    content: bytes
    options: UploadOptions


# ----------------------------------------------------------------------------- what a read gives
@dataclass(frozen=True)
class Rejected:
    """A subject of a multi-subject upload that cannot be used, and why (a 422 problem)."""

    subject_id: str | None
    problem: ProblemError


@dataclass
class SeriesRead:
    """The subjects of an upload: the payloads of the good ones, the problems of the bad ones
    (input order each), and the input items that belong to no series on purpose."""

    payloads: list[dict[str, Any]]
    rejected: list[Rejected] = field(default_factory=list)
    skipped: list[dict[str, str]] = field(default_factory=list)

    def require_some(self) -> None:
        """Raise unless some subject can be used (see :func:`require_usable`)."""
        require_usable(len(self.payloads), self.rejected)


def require_usable(usable: int, rejected: list[Rejected]) -> None:
    """Raise when no subject can be used: the one subject's problem, or one 422 listing every
    bad subject's fields (at most :data:`MAX_LISTED`, the reasons naming the subject)."""
    if usable or not rejected:
        return
    if len(rejected) == 1:
        raise rejected[0].problem
    errors = [field_error(e["field"], f"subject {r.subject_id!r}: {e['reason']}" if r.subject_id else e["reason"])
              for r in rejected for e in r.problem.errors]
    first = rejected[0]
    detail = (f"none of the {len(rejected)} subject(s) can be used; first: subject {first.subject_id!r}: "
              f"{first.problem.detail}")
    raise invalid(errors[:MAX_LISTED], detail=_count_note(detail, len(errors)))


def _count_note(detail: str, count: int) -> str:
    return detail if count <= MAX_LISTED else f"{detail} ({count} problems, the first {MAX_LISTED} listed)"


# ----------------------------------------------------------------------------- errors -> problems
#: Library fields that name the whole file: its syntax (encoding, separator, header) is a 400.
_FILE_FIELDS = ("csv", "fhir")


def _status(e: AqfError) -> int:
    if isinstance(e, InputErrors):
        return 400 if all(reason.startswith("malformed") for _, reason in e.items) else 422
    return 400 if e.field in _FILE_FIELDS and not str(e).startswith("empty series") else 422


def problem_of(e: AqfError, rename: Callable[[str], str] = str) -> ProblemError:
    """The problem document of a library error: every (field, reason), renamed to the request's
    names, at most :data:`MAX_LISTED` listed; the library's summary (with the count) as detail."""
    items = e.items if isinstance(e, InputErrors) else [(e.field or "body", str(e))]
    errors = [field_error(rename(f), r) for f, r in items[:MAX_LISTED]]
    return invalid(errors, detail=_count_note(str(e), len(items)), status=_status(e))


def _prefixer(prefix: str) -> Callable[[str], str]:
    """Library field -> request field of a JSON series under ``prefix`` (``jobs[2].series``)."""
    if not prefix:
        return str
    return lambda f: f if f.startswith(prefix) else f"{prefix}.{f}"


# ----------------------------------------------------------------------------- recordings -> payloads
_CONTROL = re.compile("[\x00-\x1f\x7f]")


def _subject_problem(subject_id: str | None, field_name: str) -> ProblemError | None:
    """A subject id the store cannot keep (too long, control characters), as a 422."""
    if subject_id is None:
        return None
    if len(subject_id) > SUBJECT_ID_MAX_LENGTH:
        return invalid([field_error(field_name, f"subject id longer than {SUBJECT_ID_MAX_LENGTH} characters")])
    if _CONTROL.search(subject_id):
        return invalid([field_error(field_name, "subject id contains control characters")])
    return None


def series_payload(recording: aqf.io.Recording) -> dict[str, Any]:
    """The stored payload of a recording (see the module docstring)."""
    payload = recording.summary()
    skipped = payload["skipped"]
    payload["skipped"] = skipped[:MAX_SKIPPED_KEPT]
    payload["skipped_count"] = len(skipped)
    payload["values"] = values_list(recording.values)
    counts = recording.samples_per_slot
    payload["samples_per_slot"] = None if counts is None else counts.tolist()
    return payload


def _shown_subject_id(subject_id: str | None) -> str | None:
    """A subject id as echoed in a response (an over-long one shortened)."""
    if subject_id is None or len(subject_id) <= SUBJECT_ID_MAX_LENGTH:
        return subject_id
    return subject_id[:SUBJECT_ID_MAX_LENGTH] + "..."


def from_read_result(result: aqf.io.ReadResult, *, subject_field: str) -> SeriesRead:
    """A library read -> payloads and rejected subjects, in the order of the file."""
    out = SeriesRead([], [], [field_error(f, r) for f, r in result.skipped[:MAX_SKIPPED_KEPT]])
    for recording in result.recordings:
        problem = _subject_problem(recording.subject_id, subject_field)
        if problem is None:
            out.payloads.append(series_payload(recording))
        else:
            out.rejected.append(Rejected(_shown_subject_id(recording.subject_id), problem))
    for error in result.errors:
        out.rejected.append(Rejected(_shown_subject_id(error.subject_id), problem_of(error.as_error())))
    return out


# ----------------------------------------------------------------------------- JSON series
def decode_json(content: bytes) -> Any:
    """The JSON document of a body; 400 naming ``body`` when it is not JSON."""
    try:
        return json.loads(content)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise invalid([field_error("body", f"malformed JSON: {e}")], status=400) from None
    except RecursionError:
        raise invalid([field_error("body", "malformed JSON: nested too deeply")], status=400) from None


def _offset_minutes(t: datetime) -> float:
    offset = t.utcoffset()
    return 0.0 if offset is None else offset.total_seconds() / 60.0


def _json_recording(body: SeriesCreate, options: UploadOptions, tolerance: float, p: str) -> aqf.io.Recording:
    """A JSON series (``values`` on a grid, or timestamped ``samples``) through the library's one
    path from samples to a series (grid, limits, units, range, artefacts)."""
    if (body.values is None) == (body.samples is None):
        raise invalid([field_error(f"{p}values", "give exactly one of 'values' (with start and interval_minutes) "
                                   "or 'samples'")])
    unit = aqf.io.ucum_unit(body.unit)
    zone = zone_info(options.timezone) if options.timezone is not None else None
    read_options = options.read_options(tolerance, body.interval_minutes)
    if body.values is not None:
        missing = [field_error(f"{p}{name}", "required with 'values'")
                   for name in ("start", "interval_minutes") if getattr(body, name) is None]
        if missing:
            raise invalid(missing)
        start: datetime = body.start  # type: ignore[assignment]
        n = len(body.values)
        seconds = start.timestamp() + 60.0 * float(body.interval_minutes) * np.arange(n)  # type: ignore[arg-type]
        offsets = np.full(n, _offset_minutes(start))
        raw = np.array([np.nan if v is None else v for v in body.values], dtype=float)
        where = f"{p}values"
        time_names = value_names = lambda i: f"{p}values[{i}]"  # noqa: E731
    else:
        samples = body.samples or []
        seconds = np.array([s.time.timestamp() for s in samples], dtype=float)
        offsets = np.array([_offset_minutes(s.time) for s in samples], dtype=float)
        raw = np.array([np.nan if s.value is None else s.value for s in samples], dtype=float)
        where = f"{p}samples"
        time_names = lambda i: f"{p}samples[{i}].time"  # noqa: E731
        value_names = lambda i: f"{p}samples[{i}].value"  # noqa: E731
    return build_recording(body.subject_id, seconds, offsets, raw, unit, read_options, zone=zone,
                           time_names=time_names, value_names=value_names, where=where)


def normalize_json(body: SeriesCreate, *, tolerance: float, prefix: str = "",
                   options: UploadOptions | None = None) -> dict[str, Any]:
    """One validated JSON series -> its payload (422 naming the request's fields)."""
    p = prefix + "." if prefix else ""
    try:
        recording = _json_recording(body, options or UploadOptions(), tolerance, p)
    except AqfError as e:
        raise problem_of(e, _prefixer(prefix)) from None
    return series_payload(recording)


def parse_series_json(data: Any, *, tolerance: float, prefix: str = "",
                      options: UploadOptions | None = None) -> dict[str, Any]:
    """Decoded JSON data of one series -> its payload (422 naming the field on bad input)."""
    try:
        body = SeriesCreate.model_validate(data)
    except ValidationError as e:
        raise invalid(pydantic_errors(e.errors(), prefix)) from None
    return normalize_json(body, tolerance=tolerance, prefix=prefix, options=options)


# ----------------------------------------------------------------------------- the formats
def _only_csv_options(options: UploadOptions, format_name: str) -> None:
    given = [name for name in CSV_ONLY_OPTIONS if name in options.model_fields_set]
    if given:
        raise invalid([field_error(name, f"applies to CSV uploads only, not to {format_name}") for name in given])


def _read_json(upload: Upload, tolerance: float) -> SeriesRead:
    _only_csv_options(upload.options, "a JSON series")
    return SeriesRead([parse_series_json(decode_json(upload.content), tolerance=tolerance,
                                         options=upload.options)])


def _read_csv(upload: Upload, tolerance: float) -> SeriesRead:
    o = upload.options
    try:
        result = aqf.io.read_csv(upload.content, time_column=o.time_column, value_column=o.value_column,
                                 subject_column=o.subject_column, unit=o.unit, timezone=o.timezone,
                                 time_format=o.time_format, interval_minutes=o.interval_minutes,
                                 resample=o.resample, artefacts=o.artefacts, tolerance=tolerance)
    except AqfError as e:
        raise problem_of(e) from None
    return from_read_result(result, subject_field=o.subject_column or "subject_id")


def _read_fhir(upload: Upload, tolerance: float) -> SeriesRead:
    o = upload.options
    _only_csv_options(o, "FHIR")
    try:
        result = aqf.io.read_fhir(upload.content, timezone=o.timezone, interval_minutes=o.interval_minutes,
                                  resample=o.resample, artefacts=o.artefacts, tolerance=tolerance)
    except AqfError as e:
        raise problem_of(e) from None
    return from_read_result(result, subject_field="subject.reference")


@dataclass(frozen=True)
class SeriesFormat:
    """One input format: the media types it is sent as (the first is documented) and its reader."""

    media_types: tuple[str, ...]
    read: Callable[[Upload, float], SeriesRead]
    schema: dict[str, Any]
    """The OpenAPI schema of the body."""


JSON_FORMAT = SeriesFormat(("application/json",), _read_json, {"$ref": "#/components/schemas/SeriesCreate"})
# not text/plain: a browser form may send it cross-origin without a preflight
CSV_FORMAT = SeriesFormat(("text/csv", "application/csv"), _read_csv, {"type": "string", "description": (
    "A header line and one row per sample; separator ',', ';' or tab and decimal commas detected; UTF-8 "
    "(with or without BOM) or UTF-16 with BOM. Columns named by time_column (default 'time'), "
    "value_column ('temperature'), subject_column (default 'subject_id' when present: one series per "
    "subject) and an optional 'unit' column; times as time_format says.")})
FHIR_FORMAT = SeriesFormat(("application/fhir+json",), _read_fhir, {"type": "object", "description": (
    "HL7 FHIR R4: a Bundle (batch, transaction, collection, searchset) or one Observation of body "
    "temperature (LOINC 8310-5 and the vital-signs body-temperature codes), valueQuantity in Cel or "
    "[degF] or valueSampledData, effectiveDateTime/Instant/Period; dataAbsentReason is a missing "
    "sample, status entered-in-error/cancelled skipped. One series per subject.reference (kept as an "
    "opaque subject id)."), "required": ["resourceType"], "properties": {
        "resourceType": {"type": "string", "enum": ["Bundle", "Observation"]}}})
#: Every input format, in the order the API documents them.
FORMATS: tuple[SeriesFormat, ...] = (JSON_FORMAT, CSV_FORMAT, FHIR_FORMAT)


def format_of(media_type: str) -> SeriesFormat | None:
    """The format of a media type; any other ``+json`` type is read as the JSON series document."""
    for fmt in FORMATS:
        if media_type in fmt.media_types:
            return fmt
    return JSON_FORMAT if media_type.endswith("+json") else None


def accepted_media_types(*more: str) -> str:
    """``"application/json, text/csv or ..."``: the documented media types (and ``more``), for a 415."""
    names = [f.media_types[0] for f in FORMATS] + list(more)
    return ", ".join(names[:-1]) + " or " + names[-1]


def read_series(upload: Upload, *, tolerance: float) -> SeriesRead:
    """The subjects of an upload (payloads and rejected ones); 415 for an unknown media type,
    400/422 for a file that cannot be read at all."""
    fmt = format_of(upload.media_type)
    if fmt is None:
        raise unsupported_media_type(upload.media_type, accepted_media_types())
    return fmt.read(upload, tolerance)


# ----------------------------------------------------------------------------- the series' clock
def series_zone(series: dict[str, Any]) -> tzinfo:
    """The zone of a stored series: its IANA zone, else the fixed UTC offset of its start."""
    label = series.get("zone")
    if label and label[0] not in "+-":
        return zone_info(label)
    return datetime.fromisoformat(series["start"]).tzinfo or timezone.utc


def series_times(series: dict[str, Any]) -> tuple[datetime, list[str], list[str]]:
    """The start (in the series' zone) and the RFC 3339 times of every slot, local (with the
    offset in force then) and UTC."""
    zone = series_zone(series)
    start_utc = datetime.fromisoformat(series["start"]).astimezone(timezone.utc)
    step = timedelta(minutes=float(series["interval_minutes"]))
    utc = [start_utc + step * k for k in range(len(series["values"]))]
    return start_utc.astimezone(zone), [t.astimezone(zone).isoformat() for t in utc], [t.isoformat() for t in utc]
