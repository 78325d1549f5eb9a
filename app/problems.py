"""RFC 9457 problem details: the one error format of the service (plain Python, no web framework).

Every 4xx/5xx answer is ``application/problem+json`` with ``type``, ``title``, ``status``,
``detail``, ``instance`` and an ``errors`` list of ``{"field", "reason"}``. The domain
raises :class:`ProblemError`; :mod:`app.api.problem_handlers` renders it.
"""

from __future__ import annotations

from http import HTTPStatus
from typing import Any

PROBLEM_MEDIA_TYPE = "application/problem+json"
TYPE_BASE = "https://aqf-thermometry.example/problems/"
UNOBSERVABLE_TYPE = TYPE_BASE + "unobservable"


def field_error(field: str, reason: str) -> dict[str, str]:
    return {"field": field, "reason": reason}


def status_title(status: int) -> str:
    try:
        return HTTPStatus(status).phrase
    except ValueError:  # pragma: no cover
        return "Error"


class ProblemError(Exception):
    """Raise anywhere in a request to answer with a problem document."""

    def __init__(
        self,
        status: int,
        detail: str,
        *,
        errors: list[dict[str, str]] | None = None,
        type_: str | None = None,
        title: str | None = None,
        headers: dict[str, str] | None = None,
    ):
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.errors = errors or []
        self.type = type_ or _default_type(status)
        self.title = title or status_title(status)
        self.headers = headers


def _default_type(status: int) -> str:
    return {
        400: TYPE_BASE + "bad-request",
        401: TYPE_BASE + "unauthorized",
        404: TYPE_BASE + "not-found",
        405: TYPE_BASE + "method-not-allowed",
        409: TYPE_BASE + "conflict",
        413: TYPE_BASE + "payload-too-large",
        415: TYPE_BASE + "unsupported-media-type",
        422: TYPE_BASE + "validation-error",
        429: TYPE_BASE + "quota-exceeded",
    }.get(status, "about:blank")


def invalid(errors: list[dict[str, str]], detail: str | None = None, status: int = 422) -> ProblemError:
    """A 422 naming the offending fields."""
    if detail is None:
        detail = "; ".join(f"{e['field']}: {e['reason']}" for e in errors[:5])
        if len(errors) > 5:
            detail += f"; and {len(errors) - 5} more"
    return ProblemError(status, detail, errors=errors)


def unobservable(errors: list[dict[str, str]]) -> ProblemError:
    """A 422 of type ``.../unobservable``: the configuration makes the model not observable."""
    detail = "unobservable configuration: " + "; ".join(f"{e['field']}: {e['reason']}" for e in errors)
    return ProblemError(422, detail, errors=errors, type_=UNOBSERVABLE_TYPE)


def not_found(kind: str, id_: str) -> ProblemError:
    return ProblemError(404, f"{kind} {id_!r} does not exist", errors=[field_error("id", f"unknown {kind} id")])


def problem_document(
    status: int,
    detail: str,
    *,
    errors: list[dict[str, str]] | None = None,
    type_: str | None = None,
    title: str | None = None,
    instance: str | None = None,
) -> dict[str, Any]:
    return {
        "type": type_ or _default_type(status),
        "title": title or status_title(status),
        "status": status,
        "detail": detail,
        "instance": instance,
        "errors": errors or [],
    }


def loc_to_field(loc: tuple[Any, ...] | list[Any]) -> str:
    """``("body", "values", 3)`` -> ``"values[3]"``; ``("query", "limit")`` -> ``"limit"``."""
    parts = list(loc)
    if parts and parts[0] in ("body", "query", "path", "header", "cookie"):
        parts = parts[1:]
    out = ""
    for p in parts:
        if isinstance(p, int):
            out += f"[{p}]"
        elif str(p).startswith(("function-", "tagged-union", "union[")):
            continue
        else:
            out += ("." if out else "") + str(p)
    return out or "body"


def pydantic_errors(errs: list[dict[str, Any]], prefix: str = "") -> list[dict[str, str]]:
    out = []
    for e in errs:
        if e.get("type") == "json_invalid":
            err = (e.get("ctx") or {}).get("error", "")
            out.append(field_error("body", f"malformed JSON: {err}".rstrip(": ")))
            continue
        field = loc_to_field(e.get("loc", ()))
        if prefix:
            field = prefix if field == "body" else f"{prefix}.{field}" if not field.startswith("[") else prefix + field
        out.append(field_error(field, str(e.get("msg", "invalid"))))
    # one entry per field and reason
    seen, uniq = set(), []
    for e in out:
        key = (e["field"], e["reason"])
        if key not in seen:
            seen.add(key)
            uniq.append(e)
    return uniq


def unsupported_media_type(media_type: str, allowed: str) -> ProblemError:
    """A 415: the body's media type is not one the route reads."""
    shown = media_type or "(none)"
    return ProblemError(415, f"unsupported content type {shown!r}; send {allowed}",
                        errors=[field_error("content-type", f"{media_type or 'missing'}: not one of {allowed}")])
