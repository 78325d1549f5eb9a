"""The OpenAPI document tells the truth: every $ref resolves, examples are valid, the cross-field rules
are in the schemas, and every problem a route can answer is documented."""

from __future__ import annotations

import json
import re

import jsonschema_rs
import pytest

from app.openapi_dump import render

DOC = json.loads(render())
SCHEMAS = DOC["components"]["schemas"]


def validator(name: str):
    """A validator of a component schema, resolving its $refs inside the document."""
    root = {**SCHEMAS[name], "components": DOC["components"]}
    return jsonschema_rs.Draft202012Validator(root)


def test_no_dangling_refs():
    refs = set(re.findall(r'"#/components/schemas/([^"]+)"', json.dumps(DOC)))
    assert refs and refs <= set(SCHEMAS), refs - set(SCHEMAS)


def test_examples_are_valid():
    found = 0
    for name, schema in SCHEMAS.items():
        for example in schema.get("examples", []):
            found += 1
            assert validator(name).is_valid(example), (name, example)
    assert found >= 2


@pytest.mark.parametrize("doc,valid", [
    ({"unit": "Cel", "start": "2024-03-01T00:00:00Z", "interval_minutes": 5, "values": [36.5]}, True),
    ({"unit": "Cel", "samples": [{"time": "2024-03-01T00:00:00Z", "value": 36.5}]}, True),
    ({"unit": "Cel", "start": "2024-03-01T00:00:00Z", "interval_minutes": 5, "values": [36.5],
      "samples": [{"time": "2024-03-01T00:00:00Z", "value": 36.5}]}, False),
    ({"unit": "Cel", "values": [36.5]}, False),
    ({"unit": "Cel"}, False),
    ({"unit": "Cel", "start": "2024-03-01T00:00:00Z", "interval_minutes": 5, "values": [None]}, False),
    ({"unit": "Cel", "start": "2024-03-01T00:00:00Z", "interval_minutes": 5, "values": [98.6]}, False),
    ({"unit": "[degF]", "start": "2024-03-01T00:00:00Z", "interval_minutes": 5, "values": [98.6]}, True),
])
def test_series_schema_states_the_rules(doc, valid):
    assert validator("SeriesCreate").is_valid(doc) is valid


@pytest.mark.parametrize("doc,valid", [
    ({}, True), ({"R": 0.01}, True), ({"noise_std": 0.1}, True), ({"R": 0.01, "noise_std": 0.1}, False),
    ({"prior": "explicit"}, False), ({"prior": "auto", "x0bar": [0, 0, 0, 36]}, False),
    ({"prior": "paper", "u_star": 36.5}, True), ({"u_star": 36.5}, False),
])
def test_config_schema_states_the_rules(doc, valid):
    assert validator("ModelConfigCreate").is_valid(doc) is valid


@pytest.mark.parametrize("doc,valid", [
    ({"series_id": "a", "config_id": "b"}, True), ({"series_id": "a", "config": {}}, True),
    ({"series_id": "a"}, False), ({"series_id": "a", "config_id": "b", "config": {}}, False),
])
def test_job_schema_states_the_rules(doc, valid):
    assert validator("JobCreate").is_valid(doc) is valid


def test_every_problem_is_documented_and_every_v1_route_needs_a_key():
    for path, ops in DOC["paths"].items():
        if not path.startswith("/v1"):
            continue
        for method, op in ops.items():
            codes = set(op["responses"])
            assert {"400", "401", "422", "429"} <= codes, (method, path, codes)
            if "{" in path:
                assert "404" in codes, (method, path)
            if method == "post":
                assert {"409", "413", "415"} <= codes, (method, path, codes)
                assert any(p["name"] == "Idempotency-Key" for p in op["parameters"]), (method, path)
            assert op["security"] == [{"HTTPBearer": []}], (method, path)
            for code, response in op["responses"].items():
                if code >= "400":
                    assert "application/problem+json" in response["content"], (method, path, code)
