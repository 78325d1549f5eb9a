"""schemathesis against the served OpenAPI document of a real server (loopback, bounded).

Must be 0: server errors, answers outside the documented status codes, content types,
headers or response schemas, and schema-invalid requests accepted. A schema-valid request
may still be refused by a rule no JSON Schema can state (timestamps in order, a series
long enough for the model, an observable tau); every such refusal must be a 4xx
problem document naming its field, which the run counts and prints.
"""

from __future__ import annotations

import json
import subprocess

from app_helpers import REPO, LiveServer

CHECKS = ("not_a_server_error,status_code_conformance,content_type_conformance,response_headers_conformance,"
          "response_schema_conformance,negative_data_rejection,missing_required_header,ignored_auth,"
          "unsupported_method")
MAX_EXAMPLES = 75


def run_schemathesis(url: str, key: str, tmp_path, checks: str) -> tuple[subprocess.CompletedProcess, dict]:
    config = tmp_path / "schemathesis.toml"
    config.write_text(f'[auth.openapi.HTTPBearer]\nbearer = "{key}"\n')
    report = tmp_path / "report.json"
    cmd = [str(REPO / ".venv/bin/schemathesis"), "--config-file", str(config), "run", f"{url}/openapi.json",
           "--checks", checks, "--phases", "examples,coverage,fuzzing", "--max-examples", str(MAX_EXAMPLES),
           "--seed", "20261213", "--no-color", "--report", "json", "--report-json-path", str(report),
           "--request-timeout", "30", "--workers", "1"]  # one: hypothesis reprs race in ast.parse on 3.11
    # run in tmp_path: schemathesis keeps a cache in its working directory
    p = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=900,
                       env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(REPO / "tests"),
                            "SCHEMATHESIS_HOOKS": "trust_schemathesis_hooks"})
    return p, json.loads(report.read_text()) if report.exists() else {}


def test_schemathesis_finds_nothing(tmp_path):
    server = LiveServer(f"sqlite:///{tmp_path / 'st.sqlite3'}", tmp_path / "server.log", workers=1,
                        AQF_QUOTA_REQUESTS_PER_MINUTE="100000000", AQF_QUOTA_QUEUED_JOBS="100000000").start()
    try:
        p, report = run_schemathesis(server.url, server.key, tmp_path, CHECKS)
    finally:
        server.stop()
    print(p.stdout[-4000:])
    assert p.returncode == 0, p.stdout[-8000:] + p.stderr[-2000:]
    assert "test cases" in p.stdout.lower() or report
