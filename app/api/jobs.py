"""``/v1/jobs``: submit one job, list, poll, cancel, fetch the result."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Response

from ..domain.notify import check_callback
from ..domain.jobs import stored_result
from ..domain.specs import get_or_404, resolve_job_spec, submit_jobs
from ..problems import ProblemError, field_error, invalid
from ..schemas import ID_PATTERN, JobCreate, JobPage, JobPublic, ResultPublic
from ..store.base import InvalidCursor, JobStatus
from .common import JSON_BODY, IdPath, conflict_response, job_public, problem_responses
from .idempotency import IDEMPOTENT
from .deps import ExecutorDep, SettingsDep, TenantStoreDep

router = APIRouter(prefix="/v1", tags=["jobs"])


@router.post("/jobs", dependencies=[IDEMPOTENT, JSON_BODY], status_code=202, response_model=JobPublic, responses=problem_responses(404, 503, post=True))
def create_job(body: JobCreate, response: Response, store: TenantStoreDep, executor: ExecutorDep,
               settings: SettingsDep) -> JobPublic:
    check_callback(body.callback_url, settings)
    spec = resolve_job_spec(body, store=store, tolerance=settings.sampling_tolerance)
    _, (job,) = submit_jobs([spec], store=store, executor=executor, batch=False, quotas=settings.quotas())
    response.headers["Location"] = f"/v1/jobs/{job['id']}"
    return job_public(job)


@router.get("/jobs", response_model=JobPage, responses=problem_responses())
def list_jobs(
    store: TenantStoreDep, settings: SettingsDep,
    status: Annotated[JobStatus | None, Query()] = None,
    batch: Annotated[str | None, Query(description="batch id", max_length=64, pattern=ID_PATTERN)] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    cursor: Annotated[str | None, Query(description="next_cursor of the previous page", min_length=1,
                                        max_length=200)] = None,
) -> JobPage:
    try:
        items, nxt = store.list_jobs(status=status, batch_id=batch, limit=min(limit, settings.page_size_max),
                                     cursor=cursor)
    except InvalidCursor:
        raise invalid([field_error("cursor", "malformed cursor: pass next_cursor of a previous page")]) from None
    return JobPage(items=[job_public(j) for j in items], next_cursor=nxt)


@router.get("/jobs/{job_id}", response_model=JobPublic, responses=problem_responses(404))
def get_job(job_id: IdPath, store: TenantStoreDep) -> JobPublic:
    return job_public(get_or_404(store.get_job, job_id, "job"), store.get_webhook(f"job:{job_id}"))


@router.delete("/jobs/{job_id}", status_code=200, response_model=JobPublic, summary="Cancel a queued or running job",
               responses={**problem_responses(404), **conflict_response("The job has already finished")})
def cancel_job(job_id: IdPath, store: TenantStoreDep, executor: ExecutorDep) -> JobPublic:
    job = get_or_404(store.get_job, job_id, "job")
    if store.cancel_job(job_id) is None:
        job = store.get_job(job_id) or job
        raise ProblemError(409, f"job {job_id} is already {job['status']} and cannot be canceled",
                           errors=[field_error("status", f"{job['status']}: not queued or running")])
    executor.cancel(job_id)
    return job_public(store.get_job(job_id) or job)


@router.get("/jobs/{job_id}/result", response_model=ResultPublic,
            responses={**problem_responses(404), **conflict_response("The job has not succeeded (yet)")})
def get_result(job_id: IdPath, store: TenantStoreDep) -> Any:
    job = get_or_404(store.get_job, job_id, "job")
    if job["status"] != "succeeded":
        detail = f"job {job_id} is {job['status']}: no result"
        if job["status"] == "failed" and job["error"]:
            detail += f" ({job['error'].get('detail')})"
        raise ProblemError(409, detail, errors=[field_error("status", f"{job['status']}, not succeeded")])
    res = stored_result(store, job) or {}
    return {**res, "job_id": job_id, "series_id": job["series_id"], "config_id": job["config_id"]}
