"""``/v1/series``: upload a series (any input format of :mod:`app.domain.ingest`), read it back."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response
from fastapi.concurrency import run_in_threadpool

from ..domain.ingest import Upload, UploadOptions, read_series
from ..domain.specs import get_or_404
from ..problems import not_found
from ..schemas import SeriesCreated, SeriesPublic
from .common import IdPath, media_type, problem_responses, series_created, series_public, upload_bodies
from .idempotency import IDEMPOTENT
from .deps import ExecutorDep, SettingsDep, TenantStoreDep

router = APIRouter(prefix="/v1", tags=["series"])


@router.post("/series", dependencies=[IDEMPOTENT], status_code=201, response_model=SeriesCreated,
             summary="Upload one series (JSON) or one or several (CSV, FHIR)",
             description="Every subject that can be read is stored; each other one is listed in `subjects` with "
                         "status `rejected` and its problem. 201 when at least one series was stored, 422 "
                         "listing every subject's problem when none was.",
             responses=problem_responses(post=True),
             openapi_extra={"requestBody": {"required": True, "content": upload_bodies()}})
async def create_series(request: Request, response: Response, store: TenantStoreDep, settings: SettingsDep,
                        options: Annotated[UploadOptions, Query()]) -> SeriesCreated:
    upload = Upload(media_type(request), await request.body(), options)
    read = await run_in_threadpool(read_series, upload, tolerance=settings.sampling_tolerance)
    read.require_some()
    settings.quotas().check_series(read.payloads, ["body" if len(read.payloads) == 1 else f"series[{i}]"
                                                   for i in range(len(read.payloads))])
    records = await run_in_threadpool(store.create_series, read.payloads)
    if len(records) == 1:
        response.headers["Location"] = f"/v1/series/{records[0]['id']}"
    return series_created(records, read)


@router.get("/series/{series_id}", response_model=SeriesPublic, responses=problem_responses(404))
def get_series(series_id: IdPath, store: TenantStoreDep) -> SeriesPublic:
    return series_public(get_or_404(store.get_series, series_id, "series"))


@router.delete("/series/{series_id}", status_code=204, responses=problem_responses(404),
               summary="Erase a series and everything derived from it (its jobs and their results)")
def delete_series(series_id: IdPath, store: TenantStoreDep, executor: ExecutorDep) -> Response:
    job_ids = store.delete_series(series_id)
    if job_ids is None:
        raise not_found("series", series_id)
    for job_id in job_ids:  # a running one stops; its result has nowhere to go
        executor.cancel(job_id)
    return Response(status_code=204)
