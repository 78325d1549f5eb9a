"""The FastAPI application factory."""

from __future__ import annotations

import asyncio
import logging
from contextlib import asynccontextmanager
from datetime import datetime, timedelta, timezone
from typing import Any

from fastapi import FastAPI, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.middleware.cors import CORSMiddleware

from .api import router
from .api.body_limit import BodySizeLimitMiddleware
from .api.deps import StoreDep
from .api.docs import install_docs
from .api.idempotency import IdempotencyMiddleware
from .api.openapi import openapi_document
from .api.security import RateLimiter
from .api.guards import HostGuard, JsonBodyGuard, RequestContext
from .api.problem_handlers import install_problem_handlers
from .executor import make_executor
from .executor.base import Executor
from .problems import ProblemError, field_error
from .settings import Settings, get_settings
from .store import make_store
from .store.base import JobStore

log = logging.getLogger("app")

DESCRIPTION = (
    "Batch identification of the 4-state daily body-temperature model (4dDRCM) by the auxiliary quality "
    "functional (AQF). Upload series, define model configs, submit jobs or batches, poll, fetch results. "
    "Every /v1 route needs `Authorization: Bearer <key>` (`aqf keys create`); a tenant sees only its own records. "
    "POSTs accept `Idempotency-Key`. Errors are RFC 9457 problem details (application/problem+json)."
)


#: How often data past AQF_RETENTION_DAYS is deleted (and at start).
PURGE_INTERVAL_SECONDS = 3600.0


async def _purge_periodically(store: JobStore, settings: Settings) -> None:
    """Delete the series older than ``AQF_RETENTION_DAYS`` (with their jobs and results), every hour."""
    while True:
        cutoff = datetime.now(timezone.utc) - timedelta(days=float(settings.retention_days or 0))
        try:
            n = await run_in_threadpool(store.purge_before, cutoff)
            if n:
                log.info("retention: deleted %d series older than %g days", n, settings.retention_days)
        except Exception:
            log.exception("retention purge failed; trying again in %g s", PURGE_INTERVAL_SECONDS)
        await asyncio.sleep(PURGE_INTERVAL_SECONDS)


def create_app(settings: Settings | None = None, *, store: JobStore | None = None,
               executor: Executor | None = None) -> FastAPI:
    """Build the app. ``store``/``executor`` override the ones the settings choose (tests)."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        st: JobStore = app.state.store
        await run_in_threadpool(st.initialize)
        ex = app.state.executor = executor or make_executor(settings, st)
        await run_in_threadpool(ex.start)  # takes up the queued jobs; leases guard the running ones
        purge = asyncio.create_task(_purge_periodically(st, settings)) if settings.retention_days else None
        try:
            yield
        finally:
            if purge is not None:
                purge.cancel()
            await run_in_threadpool(ex.shutdown)
            await run_in_threadpool(st.dispose)

    app = FastAPI(title="aqf-thermometry", version="1.0.0", description=DESCRIPTION, lifespan=lifespan,
                  docs_url=None, redoc_url=None)
    app.state.settings = settings
    app.state.store = store or make_store(settings.database_url)
    app.state.executor = executor
    app.state.rate_limiter = RateLimiter(settings.quota_requests_per_minute)
    install_problem_handlers(app)
    # the last added runs first: context -> (CORS) -> host -> body size -> JSON body -> idempotency -> routes
    app.add_middleware(IdempotencyMiddleware)
    app.add_middleware(JsonBodyGuard)
    app.add_middleware(BodySizeLimitMiddleware, max_bytes=settings.max_body_bytes)
    app.add_middleware(HostGuard, allowed=settings.allowed_hosts)
    if settings.cors_origins:  # off unless configured: a browser page elsewhere cannot read answers
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_credentials=False,
                           allow_methods=["GET", "POST", "DELETE"],
                           allow_headers=["Authorization", "Content-Type", "Idempotency-Key", "X-Request-ID"],
                           expose_headers=["Location", "Retry-After", "X-Request-ID"])
    app.add_middleware(RequestContext)
    app.include_router(router)
    install_docs(app)
    app.openapi = lambda: openapi_document(app)  # type: ignore[method-assign]

    @app.get("/healthz", tags=["health"], summary="Liveness")
    def healthz() -> dict[str, Any]:
        return {"status": "ok"}

    @app.get("/readyz", tags=["health"], summary="Readiness: the store is reachable",
             responses={503: {"description": "Not ready", "content": {"application/problem+json": {}}}})
    def readyz(request: Request, store: StoreDep) -> dict[str, Any]:
        ok = store.ping()
        ex = request.app.state.executor
        ex_ok = ex is not None and ex.healthy()
        if not (ok and ex_ok):
            errs = []
            if not ok:
                errs.append(field_error("store", "not reachable"))
            if not ex_ok:
                errs.append(field_error("executor", "not running"))
            raise ProblemError(503, "not ready", errors=errs)
        return {"status": "ready", "store": "ok", "executor": settings.executor}

    return app
