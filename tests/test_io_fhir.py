"""read_fhir on hand-written FHIR R4 fixtures and a generated 100 000-Observation Bundle."""

from __future__ import annotations

import json
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pytest

from aqf.errors import InputError, InputErrors
from aqf.io import BODY_TEMPERATURE_LOINC, read_fhir

DATA = Path(__file__).parent / "data"
UTC = timezone.utc


def test_two_patients_fahrenheit_gaps_absent_and_entered_in_error():
    result = read_fhir(DATA / "fhir_bundle_two_patients.json")
    assert not result.errors
    alpha, beta = result.recordings
    # degF 97.7, 97.88, (absent), 98.06, (no sample), 98.42 at 10-min steps; 104 entered in error is left out
    assert alpha.subject_id == "Patient/alpha" and alpha.unit == "[degF]" and alpha.zone == "+02:00"
    assert alpha.start == datetime(2024, 6, 1, 8, 0, tzinfo=UTC) and alpha.interval_minutes == 10.0
    assert alpha.values == pytest.approx([36.5, 36.6, np.nan, 36.7, np.nan, 36.9], nan_ok=True)
    assert alpha.missing == 2 and alpha.gaps == 2
    assert alpha.skipped == (("entry[4].resource.status", "status entered-in-error"),)
    # periods: the midpoints 08:05 and 08:15; a period with a start only: 08:25; one cancelled
    assert beta.start == datetime(2024, 6, 1, 8, 5, tzinfo=UTC) and beta.unit == "Cel"
    assert beta.values == pytest.approx([36.9, 37.0, 37.1])
    assert [f for f, _ in beta.skipped] == ["entry[9].resource.status"]
    skipped = dict(result.skipped)
    assert "Patient" in skipped["entry[0]"] and "entry[7].resource" in skipped  # a heart rate


def test_sampled_data_with_error_and_limit_codes():
    rec = read_fhir(DATA / "fhir_sampled_data.json").one()
    assert rec.subject_id == "Patient/gamma" and rec.interval_minutes == 5.0
    assert rec.start == datetime(2024, 6, 2, 21, 0, tzinfo=UTC)
    assert rec.values == pytest.approx([36.50, 36.52, np.nan, 36.55, np.nan, 36.53, np.nan, 36.51], nan_ok=True)


def test_invalid_entries_are_listed_by_index_and_path():
    result = read_fhir(DATA / "fhir_invalid_entries.json")
    assert [r.subject_id for r in result] == ["Patient/epsilon"]
    (delta,) = result.errors
    assert delta.subject_id == "Patient/delta"
    assert [f for f, _ in delta.items] == ["entry[1].resource.valueQuantity.code",
                                           "entry[2].resource.valueQuantity.value",
                                           "entry[3].resource.effectiveDateTime"]
    assert "'K'" in delta.items[0][1]
    with pytest.raises(InputErrors) as e:
        result.raise_errors()
    assert e.value.field == "entry[1].resource.valueQuantity.code" and len(e.value.items) == 3


def test_document_level_errors():
    with pytest.raises(InputError) as e:
        read_fhir(b'{"resourceType": "Bundle", "type": "document", "entry": []}')
    assert e.value.field == "type"
    with pytest.raises(InputError) as e:
        read_fhir(b'{"resourceType": "Patient"}')
    assert e.value.field == "resourceType"
    with pytest.raises(InputError) as e:
        read_fhir(b'{"resourceType": ')
    assert e.value.field == "fhir" and "not JSON" in str(e.value)
    with pytest.raises(InputError) as e:
        read_fhir(("[" * 100_000).encode())
    assert e.value.field == "fhir"


def test_body_temperature_codes():
    assert "8310-5" in BODY_TEMPERATURE_LOINC and {"8331-1", "8332-9", "8333-7", "8328-7"} <= BODY_TEMPERATURE_LOINC
    assert "8867-4" not in BODY_TEMPERATURE_LOINC  # heart rate


def _observation(i, patient, when, value):
    return {"fullUrl": f"urn:uuid:{i}", "resource": {
        "resourceType": "Observation", "status": "final",
        "code": {"coding": [{"system": "http://loinc.org", "code": "8310-5"}]},
        "subject": {"reference": f"Patient/{patient}"},
        "effectiveDateTime": when.isoformat(),
        "valueQuantity": {"value": value, "unit": "C", "system": "http://unitsofmeasure.org", "code": "Cel"}}}


def test_a_100000_observation_bundle():
    # 50 patients x 2000 five-minute samples (about a week each), shuffled as a server may return them
    rng = np.random.default_rng(5)
    t0 = datetime(2024, 3, 1, tzinfo=timezone(timedelta(hours=1)))
    entries = [_observation(i, i % 50, t0 + timedelta(minutes=5 * (i // 50)), round(36.5 + 0.3 * rng.random(), 2))
               for i in range(100_000)]
    order = rng.permutation(len(entries))
    bundle = {"resourceType": "Bundle", "type": "searchset", "entry": [entries[i] for i in order]}
    result = read_fhir(json.dumps(bundle).encode())
    assert len(result.recordings) == 50 and not result.errors
    first = next(r for r in result if r.subject_id == "Patient/0")
    assert first.n_samples == 2000 and first.missing == 0 and first.interval_minutes == 5.0
    expected = [entries[50 * k]["resource"]["valueQuantity"]["value"] for k in range(2000)]
    assert first.values == pytest.approx(expected)
