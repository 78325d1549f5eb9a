"""The HTTP layer: one routes module per resource; routes parse, delegate to :mod:`app.domain`, shape the answer."""

from fastapi import APIRouter

from . import batches, jobs, model_configs, reports, series

router = APIRouter()
for _module in (series, model_configs, jobs, batches, reports):
    router.include_router(_module.router)
