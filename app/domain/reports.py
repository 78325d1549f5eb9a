"""What the plot, report and batch-results routes show, gathered from the store (no FastAPI).

A job's picture needs its result document and its series (the measurements are not in
the result); a batch's table needs, per job, its status, its result or failure and the
subject id of its series. Batches are read page by page, so a 10 000-subject results.csv
streams in constant memory.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterator

from ..problems import ProblemError, field_error
from ..render.table import summary_row
from ..store.base import JobStore
from .jobs import stored_result
from .specs import get_or_404

#: Jobs read from the store per page while a batch is streamed.
PAGE = 500


@dataclass(frozen=True)
class JobDocuments:
    """A succeeded job with what its plot and report are drawn from."""

    job: dict[str, Any]
    result: dict[str, Any]
    series: dict[str, Any]
    config: dict[str, Any] | None


def succeeded_job(store: JobStore, job_id: str) -> JobDocuments:
    """The documents of a succeeded job; 404 for an unknown job, 409 while it has no result."""
    job = get_or_404(store.get_job, job_id, "job")
    if job["status"] != "succeeded":
        raise ProblemError(409, f"job {job_id} is {job['status']}: no result to draw",
                           errors=[field_error("status", f"{job['status']}, not succeeded")])
    series = store.get_series(job["series_id"])
    result = None if series is None else stored_result(store, job, series)
    if result is None or series is None:  # pragma: no cover - the store keeps them with the job
        raise ProblemError(409, f"job {job_id} has no stored result", errors=[field_error("status", "no result")])
    config = store.get_config(job["config_id"])
    return JobDocuments(job, result, series, None if config is None else config.get("config"))


def batch_page(store: JobStore, batch_id: str, *, limit: int, cursor: str | None,
               with_documents: bool = False) -> tuple[list[dict[str, Any]], str | None]:
    """One page of a batch's jobs as subjects: {"job_id", "status", "subject_id", "error", "row"
    (the summary row)} and, ``with_documents``, also "result" and "series" (for plots)."""
    jobs, next_cursor = store.list_jobs(batch_id=batch_id, limit=limit, cursor=cursor)
    results = store.get_results([job["id"] for job in jobs if job["status"] == "succeeded"])  # one query a page
    all_series = store.get_series_many([job["series_id"] for job in jobs])
    subjects = []
    for job in jobs:
        result = results.get(job["id"])
        series = all_series.get(job["series_id"]) or {}
        subject_id = series.get("subject_id")
        row = summary_row(job, result, subject_id)
        subject = {"job_id": job["id"], "status": job["status"], "subject_id": subject_id, "error": row["error"],
                   "row": row}
        if with_documents:  # the rows need the summary only; plots need the per-sample arrays too
            subject.update(result=stored_result(store, job, series, result) if result is not None else None,
                           series=series)
        subjects.append(subject)
    return subjects, next_cursor


def batch_subjects(store: JobStore, batch_id: str, *, with_documents: bool = False) -> Iterator[dict[str, Any]]:
    """Every job of a batch (404 for an unknown batch), page by page, oldest first."""
    get_or_404(store.get_batch, batch_id, "batch")
    cursor: str | None = None
    while True:
        subjects, cursor = batch_page(store, batch_id, limit=PAGE, cursor=cursor, with_documents=with_documents)
        yield from subjects
        if cursor is None:
            return
