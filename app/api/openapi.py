"""The OpenAPI document: FastAPI's, with the schemas that only ``openapi_extra`` bodies name."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from pydantic import BaseModel

from ..schemas import BatchCreate

#: Models a request body names by ``$ref`` without FastAPI seeing them as a body parameter.
EXTRA_MODELS: tuple[type[BaseModel], ...] = (BatchCreate,)


def openapi_document(app: FastAPI) -> dict[str, Any]:
    if app.openapi_schema is None:
        doc = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
        components = doc.setdefault("components", {}).setdefault("schemas", {})
        for model in EXTRA_MODELS:
            schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
            for name, definition in schema.pop("$defs", {}).items():
                components.setdefault(name, definition)
            components.setdefault(model.__name__, schema)
        app.openapi_schema = doc
    return app.openapi_schema
