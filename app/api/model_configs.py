"""``/v1/model-configs``: store a named model configuration, read it back."""

from __future__ import annotations

from fastapi import APIRouter, Response

from ..domain.configs import normalize_config
from ..domain.specs import get_or_404
from ..schemas import ModelConfigCreate, ModelConfigPublic
from .common import JSON_BODY, IdPath, config_public, problem_responses
from .idempotency import IDEMPOTENT
from .deps import TenantStoreDep

router = APIRouter(prefix="/v1", tags=["model-configs"])


@router.post("/model-configs", dependencies=[IDEMPOTENT, JSON_BODY], status_code=201, response_model=ModelConfigPublic,
             responses=problem_responses(post=True))
def create_model_config(body: ModelConfigCreate, response: Response, store: TenantStoreDep) -> ModelConfigPublic:
    rec = store.create_config(normalize_config(body))
    response.headers["Location"] = f"/v1/model-configs/{rec['id']}"
    return config_public(rec)


@router.get("/model-configs/{config_id}", response_model=ModelConfigPublic, responses=problem_responses(404))
def get_model_config(config_id: IdPath, store: TenantStoreDep) -> ModelConfigPublic:
    return config_public(get_or_404(store.get_config, config_id, "model config"))
