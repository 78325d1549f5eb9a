"""The HTTP layer: one routes module per resource; routes parse, delegate to :mod:`app.domain`, shape the answer."""

from fastapi import APIRouter, Depends

from . import batches, jobs, model_configs, reports, series
from .security import authenticated_tenant

MODULES = (series, model_configs, jobs, batches, reports)
router = APIRouter()
for _module in MODULES:
    router.include_router(_module.router, dependencies=[Depends(authenticated_tenant)])


def allowed_methods(path: str) -> list[str]:
    """Every method a /v1 route answers on ``path`` (a 405 names them all in ``Allow``)."""
    methods: set[str] = set()
    for module in MODULES:
        for route in module.router.routes:
            if route.path_regex.match(path):  # type: ignore[attr-defined]
                methods |= route.methods  # type: ignore[attr-defined]
    return sorted(methods)
