"""Dependencies: routes ask for the tenant's view of the store and an executor, never for a concrete back end."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from ..executor.base import Executor
from ..settings import Settings
from ..store.base import JobStore
from ..store.tenant import TenantStore
from .security import TenantDep


def get_store(request: Request) -> JobStore:
    """The whole store (health checks only: a /v1 route uses :func:`get_tenant_store`)."""
    return request.app.state.store


def get_tenant_store(request: Request, tenant: TenantDep) -> TenantStore:
    return TenantStore(request.app.state.store, tenant)


def get_executor(request: Request) -> Executor:
    return request.app.state.executor


def get_app_settings(request: Request) -> Settings:
    return request.app.state.settings


StoreDep = Annotated[JobStore, Depends(get_store)]
TenantStoreDep = Annotated[TenantStore, Depends(get_tenant_store)]
ExecutorDep = Annotated[Executor, Depends(get_executor)]
SettingsDep = Annotated[Settings, Depends(get_app_settings)]
