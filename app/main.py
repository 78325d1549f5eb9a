"""The FastAPI application factory."""

from __future__ import annotations

import logging
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request
from fastapi.concurrency import run_in_threadpool

from .api import router
from .api.body_limit import BodySizeLimitMiddleware
from .api.deps import StoreDep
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
    "Errors are RFC 9457 problem details (application/problem+json)."
)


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
        try:
            yield
        finally:
            await run_in_threadpool(ex.shutdown)
            await run_in_threadpool(st.dispose)

    app = FastAPI(title="aqf-thermometry", version="1.0.0", description=DESCRIPTION, lifespan=lifespan)
    app.state.settings = settings
    app.state.store = store or make_store(settings.database_url)
    app.state.executor = executor
    install_problem_handlers(app)
    app.add_middleware(BodySizeLimitMiddleware, max_bytes=settings.max_body_bytes)
    app.include_router(router)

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
