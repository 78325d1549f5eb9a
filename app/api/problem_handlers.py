"""The FastAPI side of the problem details: every error leaves the app as ``application/problem+json``."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from ..executor.base import ExecutorUnavailable
from ..problems import PROBLEM_MEDIA_TYPE, ProblemError, field_error, invalid, problem_document, pydantic_errors, status_title


def problem_response(request: Request | None, status: int, detail: str, **kw: Any) -> JSONResponse:
    headers = kw.pop("headers", None)
    instance = str(request.url.path) if request is not None else None
    doc = problem_document(status, detail, instance=instance, **kw)
    return JSONResponse(doc, status_code=status, media_type=PROBLEM_MEDIA_TYPE, headers=headers)


def install_problem_handlers(app: FastAPI) -> None:
    @app.exception_handler(ProblemError)
    async def _problem(request: Request, exc: ProblemError) -> JSONResponse:
        return problem_response(
            request, exc.status, exc.detail, errors=exc.errors, type_=exc.type, title=exc.title, headers=exc.headers
        )

    @app.exception_handler(ExecutorUnavailable)
    async def _unavailable(request: Request, exc: ExecutorUnavailable) -> JSONResponse:
        return problem_response(request, 503, f"{exc.detail}: nothing was created; retry later",
                                errors=[field_error("executor", "unavailable")],
                                headers={"Retry-After": str(exc.retry_after)})

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = pydantic_errors(list(exc.errors()))
        # malformed JSON is 400 on every route (JsonBodyGuard answers it first when the type says JSON)
        status = 400 if any(e.get("type") == "json_invalid" for e in exc.errors()) else 422
        raise_ = invalid(errors)
        return problem_response(request, status, raise_.detail, errors=errors)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        status = exc.status_code
        detail = exc.detail if isinstance(exc.detail, str) else status_title(status)
        errors: list[dict[str, str]] = []
        if status == 404:
            errors = [field_error("path", f"no resource at {request.url.path}")]
        elif status == 413:
            errors = [field_error("body", "larger than the configured limit")]
        headers = getattr(exc, "headers", None)
        if status == 405:
            from . import allowed_methods

            allow = allowed_methods(request.url.path)
            errors = [field_error("method", f"{request.method} is not allowed on {request.url.path}; "
                                            f"allowed: {', '.join(allow)}")]
            headers = {**(headers or {}), "Allow": ", ".join(allow)}
        return problem_response(request, status, detail, errors=errors, headers=headers)
    # anything else is answered (once, logged once) by app.api.guards.RequestContext
