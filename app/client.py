"""``aqf submit``: upload a cohort to a running service, follow the batch, fetch the answers.

The steps are the public API: ``POST /v1/series`` per file (CSV, series JSON or a FHIR
Bundle), ``POST /v1/model-configs``, ``POST /v1/batches`` with one job per series, then
``GET /v1/batches/{id}`` until done, and for ``--out``: each job's result JSON and
``plot.svg`` and the batch's ``results.csv`` (written as ``summary.csv``).

Progress goes to stderr: a bar (rich) on a terminal, plain lines otherwise (logs, CI,
pipes); ``NO_COLOR`` turns colours off. Nothing but ids and counts is printed: no values.
"""

from __future__ import annotations

import json
import sys
import time
import urllib.error
import urllib.request
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, TextIO
from urllib.parse import quote, urlencode

from .cohort_files import Progress, file_stem, warning_counts_line

__all__ = ["ClientError", "Service", "submit"]

class ClientError(Exception):
    """The service refused a request or could not be reached (message says which and why)."""


@dataclass
class Service:
    """A minimal JSON-over-HTTP client of the service (the standard library, no dependency)."""

    base_url: str
    token: str | None = None
    timeout: float = 60.0

    def request(self, method: str, path: str, body: bytes | None = None, content_type: str | None = None,
                accept: str = "application/json") -> bytes:
        headers = {"accept": accept}
        if content_type:
            headers["content-type"] = content_type
        if self.token:
            headers["authorization"] = f"Bearer {self.token}"
        req = urllib.request.Request(self.base_url.rstrip("/") + path, data=body, headers=headers, method=method)
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as response:  # noqa: S310 - the user's server
                return response.read()
        except urllib.error.HTTPError as exc:
            raise ClientError(f"{method} {path}: {exc.code} {_problem_text(exc.read())}") from None
        except (urllib.error.URLError, OSError) as exc:
            raise ClientError(f"{method} {path}: cannot reach {self.base_url} ({getattr(exc, 'reason', exc)})") from None

    def json(self, method: str, path: str, payload: Any = None, *, raw: bytes | None = None,
             content_type: str = "application/json") -> Any:
        body = raw if raw is not None else (None if payload is None else json.dumps(payload).encode())
        return json.loads(self.request(method, path, body, content_type if body is not None else None) or b"null")


def _problem_text(body: bytes) -> str:
    try:
        problem = json.loads(body)
    except ValueError:
        return body[:300].decode("utf-8", "replace")
    errors = "; ".join(f"{e.get('field')}: {e.get('reason')}" for e in problem.get("errors") or [])
    return f"{problem.get('title', '')}: {problem.get('detail', '')}" + (f" [{errors}]" if errors else "")


def _content_type(path: Path, data: bytes) -> str:
    if path.suffix.lower() in (".csv", ".txt"):
        return "text/csv"
    try:
        document = json.loads(data)
    except ValueError:
        raise ClientError(f"{path}: neither CSV (by its extension) nor JSON") from None
    return "application/fhir+json" if isinstance(document, dict) and "resourceType" in document else "application/json"


def upload(service: Service, files: list[Path], unit: str | None = None) -> list[dict]:
    """POST every file to /v1/series (``unit`` for CSV without a unit column); the created series in order."""
    query = "" if unit is None else "?" + urlencode({"unit": unit})
    items = []
    for path in files:
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise ClientError(f"{path}: {exc.strerror}") from None
        created = service.json("POST", "/v1/series" + query, raw=data, content_type=_content_type(path, data))
        items += created["items"]
    return items


def wait(service: Service, batch_id: str, progress: Progress, poll: float = 0.5,
         sleep: Callable[[float], None] = time.sleep) -> dict:
    while True:
        batch = service.json("GET", f"/v1/batches/{batch_id}")
        progress.update(f"batch {batch['id']}", batch["total"], batch.get("counts") or {})
        if batch.get("done"):
            return batch
        sleep(poll)


def write_outputs(service: Service, batch_id: str, jobs: list[dict], subjects: dict[str, str | None],
                  out: Path, warned: Counter | None = None) -> int:
    """One JSON and one SVG plot per succeeded job, summary.csv for all; returns files written.
    ``warned`` counts the warning codes of the results."""
    out.mkdir(parents=True, exist_ok=True)
    used: set[str] = set()
    written = 0
    for job in jobs:
        if job["status"] != "succeeded":
            continue
        stem = file_stem(subjects.get(job["id"]), job["id"], used)
        result = service.request("GET", f"/v1/jobs/{job['id']}/result")
        (out / f"{stem}.json").write_bytes(result)
        if warned is not None:
            warned.update(w["code"] for w in json.loads(result).get("warnings") or [])
        (out / f"{stem}.svg").write_bytes(service.request("GET", f"/v1/jobs/{job['id']}/plot.svg",
                                                          accept="image/svg+xml"))
        written += 2
    (out / "summary.csv").write_bytes(service.request("GET", f"/v1/batches/{batch_id}/results.csv", accept="text/csv"))
    return written + 1


def _batch_jobs(service: Service, batch_id: str) -> list[dict]:
    jobs, cursor = [], None
    while True:
        query = f"/v1/jobs?batch={batch_id}&limit=500" + (f"&cursor={quote(cursor)}" if cursor else "")
        page = service.json("GET", query)
        jobs += page["items"]
        cursor = page.get("next_cursor")
        if not cursor:
            return jobs


def submit(files: list[Path], *, server: str, config: Path | None = None, wait_for: bool = False,
           out: Path | None = None, token: str | None = None, unit: str | None = None, stdout: TextIO = sys.stdout,
           stderr: TextIO = sys.stderr) -> int:
    """Run ``aqf submit``; returns the exit status (0 all succeeded, 1 some failed, 2 refused)."""
    service = Service(server, token=token)
    try:
        config_data = {} if config is None else json.loads(config.read_text(encoding="utf-8"))
        series = upload(service, files, unit)
        config_id = service.json("POST", "/v1/model-configs", config_data)["id"]
        batch = service.json("POST", "/v1/batches",
                             {"jobs": [{"series_id": s["id"], "config_id": config_id} for s in series]})
        stdout.write(f"batch {batch['id']}: {len(batch['job_ids'])} job(s) submitted\n")
        if not (wait_for or out):
            return 0
        progress = Progress(stderr)
        try:
            final = wait(service, batch["id"], progress)
        finally:
            progress.close()
        if out is not None:
            subjects = dict(zip(batch["job_ids"], (s.get("subject_id") for s in series)))
            warned: Counter = Counter()
            n = write_outputs(service, batch["id"], _batch_jobs(service, batch["id"]), subjects, out, warned)
            stdout.write(f"wrote {n} file(s) to {out}\n")
            stderr.write(warning_counts_line(warned, "aqf submit"))
        counts = final.get("counts") or {}
        stdout.write(f"batch {batch['id']}: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items()) if n) + "\n")
        return 0 if counts.get("succeeded", 0) == final.get("total") else 1
    except (ClientError, OSError, ValueError) as exc:
        stderr.write(f"aqf submit: {exc}\n")
        return 2
