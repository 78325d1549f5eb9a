"""``/v1/batches``: many jobs at once (JSON job specs, or a multi-subject upload with one config); progress."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError

from ..domain.ingest import CSV_FORMAT, FHIR_FORMAT, JSON_FORMAT, Upload, UploadOptions, format_of
from ..domain.notify import check_callback
from ..domain.specs import get_or_404, resolve_batch, submit_jobs
from ..problems import field_error, invalid, pydantic_errors
from ..schemas import ID_PATTERN, BatchCreated, BatchItem, BatchPublic
from ..store.base import FINISHED_STATUSES
from .common import IdPath, media_type, problem_public, problem_responses, upload_bodies
from .deps import ExecutorDep, SettingsDep, TenantStoreDep
from .idempotency import IDEMPOTENT

router = APIRouter(prefix="/v1", tags=["batches"])

_MULTIPART = {"schema": {"type": "object", "required": ["file"], "properties": {
    "file": {"type": "string", "format": "binary",
             "description": "the multi-subject file: CSV, or FHIR JSON (part type application/fhir+json, or a "
                            "file name ending in .json)"},
    "config_id": {"type": "string", "pattern": ID_PATTERN, "maxLength": 64},
    **UploadOptions.model_json_schema()["properties"]}}}
_JOB_SPECS = {"schema": {"anyOf": [{"$ref": "#/components/schemas/BatchCreate"},
                                   {"type": "array", "items": {"$ref": "#/components/schemas/JobCreate"}}]}}


@dataclass(frozen=True)
class BatchUpload:
    upload: Upload
    config_id: str | None


def _form_str(form: Any, key: str) -> str | None:
    v = form.get(key)
    return v.strip() or None if isinstance(v, str) else None


async def read_batch_upload(
    request: Request, options: Annotated[UploadOptions, Query()],
    config_id: Annotated[str | None, Query(description="config of every job of a CSV batch", max_length=64,
                                           pattern=ID_PATTERN)] = None,
) -> BatchUpload:
    """The body of a batch; a multipart form becomes its file part, its fields filling in the query's gaps."""
    mt = media_type(request)
    if mt != "multipart/form-data":
        return BatchUpload(Upload(mt, await request.body(), options), config_id)
    form = await request.form()
    file = form.get("file")
    if file is None or isinstance(file, str):
        raise invalid([field_error("file", "a multipart batch needs the series file as the 'file' field")])
    fields = {k: v for k in UploadOptions.model_fields if (v := _form_str(form, k)) is not None}
    try:
        merged = UploadOptions.model_validate({**fields, **options.model_dump(exclude_unset=True)})
    except ValidationError as e:
        raise invalid(pydantic_errors(e.errors())) from None
    part_type = (file.content_type or "").split(";")[0].strip().lower()
    if format_of(part_type) in (None, JSON_FORMAT):  # a file part is a series file: FHIR if .json, else CSV
        is_json = (file.filename or "").lower().endswith(".json")
        part_type = (FHIR_FORMAT if is_json else CSV_FORMAT).media_types[0]
    form_config_id = _form_str(form, "config_id")
    if form_config_id is not None and not re.fullmatch(ID_PATTERN, form_config_id):
        raise invalid([field_error("config_id", "not a record id (letters, digits, '_' and '-', at most 64)")])
    return BatchUpload(Upload(part_type, await file.read(), merged), config_id or form_config_id)


@router.post("/batches", dependencies=[IDEMPOTENT], status_code=202, response_model=BatchCreated,
             summary="Submit many jobs: a JSON list of job specs, or a multi-subject CSV or FHIR upload with a "
                     "config id",
             description="An upload stores and submits every subject that can be used and reports each other one "
                         "in `items` (status `rejected` with its problem): 202 when at least one job was "
                         "submitted, 422 listing every subject's problem when none was. A JSON list of job "
                         "specs is accepted whole or refused whole.",
             responses=problem_responses(404, 503, post=True),
             openapi_extra={"requestBody": {"required": True, "content": upload_bodies(
                 **{"application/json": _JOB_SPECS, "multipart/form-data": _MULTIPART})}})
async def create_batch(body: Annotated[BatchUpload, Depends(read_batch_upload)], response: Response,
                       store: TenantStoreDep, executor: ExecutorDep, settings: SettingsDep,
                       callback_url: Annotated[str | None, Query(max_length=2000, description=
                                                                 "POSTed a signed batch.finished event when every "
                                                                 "job has finished")] = None) -> BatchCreated:
    check_callback(callback_url, settings)
    plan = await run_in_threadpool(resolve_batch, body.upload, config_id=body.config_id, store=store,
                                   tolerance=settings.sampling_tolerance)
    for i, spec in enumerate(plan.specs):
        check_callback(spec.callback_url, settings, field=f"jobs[{i}].callback_url")
    batch_id, jobs = await run_in_threadpool(submit_jobs, plan.specs, store=store, executor=executor, batch=True,
                                             quotas=settings.quotas(), batch_callback_url=callback_url)
    response.headers["Location"] = f"/v1/batches/{batch_id}"
    items = [BatchItem(subject_id=s.series.get("subject_id"), status="submitted", job_id=j["id"],
                       series_id=j["series_id"]) for s, j in zip(plan.specs, jobs)]
    items += [BatchItem(subject_id=r.subject_id, status="rejected", error=problem_public(r.problem))
              for r in plan.rejected]
    return BatchCreated(id=batch_id, job_ids=[j["id"] for j in jobs],  # type: ignore[arg-type]
                        series_ids=[j["series_id"] for j in jobs], submitted=len(jobs), rejected=len(plan.rejected),
                        items=items, links=_batch_links(batch_id))  # type: ignore[arg-type]


def _batch_links(batch_id: str) -> dict[str, str]:
    return {"self": f"/v1/batches/{batch_id}", "jobs": f"/v1/jobs?batch={batch_id}"}


@router.get("/batches/{batch_id}", response_model=BatchPublic, responses=problem_responses(404))
def get_batch(batch_id: IdPath, store: TenantStoreDep) -> BatchPublic:
    b = get_or_404(store.get_batch, batch_id, "batch")
    total = int(b["total"])
    finished = sum(b["counts"][s] for s in FINISHED_STATUSES)
    return BatchPublic(id=b["id"], created_at=b["created_at"], total=total, counts=b["counts"],
                       progress=finished / total if total else 1.0, done=finished == total,
                       links=_batch_links(batch_id), webhook=store.get_webhook(f"batch:{batch_id}"))
