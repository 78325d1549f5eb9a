"""Files shaped like device and clinical-system exports, one simulated day each (long enough
to fit), in the styles of the hand-written fixtures in tests/data/ (which are too short to fit)."""

from __future__ import annotations

import json
from datetime import datetime, timedelta, timezone
from pathlib import Path
from zoneinfo import ZoneInfo

from app_helpers import simulated

DATA = Path(__file__).resolve().parent / "data"
BERLIN = ZoneInfo("Europe/Berlin")
#: 12:00 UTC the day before the autumn change in Berlin (27 Oct 2024, 03:00 CEST -> 02:00 CET)
AUTUMN_START_UTC = datetime(2024, 10, 26, 12, 0, tzinfo=timezone.utc)


def _times_utc(start: datetime, n: int, interval: float = 5.0) -> list[datetime]:
    return [start + timedelta(minutes=interval * k) for k in range(n)]


def berlin_local_day(seed: int = 61, n: int = 288) -> str:
    """``timestamp,temp_c`` with naive Berlin wall times across the autumn DST change."""
    rows = ["timestamp,temp_c"]
    for t, v in zip(_times_utc(AUTUMN_START_UTC, n), simulated(seed, n)):
        rows.append(f"{t.astimezone(BERLIN).strftime('%Y-%m-%d %H:%M:%S')},{v:.2f}")
    return "\n".join(rows) + "\n"


def epoch_ms_cohort(subjects: dict[str, int], n: int = 288) -> str:
    """``patient,ts,temp_f`` with epoch milliseconds and Fahrenheit; ``subjects`` maps id -> seed."""
    start = datetime(2024, 3, 1, tzinfo=timezone.utc)
    rows = ["patient,ts,temp_f"]
    for sid, seed in subjects.items():
        for t, v in zip(_times_utc(start, n), simulated(seed, n)):
            rows.append(f"{sid},{round(t.timestamp() * 1000)},{v * 9 / 5 + 32:.2f}")
    return "\n".join(rows) + "\n"


def semicolon_comma_day(seed: int = 63, n: int = 288) -> str:
    """``Zeit;Temperatur;Einheit`` with RFC 3339 times at +01:00 and decimal commas."""
    start = datetime(2024, 1, 15, 8, 0, tzinfo=timezone(timedelta(hours=1)))
    rows = ["Zeit;Temperatur;Einheit"]
    for t, v in zip(_times_utc(start, n), simulated(seed, n)):
        decimal_comma = f"{v:.2f}".replace(".", ",")
        rows.append(f"{t.isoformat()};{decimal_comma};°C")
    return "\n".join(rows) + "\n"


def utf16_tab_cohort(seeds=(64, 65), n: int = 288) -> bytes:
    """``subject_id<TAB>time<TAB>temperature``, UTF-16 with a BOM, CRLF line ends."""
    start = datetime(2024, 5, 2, 22, 0, tzinfo=timezone.utc)
    rows = ["subject_id\ttime\ttemperature"]
    for i, seed in enumerate(seeds):
        for t, v in zip(_times_utc(start, n), simulated(seed, n)):
            rows.append(f"K{i + 1}\t{t.isoformat().replace('+00:00', 'Z')}\t{v:.2f}")
    return ("\r\n".join(rows) + "\r\n").encode("utf-16")


def fhir_two_patients(n: int = 288) -> dict:
    """A collection Bundle: two patients (one in degF), a Patient entry, an entered-in-error entry."""
    start = datetime(2024, 6, 1, 10, 0, tzinfo=timezone(timedelta(hours=2)))
    entries: list[dict] = [{"resource": {"resourceType": "Patient", "id": "alpha"}}]
    for ref, seed, unit in (("Patient/alpha", 66, "[degF]"), ("Patient/beta", 67, "Cel")):
        for k, (t, v) in enumerate(zip(_times_utc(start, n), simulated(seed, n))):
            value = v * 9 / 5 + 32 if unit == "[degF]" else v
            entries.append({"resource": {
                "resourceType": "Observation", "status": "entered-in-error" if k == 7 else "final",
                "code": {"coding": [{"system": "http://loinc.org", "code": "8310-5"}]},
                "subject": {"reference": ref}, "effectiveDateTime": t.isoformat(),
                "valueQuantity": {"value": round(value, 3), "system": "http://unitsofmeasure.org", "code": unit}}})
    return {"resourceType": "Bundle", "type": "collection", "entry": entries}


def fhir_json(doc: dict) -> str:
    return json.dumps(doc)
