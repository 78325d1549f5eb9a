"""The committed openapi/openapi.json is what the app serves (regenerate: python -m app.openapi_dump)."""

import json
from pathlib import Path

from app.openapi_dump import DEFAULT_PATH, render


def test_committed_openapi_matches_the_app():
    committed = json.loads(Path(DEFAULT_PATH).read_text())
    served = json.loads(render())
    assert committed == served, "openapi/openapi.json is stale: run `python -m app.openapi_dump`"


def test_openapi_documents_problem_details_and_both_bodies():
    doc = json.loads(render())
    series_body = doc["paths"]["/v1/series"]["post"]["requestBody"]["content"]
    assert {"application/json", "text/csv", "application/fhir+json"} <= set(series_body)
    batch_body = doc["paths"]["/v1/batches"]["post"]["requestBody"]["content"]
    assert {"application/json", "text/csv", "application/fhir+json", "multipart/form-data"} <= set(batch_body)
    form = batch_body["multipart/form-data"]["schema"]["properties"]
    query = {p["name"] for p in doc["paths"]["/v1/series"]["post"]["parameters"] if p["in"] == "query"}
    assert {"time_column", "value_column", "subject_column", "timezone", "time_format", "unit", "resample",
            "artefacts"} <= query <= set(form)
    assert "application/problem+json" in doc["paths"]["/v1/jobs/{job_id}"]["get"]["responses"]["404"]["content"]
