"""What the routes share: the problem responses of the OpenAPI document, the media type of a
request, and records of the store -> the public schemas."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, Path, Request

from ..domain.ingest import FORMATS, SeriesRead
from ..problems import ProblemError, problem_document, unsupported_media_type
from ..schemas import (ID_PATTERN, JobLinks, JobPublic, ModelConfigPublic, ProblemPublic, SeriesCreated, SeriesPublic,
                       SeriesSummary, SubjectStatus)
from .guards import is_json_media_type

IdPath = Annotated[str, Path(min_length=1, max_length=64, pattern=ID_PATTERN)]

PROBLEM_RESPONSES: dict[int | str, dict[str, Any]] = {
    code: {"model": ProblemPublic, "content": {"application/problem+json": {}}, "description": desc}
    for code, desc in (
        (400, "Malformed request: malformed JSON (on every route), a Host not allowed, a malformed Idempotency-Key"),
        (401, "No valid API key (Authorization: Bearer <key>); see WWW-Authenticate"),
        (404, "Unknown id (or another tenant's)"),
        (409, "A conflict (see the route); on a POST also: the first request with this Idempotency-Key is "
              "still running (Retry-After)"),
        (413, "Body larger than AQF_MAX_BODY_BYTES"),
        (415, "Unsupported Content-Type"),
        (422, "Invalid input (the field and the reason are named); on a POST also: an Idempotency-Key "
              "reused with another request"),
        (429, "Over a quota of the tenant (requests per minute, queued jobs); see Retry-After"),
        (503, "The executor cannot take jobs now (its broker is down): nothing was created; "
              "retry after Retry-After seconds"))
}
#: What every /v1 route may answer; a POST adds 409, 413, 415.
EVERY_ROUTE = (400, 401, 422, 429)
POST_ROUTE = EVERY_ROUTE + (409, 413, 415)


def problem_responses(*codes: int, post: bool = False) -> dict[int | str, dict[str, Any]]:
    """Problem responses of a /v1 route for the OpenAPI document: ``codes`` and what every (POST) route may answer."""
    return {c: PROBLEM_RESPONSES[c] for c in sorted(set(codes) | set(POST_ROUTE if post else EVERY_ROUTE))}


def conflict_response(description: str) -> dict[int | str, dict[str, Any]]:
    return {409: {"model": ProblemPublic, "description": description, "content": {"application/problem+json": {}}}}


def upload_bodies(**override: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The request-body content of every input format (documented media type -> schema), with overrides."""
    return {**{f.media_types[0]: {"schema": f.schema} for f in FORMATS}, **override}


def media_type(request: Request) -> str:
    return request.headers.get("content-type", "").split(";")[0].strip().lower()


def json_body(request: Request) -> None:
    """415 unless the body is sent as JSON (routes whose only body is a JSON document)."""
    if not is_json_media_type(request.headers.get("content-type")):
        raise unsupported_media_type(media_type(request), "application/json")


JSON_BODY = Depends(json_body)


def problem_public(e: ProblemError) -> ProblemPublic:
    """A problem as a part of a document (a rejected subject's reason)."""
    return ProblemPublic.model_validate(problem_document(e.status, e.detail, errors=e.errors, type_=e.type,
                                                         title=e.title))


def series_created(records: list[dict[str, Any]], read: SeriesRead) -> SeriesCreated:
    subjects = [SubjectStatus(subject_id=r.get("subject_id"), status="stored", series_id=r["id"]) for r in records]
    subjects += [SubjectStatus(subject_id=r.subject_id, status="rejected", error=problem_public(r.problem))
                 for r in read.rejected]
    return SeriesCreated(ids=[r["id"] for r in records], items=[SeriesSummary.model_validate(r) for r in records],
                         subjects=subjects, skipped=read.skipped)  # type: ignore[arg-type]


def series_public(rec: dict[str, Any]) -> SeriesPublic:
    return SeriesPublic.model_validate(rec)


def config_public(rec: dict[str, Any]) -> ModelConfigPublic:
    return ModelConfigPublic(id=rec["id"], name=rec["name"], created_at=rec["created_at"], config=rec["config"])


def job_public(job: dict[str, Any], webhook: dict[str, Any] | None = None) -> JobPublic:
    return JobPublic(
        webhook=webhook,
        id=job["id"], status=job["status"], series_id=job["series_id"], config_id=job["config_id"],
        batch_id=job["batch_id"], created_at=job["created_at"], started_at=job["started_at"],
        finished_at=job["finished_at"], attempts=job["attempts"] or 0,
        error=None if job["error"] is None else ProblemPublic.model_validate(job["error"]),
        links=JobLinks(self=f"/v1/jobs/{job['id']}", result=f"/v1/jobs/{job['id']}/result"),
    )
