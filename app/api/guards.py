"""ASGI middleware that guards every request before a route sees it.

* :class:`RequestContext` (outermost): a request id (``X-Request-ID``) for the logs and the
  answer; an unexpected error becomes one 500 problem document, logged once (redacted, see
  :mod:`app.logs`), with ``Connection: close``; the security headers on every answer.
* :class:`HostGuard`: the Host header must be one of ``AQF_ALLOWED_HOSTS`` (DNS rebinding).
* :class:`JsonBodyGuard`: a JSON body is well-formed and nested at most :data:`MAX_JSON_DEPTH`
  deep, else 400 naming ``body``; the same answer on every route.
"""

from __future__ import annotations

import json
import logging
import re
import secrets
from typing import Any

import numpy as np

from ..logs import request_id
from ..problems import PROBLEM_MEDIA_TYPE, field_error, problem_document

log = logging.getLogger("app")

#: The deepest JSON nesting a request may have (the deepest document of the API has 4 levels).
MAX_JSON_DEPTH = 32
#: What an API answer may load in a browser: nothing; the documentation pages load their own assets.
API_CSP = "default-src 'none'; frame-ancestors 'none'"
# Swagger UI sets style attributes from its scripts: 'unsafe-inline' for styles on these pages only
# an HTML report is one self-contained page: its own inline styles and data: images, nothing fetched
REPORT_CSP = "default-src 'none'; style-src 'unsafe-inline'; img-src data:; frame-ancestors 'none'"
DOCS_CSP = ("default-src 'none'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
            "connect-src 'self'; frame-ancestors 'none'")


async def send_problem(send: Any, scope: dict[str, Any], status: int, detail: str, errors: list[dict[str, str]],
                       headers: dict[str, str] | None = None) -> None:
    """Answer a problem document from ASGI middleware (where no framework renders it)."""
    body = json.dumps(problem_document(status, detail, errors=errors, instance=scope.get("path"))).encode()
    raw = [(b"content-type", PROBLEM_MEDIA_TYPE.encode()), (b"content-length", str(len(body)).encode())]
    raw += [(k.lower().encode("latin-1"), v.encode("latin-1")) for k, v in (headers or {}).items()]
    await send({"type": "http.response.start", "status": status, "headers": raw})
    await send({"type": "http.response.body", "body": body})


def header(scope: dict[str, Any], name: bytes) -> str | None:
    for k, v in scope.get("headers") or ():
        if k == name:
            return v.decode("latin-1")
    return None


# ----------------------------------------------------------------------------- request context
def content_security_policy(path: str) -> str:
    if path == "/docs" or path.startswith("/docs/"):
        return DOCS_CSP
    if path.endswith("/report"):
        return REPORT_CSP
    return API_CSP


_REQUEST_ID = re.compile(r"[A-Za-z0-9._-]{1,64}")


class RequestContext:
    """Request id, the one 500 answer, security headers."""

    def __init__(self, app: Any):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        given = header(scope, b"x-request-id")
        rid = given if given and _REQUEST_ID.fullmatch(given) else secrets.token_hex(8)
        token = request_id.set(rid)
        started = False
        csp = content_security_policy(scope.get("path", ""))

        async def send_with_headers(message):
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
                hs = [(k, v) for k, v in message.get("headers", []) if k != b"content-security-policy"]
                hs += [(b"x-request-id", rid.encode()), (b"x-content-type-options", b"nosniff"),
                       (b"content-security-policy", csp.encode()),
                       (b"referrer-policy", b"no-referrer"), (b"cache-control", b"no-store")]
                message = {**message, "headers": hs}
            await send(message)

        try:
            await self.app(scope, receive, send_with_headers)
        except Exception:
            log.exception("unhandled error on %s %s", scope.get("method"), scope.get("path"),
                          extra={"request_id": rid})
            if not started:
                await send_problem(send_with_headers, scope, 500, "internal server error",
                                   [field_error("request", "the server failed; the error is logged under the "
                                                           f"request id {rid}")],
                                   headers={"connection": "close"})
        finally:
            request_id.reset(token)


# ----------------------------------------------------------------------------- Host allow-list
def host_allowed(host_header: str | None, allowed: list[str]) -> bool:
    """``Host`` (port removed, IPv6 brackets removed) is in ``allowed``, or ``allowed`` holds ``*``."""
    if "*" in allowed:
        return True
    if not host_header:
        return False
    h = host_header.strip().lower()
    if h.startswith("["):
        h = h[1:h.find("]")] if "]" in h else h
    elif h.count(":") == 1:
        h = h.split(":")[0]
    return h in {a.strip().lower().strip("[]") for a in allowed}


class HostGuard:
    def __init__(self, app: Any, allowed: list[str]):
        self.app = app
        self.allowed = list(allowed)

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and not host_allowed(header(scope, b"host"), self.allowed):
            return await send_problem(send, scope, 400, "the Host header names a host this service does not "
                                      "answer for (AQF_ALLOWED_HOSTS)",
                                      [field_error("host", "not in the allowed hosts")])
        return await self.app(scope, receive, send)


# ----------------------------------------------------------------------------- JSON bodies
_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"', re.S)


def json_depth(content: bytes) -> int:
    """How deeply a JSON text nests arrays and objects (brackets inside strings do not count)."""
    skeleton = np.frombuffer(_JSON_STRING.sub(b'""', content), dtype=np.uint8)
    step = ((skeleton == ord("[")) | (skeleton == ord("{"))).astype(np.int32)
    step -= ((skeleton == ord("]")) | (skeleton == ord("}"))).astype(np.int32)
    return int(np.cumsum(step).max(initial=0))


def is_json_media_type(content_type: str | None) -> bool:
    mt = (content_type or "").split(";")[0].strip().lower()
    return mt == "application/json" or (mt.startswith("application/") and mt.endswith("+json"))


def json_body_fault(body: bytes) -> str | None:
    """Why ``body`` is not a JSON document the API reads, or None."""
    if json_depth(body) > MAX_JSON_DEPTH:
        return f"malformed JSON: nested deeper than {MAX_JSON_DEPTH} levels"
    try:
        json.loads(body)
    except (ValueError, RecursionError) as e:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        return f"malformed JSON: {e}"
    return None


class JsonBodyGuard:
    """Reads a JSON request body once, refuses a malformed or too deeply nested one, hands the rest on."""

    def __init__(self, app: Any):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope.get("method") not in ("POST", "PUT", "PATCH") \
                or not is_json_media_type(header(scope, b"content-type")):
            return await self.app(scope, receive, send)
        body = await read_body(receive)
        if body is None:
            return
        fault = json_body_fault(body)
        if fault is not None:
            return await send_problem(send, scope, 400, fault, [field_error("body", fault)])
        await self.app(scope, replaying(body, receive), send)


async def read_body(receive: Any) -> bytes | None:
    """The whole body of a request (None when the client went away first)."""
    chunks = []
    while True:
        message = await receive()
        if message["type"] != "http.request":
            return None
        chunks.append(message.get("body", b""))
        if not message.get("more_body"):
            return b"".join(chunks)


def replaying(body: bytes, receive: Any) -> Any:
    """A ``receive`` that hands ``body`` on once, then listens to the client again (for a disconnect)."""
    replayed = False

    async def replay():
        nonlocal replayed
        if not replayed:
            replayed = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replay
