"""HL7 FHIR R4 JSON: body-temperature Observations -> one series per patient.

Read with the standard ``json`` module into plain dicts and checked here, element by
element, with the path of every offending element (``entry[3].resource.valueQuantity.code``).
A maintained model library was measured for the job: ``fhir.resources`` 8.3.0 (pydantic 2;
its R4B models, as it has no R4 package for pydantic 2) takes 25.5 s of CPU to validate a
100 000-Observation collection Bundle (``Bundle.model_validate_json``), this reader 3.2 s
of which ``json.loads`` is 1.6 s (same machine, same Bundle): eight times slower for a
cohort upload, and two more dependencies, so the plain-dict reader is kept.

What is read
------------
* A ``Bundle`` of type batch, transaction, collection or searchset, or one ``Observation``.
  Entries that are not Observations (a searchset's included Patients) or not body
  temperatures are skipped and counted in ``ReadResult.skipped``.
* Body temperature: a ``code.coding`` with system ``http://loinc.org`` and a code of the
  vital-signs body-temperature value set (:data:`BODY_TEMPERATURE_LOINC`; 8310-5 is the
  code the R4 vital-signs profile requires).
* ``status`` entered-in-error or cancelled: skipped, counted in the series' ``skipped``.
* Time: ``effectiveDateTime`` or ``effectiveInstant``; or ``effectivePeriod``: its midpoint
  when it has a start and an end (a reading averaged over the period describes its middle),
  else its start. A full date-time with an offset is required.
* Value: ``valueQuantity`` with UCUM code ``Cel`` or ``[degF]`` (or a unit synonym when the
  code is absent); ``dataAbsentReason`` instead of a value is a missing sample;
  ``valueSampledData``: sample i at effective time + i * ``period`` ms, value
  ``origin.value + factor * data_i``, and the codes ``E`` (error), ``L`` (below the lower
  limit), ``U`` (above the upper limit) are missing.
* Patient: ``subject.reference``, kept as an opaque subject id (never resolved, never logged).
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np

from ..errors import InputError, InputErrors
from .artefacts import ArtefactRules
from .grid import DEFAULT_TOLERANCE, MAX_SLOT_RATIO, MAX_SLOTS
from .recording import ReadOptions, ReadResult, build_recording, read_subjects
from .source import read_text
from .timeparse import parse_times, zone_info
from .units import ucum_unit

__all__ = ["read_fhir", "BODY_TEMPERATURE_LOINC"]

LOINC = "http://loinc.org"
UCUM = "http://unitsofmeasure.org"

#: LOINC codes of the FHIR vital-signs body-temperature value set (observation-vitalsign-bodytemp:
#: component "Body temperature", property Temp, point in time, patient, quantitative), as the
#: HL7 validator expands it. 8310-5 is the generic body temperature, the others name a site
#: (8331-1 oral, 8332-9 rectal, 8333-7 tympanic membrane, 8328-7 axillary, 8329-5 core, ...).
BODY_TEMPERATURE_LOINC = frozenset({
    "8310-5", "8309-7", "8328-7", "8329-5", "8330-3", "8331-1", "8332-9", "8333-7", "8334-5",
    "60834-9", "60835-6", "60836-4", "60838-0", "60955-2", "61009-7", "75539-7", "75987-8",
    "76010-8", "76011-6", "76278-1", "91371-5", "98657-0", "98663-8",
})

BUNDLE_TYPES = ("batch", "transaction", "collection", "searchset")
OBSERVATION_STATUSES = ("registered", "preliminary", "final", "amended", "corrected", "cancelled",
                        "entered-in-error", "unknown")
SKIPPED_STATUSES = ("entered-in-error", "cancelled")


class _Subject:
    """Samples of one patient as they are collected."""

    __slots__ = ("times", "time_fields", "values", "value_fields", "offsets_ms", "units", "problems", "skipped")

    def __init__(self):
        self.times: list[str] = []       # effective time text of each sample's Observation
        self.offsets_ms: list[float] = []  # sampled data: ms after that time; else the period's half
        self.time_fields: list[str] = []
        self.values: list[float] = []    # Cel, NaN missing
        self.value_fields: list[str] = []
        self.units: set = set()
        self.problems: list = []
        self.skipped: list = []


def _load(source):
    if isinstance(source, dict):
        return source
    text = read_text(source, field="fhir")
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"not JSON: {e.msg} at line {e.lineno} column {e.colno}", field="fhir") from None
    except RecursionError:
        raise InputError("JSON nested too deeply", field="fhir") from None


def _is_body_temperature(resource) -> bool:
    code = resource.get("code")
    codings = code.get("coding") if isinstance(code, dict) else None
    if not isinstance(codings, list):
        return False
    return any(isinstance(c, dict) and c.get("system") == LOINC and c.get("code") in BODY_TEMPERATURE_LOINC
               for c in codings)


def _unit_of(quantity: dict, path: str, problems: list) -> str | None:
    code, system, unit = quantity.get("code"), quantity.get("system"), quantity.get("unit")
    if code is not None:
        if system not in (None, UCUM):
            problems.append((f"{path}.system", f"unit system {system!r} is not UCUM ({UCUM})"))
            return None
        if code in ("Cel", "[degF]"):
            return code
        problems.append((f"{path}.code", f"unit {code!r} is not a body-temperature UCUM unit ('Cel' or '[degF]')"))
        return None
    if isinstance(unit, str):
        try:
            return ucum_unit(unit)
        except InputError as e:
            problems.append((f"{path}.unit", str(e)))
            return None
    problems.append((f"{path}.code", "no unit: give code 'Cel' or '[degF]'"))
    return None


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _to_cel(value: float, unit: str) -> float:
    return value if unit == "Cel" else (value - 32.0) * (5.0 / 9.0)


def _effective(resource: dict, path: str, problems: list):
    """(start text, end text or None, field) of the Observation's effective time, or None."""
    if "effectiveDateTime" in resource or "effectiveInstant" in resource:
        key = "effectiveDateTime" if "effectiveDateTime" in resource else "effectiveInstant"
        text = resource[key]
        if isinstance(text, str):
            return text, None, f"{path}.{key}"
        problems.append((f"{path}.{key}", "not a string"))
        return None
    period = resource.get("effectivePeriod")
    if isinstance(period, dict) and isinstance(period.get("start"), str):
        start, end = period["start"], period.get("end")
        return start, end if isinstance(end, str) else None, f"{path}.effectivePeriod.start"
    problems.append((f"{path}.effective[x]", "no effectiveDateTime, effectiveInstant or effectivePeriod.start"))
    return None


def _sampled(data: dict, path: str, problems: list):
    """(offsets in ms, values in Cel, unit) of a valueSampledData, or None."""
    origin = data.get("origin")
    if not isinstance(origin, dict) or not _number(origin.get("value")):
        problems.append((f"{path}.origin.value", "required: a number"))
        return None
    unit = _unit_of(origin, f"{path}.origin", problems)
    period, factor = data.get("period"), data.get("factor", 1.0)
    if not _number(period) or period <= 0:
        problems.append((f"{path}.period", "required: a positive number of milliseconds"))
        return None
    if not _number(factor):
        problems.append((f"{path}.factor", "not a number"))
        return None
    if data.get("dimensions", 1) != 1:
        problems.append((f"{path}.dimensions", "only one dimension (one temperature per time) is read"))
        return None
    text = data.get("data")
    if not isinstance(text, str):
        problems.append((f"{path}.data", "required: space-separated decimals or E/L/U"))
        return None
    if unit is None:
        return None
    tokens = text.split()
    raw = np.full(len(tokens), np.nan)
    for k, tok in enumerate(tokens):
        if tok in ("E", "L", "U"):
            continue
        try:
            raw[k] = origin["value"] + factor * float(tok)
        except ValueError:
            problems.append((f"{path}.data", f"item {k}: {tok!r} is not a decimal or E/L/U"))
            return None
    return np.arange(len(tokens)) * float(period), _to_cel(raw, unit), unit


def _observation(resource: dict, path: str, subject: _Subject):
    problems: list = []
    status = resource.get("status")
    if status in SKIPPED_STATUSES:
        subject.skipped.append((f"{path}.status", f"status {status}"))
        return
    if status not in OBSERVATION_STATUSES:
        problems.append((f"{path}.status", f"not an Observation status: {status!r}"))
    eff = _effective(resource, path, problems)
    quantity, sampled = resource.get("valueQuantity"), resource.get("valueSampledData")
    samples = None
    if isinstance(sampled, dict):
        samples = _sampled(sampled, f"{path}.valueSampledData", problems)
    elif isinstance(quantity, dict):
        value = quantity.get("value")
        unit = _unit_of(quantity, f"{path}.valueQuantity", problems)
        if not _number(value):
            problems.append((f"{path}.valueQuantity.value", "required: a finite number"))
        elif unit is not None:
            samples = (np.zeros(1), np.array([_to_cel(float(value), unit)]), unit)
    elif "dataAbsentReason" in resource:
        samples = (np.zeros(1), np.array([np.nan]), None)
    else:
        problems.append((f"{path}.value[x]", "no valueQuantity, valueSampledData or dataAbsentReason"))
    if problems or eff is None or samples is None:
        subject.problems.extend(problems)
        return
    text, end, time_field = eff
    offsets_ms, cel, unit = samples
    if unit is not None:
        subject.units.add(unit)
    for k in range(len(cel)):
        subject.times.append(text if end is None else f"{text}\x00{end}")
        subject.offsets_ms.append(float(offsets_ms[k]))
        subject.time_fields.append(time_field)
        subject.values.append(float(cel[k]))
        subject.value_fields.append(f"{path}.valueSampledData.data[{k}]" if len(cel) > 1 or isinstance(sampled, dict)
                                    else f"{path}.valueQuantity.value")


def _entries(doc, skipped: list):
    if not isinstance(doc, dict):
        raise InputError("a FHIR resource must be a JSON object", field="fhir")
    kind = doc.get("resourceType")
    if kind == "Observation":
        return [("resource", doc)]
    if kind != "Bundle":
        raise InputError(f"expected a Bundle or an Observation, got resourceType {kind!r}", field="resourceType")
    if doc.get("type") not in BUNDLE_TYPES:
        raise InputError(f"Bundle type {doc.get('type')!r} is not read; use {', '.join(BUNDLE_TYPES)}", field="type")
    entries = doc.get("entry", [])
    if not isinstance(entries, list):
        raise InputError("Bundle.entry must be an array", field="entry")
    out = []
    for i, entry in enumerate(entries):
        resource = entry.get("resource") if isinstance(entry, dict) else None
        if not isinstance(resource, dict):
            out.append((f"entry[{i}].resource", None))
        elif resource.get("resourceType") != "Observation":
            skipped.append((f"entry[{i}]", f"not an Observation ({resource.get('resourceType')!r})"))
        else:
            out.append((f"entry[{i}].resource", resource))
    return out


def _subject_times(subject: _Subject):
    """Sample times in seconds since the epoch, their offsets, and the time problems."""
    starts, ends = [], []
    for t in subject.times:
        a, _, b = t.partition("\x00")
        starts.append(a)
        ends.append(b)
    parsed = parse_times(starts, "rfc3339")
    seconds = parsed.seconds + np.asarray(subject.offsets_ms) / 1000.0
    problems = [(subject.time_fields[i], f"{starts[i]!r} is not a FHIR dateTime with a time of day and a UTC offset")
                for i, reason in parsed.bad]
    with_end = [i for i, b in enumerate(ends) if b]
    if with_end:
        parsed_end = parse_times([ends[i] for i in with_end], "rfc3339")
        for j, i in enumerate(with_end):
            if np.isnan(parsed_end.seconds[j]):
                problems.append((subject.time_fields[i].replace(".start", ".end"), parsed_end.bad[0][1]
                                 if parsed_end.bad else "not a date-time"))
            elif parsed_end.seconds[j] < parsed.seconds[i]:
                problems.append((subject.time_fields[i].replace(".start", ".end"), "ends before its start"))
            else:
                seconds[i] = 0.5 * (parsed.seconds[i] + parsed_end.seconds[j])
    return seconds, parsed.offset_minutes, problems


def read_fhir(source, *, timezone: str | None = None, interval_minutes: float | None = None,
              resample: bool = False, artefacts: str = "mark", artefact_rules: ArtefactRules | None = None,
              tolerance: float = DEFAULT_TOLERANCE, max_slots: int = MAX_SLOTS,
              max_slot_ratio: float = MAX_SLOT_RATIO) -> ReadResult:
    """Read FHIR R4 body-temperature Observations into one regular series per patient.

    Parameters
    ----------
    source : path, bytes, str, file object or dict
        A Bundle (batch, transaction, collection, searchset) or one Observation, as JSON
        (UTF-8 or UTF-16 with BOM) or as the parsed dict.
    timezone : str, optional
        IANA zone the series are shown in (default: the offset of the first sample).
    interval_minutes, resample, artefacts, artefact_rules, tolerance, max_slots, max_slot_ratio
        As for :func:`aqf.io.read_csv`. Observations have no order: they are sorted by time.

    Returns
    -------
    ReadResult
        One Recording per patient (order of first appearance); one SubjectError per patient
        whose entries are invalid, listing every offending entry by index and path; skipped
        entries (not Observations, not body temperatures).

    Raises
    ------
    InputError
        Not JSON, not a Bundle or Observation, an unread Bundle type.
    """
    options = ReadOptions(interval_minutes, resample, artefacts, artefact_rules or ArtefactRules(), tolerance,
                          max_slots, max_slot_ratio)
    zone = zone_info(timezone) if timezone is not None else None
    skipped: list = []
    subjects: dict = {}
    for path, resource in _entries(_load(source), skipped):
        if resource is None:
            subjects.setdefault(None, _Subject()).problems.append((path, "missing or not an object"))
            continue
        if not _is_body_temperature(resource):
            skipped.append((path, "not a body-temperature Observation (LOINC code)"))
            continue
        ref = resource.get("subject")
        subject_id = ref.get("reference") if isinstance(ref, dict) else None
        subject_id = subject_id if isinstance(subject_id, str) and subject_id else None
        _observation(resource, path, subjects.setdefault(subject_id, _Subject()))

    def build(subject_id, subject: _Subject):
        seconds, offsets, time_problems = _subject_times(subject)
        problems = sorted(subject.problems + time_problems, key=_entry_index)
        if problems:
            raise_problems(problems)
        if not subject.times:
            raise InputError("no body-temperature sample (all skipped)", field="entry")
        record = build_recording(
            subject_id, seconds, offsets, np.asarray(subject.values), "Cel", options, zone=zone, where="entry",
            sort=True, skipped=subject.skipped, time_names=subject.time_fields.__getitem__,
            value_names=subject.value_fields.__getitem__)
        unit = next(iter(subject.units)) if len(subject.units) == 1 else "Cel"
        return replace(record, unit=unit)

    recordings, errors = read_subjects(list(subjects.items()), build)
    for subject in subjects.values():
        skipped.extend(subject.skipped)
    return ReadResult(tuple(recordings), tuple(errors), tuple(skipped))


def _entry_index(problem) -> int:
    path = problem[0]
    return int(path[6:path.index("]")]) if path.startswith("entry[") else 0


def raise_problems(problems):
    raise InputErrors(problems[:100], f"{len(problems)} invalid entr(y/ies); first: {problems[0][0]}: "
                                      f"{problems[0][1]}")
