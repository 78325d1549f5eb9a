"""Answers a person reads: a job's plot (SVG, PNG) and report (HTML); a batch's report and results table.

The routes are plain ``def``: FastAPI runs them in its thread pool, so drawing never blocks
the event loop. Sizes are validated here; the pictures come from :mod:`aqf.plot` through
:mod:`app.render`.
"""

from __future__ import annotations

from typing import Annotated, Iterator

from fastapi import APIRouter, Query, Response
from fastapi.responses import HTMLResponse, StreamingResponse

import aqf.plot

from ..domain.reports import batch_page, batch_subjects, succeeded_job
from ..domain.specs import get_or_404
from ..problems import field_error, invalid
from ..render import cohort_report_html, job_report_html
from ..render.table import csv_line, csv_header
from ..schemas import BatchResultsPage
from ..store.base import InvalidCursor
from .common import IdPath, conflict_response, problem_responses
from .deps import SettingsDep, TenantStoreDep

router = APIRouter(prefix="/v1")

Width = Annotated[int, Query(ge=aqf.plot.MIN_PX, le=aqf.plot.MAX_PX, description="pixels")]
Height = Annotated[int, Query(ge=aqf.plot.MIN_PX, le=aqf.plot.MAX_PX, description="pixels")]
Days = Annotated[int | None, Query(ge=1, le=366, description="show the last N local days (default: all)")]
_NOT_DONE = conflict_response("The job has not succeeded (yet)")


def _plot_data(store, job_id: str):
    docs = succeeded_job(store, job_id)
    return aqf.plot.plot_data_from_result(docs.result, docs.series)


def _picture(render, store, job_id: str, width: int, height: int, days: int | None, media_type: str) -> Response:
    try:
        body = render(_plot_data(store, job_id), width, height, days)
    except aqf.AqfError as e:  # e.g. a height too small for the caption
        raise invalid([field_error(e.field or "plot", str(e))]) from None
    return Response(body, media_type=media_type, headers={"cache-control": "private, max-age=300"})


@router.get("/jobs/{job_id}/plot.svg", tags=["jobs"], response_class=Response,
            responses={200: {"content": {"image/svg+xml": {}}}, **problem_responses(404, 422), **_NOT_DONE})
def job_plot_svg(job_id: IdPath, store: TenantStoreDep, width: Width = 800, height: Height = 400,
                 days: Days = None) -> Response:
    """The Fig.-1 plot of the job: measurements, the fitted curve, the daily mean with its 95 % band."""
    return _picture(aqf.plot.render_svg, store, job_id, width, height, days, "image/svg+xml")


@router.get("/jobs/{job_id}/plot.png", tags=["jobs"], response_class=Response,
            responses={200: {"content": {"image/png": {}}}, **problem_responses(404, 422), **_NOT_DONE})
def job_plot_png(job_id: IdPath, store: TenantStoreDep, width: Width = 800, height: Height = 400,
                 days: Days = None) -> Response:
    """The plot of ``plot.svg`` as a PNG of ``width`` x ``height`` pixels."""
    return _picture(aqf.plot.render_png, store, job_id, width, height, days, "image/png")


@router.get("/jobs/{job_id}/report", tags=["jobs"], response_class=HTMLResponse,
            responses={200: {"content": {"text/html": {}}}, **problem_responses(404), **_NOT_DONE})
def job_report(job_id: IdPath, store: TenantStoreDep) -> HTMLResponse:
    """One self-contained HTML page: the plot, the numbers with their uncertainty, diagnostics, configuration."""
    docs = succeeded_job(store, job_id)
    return HTMLResponse(job_report_html(docs.result, docs.series, job=docs.job, config=docs.config))


@router.get("/batches/{batch_id}/report", tags=["batches"], response_class=HTMLResponse,
            responses={200: {"content": {"text/html": {}}}, **problem_responses(404)})
def batch_report(batch_id: IdPath, store: TenantStoreDep) -> HTMLResponse:
    """The cohort page: a row and a small plot per subject, distributions of lambda, sigma and the daily mean."""
    batch = get_or_404(store.get_batch, batch_id, "batch")
    return HTMLResponse(cohort_report_html(batch, batch_subjects(store, batch_id, with_documents=True)))


@router.get("/batches/{batch_id}/results", tags=["batches"], response_model=BatchResultsPage,
            responses=problem_responses(404, 422))
def batch_results(batch_id: IdPath, store: TenantStoreDep, settings: SettingsDep,
                  limit: Annotated[int, Query(ge=1, le=500)] = 100,
                  cursor: Annotated[str | None, Query(description="next_cursor of the previous page")] = None,
                  ) -> BatchResultsPage:
    """One summary row per subject (the columns of results.csv), a page at a time."""
    get_or_404(store.get_batch, batch_id, "batch")
    try:
        subjects, next_cursor = batch_page(store, batch_id, limit=min(limit, settings.page_size_max), cursor=cursor)
    except InvalidCursor:
        raise invalid([field_error("cursor", "malformed cursor: pass next_cursor of a previous page")]) from None
    return BatchResultsPage(items=[s["row"] for s in subjects], next_cursor=next_cursor)


@router.get("/batches/{batch_id}/results.csv", tags=["batches"], response_class=StreamingResponse,
            responses={200: {"content": {"text/csv": {}}}, **problem_responses(404)})
def batch_results_csv(batch_id: IdPath, store: TenantStoreDep) -> StreamingResponse:
    """Every subject's summary row as CSV (RFC 4180, UTF-8), streamed."""
    subjects = batch_subjects(store, batch_id)
    first = next(subjects, None)  # an unknown batch is a 404 before the response starts

    def lines() -> Iterator[str]:
        yield csv_header()
        if first is not None:
            yield csv_line(first["row"])
        for subject in subjects:
            yield csv_line(subject["row"])

    return StreamingResponse(lines(), media_type="text/csv; charset=utf-8",
                             headers={"content-disposition": f'attachment; filename="{batch_id}-results.csv"'})
