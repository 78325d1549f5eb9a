"""``Idempotency-Key`` on every POST (IETF httpapi idempotency-key-header draft; as Stripe does it).

A client that sends ``Idempotency-Key: <unique string>`` may repeat the request after a
network failure without creating a second series, config, job or batch:

* the first request with a key runs; its answer (status, body, ``Location``) is kept for
  ``AQF_IDEMPOTENCY_TTL_HOURS`` (24 h by default), per tenant;
* a repeat with the same key and the same request gets that answer again, with
  ``Idempotent-Replayed: true``;
* the same key with another request (method, path, query, media type or body) is 422;
* a repeat while the first is still running is 409 with ``Retry-After``;
* an answer that did not run the request (401, 429, 5xx) is not kept: a repeat runs it.

Keys are 1-255 visible ASCII characters; the record is the tenant's, so two tenants may
use the same key.
"""

from __future__ import annotations

import hashlib
import re
from typing import Annotated, Any

from anyio import to_thread
from fastapi import Depends, Header

from ..problems import field_error
from .guards import header, read_body, replaying, send_problem
from .security import bearer_key, tenant_for

KEY_PATTERN = r"^[\x21-\x7e]{1,255}$"
_KEY = re.compile(KEY_PATTERN)
#: Answers that did not run the request: a repeat must run it, so they are not kept.
NOT_KEPT = frozenset({401, 429})
KEPT_HEADERS = ("content-type", "location")


def _documented_key(
    key: Annotated[str | None, Header(alias="Idempotency-Key", pattern=KEY_PATTERN, description=(
        "a unique string (e.g. a UUID) that makes a repeat of this POST return the first answer instead of "
        "doing it again; kept 24 h (AQF_IDEMPOTENCY_TTL_HOURS)"))] = None,
) -> None:
    """Documents the header in the OpenAPI document; :class:`IdempotencyMiddleware` does the work."""


IDEMPOTENT = Depends(_documented_key)


def fingerprint(scope: dict[str, Any], body: bytes) -> str:
    h = hashlib.sha256()
    for part in (scope["method"], scope["path"], scope.get("query_string", b"").decode("latin-1"),
                 (header(scope, b"content-type") or "").split(";")[0].strip().lower()):
        h.update(part.encode() + b"\0")
    h.update(body)
    return h.hexdigest()


class IdempotencyMiddleware:
    def __init__(self, app: Any):
        self.app = app

    async def __call__(self, scope, receive, send):
        key = header(scope, b"idempotency-key") if scope["type"] == "http" and scope["method"] == "POST" else None
        if key is None:
            return await self.app(scope, receive, send)
        if not _KEY.fullmatch(key):
            return await send_problem(send, scope, 400, "Idempotency-Key: 1-255 visible ASCII characters",
                                      [field_error("Idempotency-Key", "1-255 visible ASCII characters")])
        state = scope["app"].state
        tenant = await to_thread.run_sync(tenant_for, state.settings, state.store,
                                          bearer_key(header(scope, b"authorization")))
        if tenant is None:  # the route answers 401
            return await self.app(scope, receive, send)
        body = await read_body(receive)
        if body is None:
            return
        fp = fingerprint(scope, body)
        store, ttl = state.store, state.settings.idempotency_ttl_hours * 3600.0
        record = await to_thread.run_sync(store.begin_idempotent, tenant, key, fp, ttl)
        if record is not None:
            return await _answer_repeat(scope, send, record, fp)
        await self._first(scope, replaying(body, receive), send, store, tenant, key)

    async def _first(self, scope, receive, send, store: Any, tenant: str, key: str) -> None:
        status, headers, chunks = 500, {}, []

        async def capture(message):
            nonlocal status, headers
            if message["type"] == "http.response.start":
                status = message["status"]
                headers = {k.decode("latin-1"): v.decode("latin-1") for k, v in message.get("headers", [])
                           if k.decode("latin-1") in KEPT_HEADERS}
            elif message["type"] == "http.response.body":
                chunks.append(message.get("body", b""))
            await send(message)

        try:
            await self.app(scope, receive, capture)
        except BaseException:
            await to_thread.run_sync(store.drop_idempotent, tenant, key)
            raise
        if status >= 500 or status in NOT_KEPT:
            await to_thread.run_sync(store.drop_idempotent, tenant, key)
        else:
            await to_thread.run_sync(lambda: store.finish_idempotent(tenant, key, status=status, headers=headers,
                                                                     body=b"".join(chunks)))


async def _answer_repeat(scope, send, record: dict[str, Any], fp: str) -> None:
    if record["fingerprint"] != fp:
        return await send_problem(send, scope, 422, "this Idempotency-Key was used with a different request",
                                  [field_error("Idempotency-Key", "already used with another method, path, query "
                                                                  "or body; use a new key for a new request")])
    if record["status"] is None:
        return await send_problem(send, scope, 409, "the first request with this Idempotency-Key is still running",
                                  [field_error("Idempotency-Key", "in flight; repeat it when the first has answered")],
                                  headers={"retry-after": "1"})
    raw = [(k.encode("latin-1"), v.encode("latin-1")) for k, v in (record["headers"] or {}).items()]
    body = bytes(record["body"] or b"")
    raw += [(b"content-length", str(len(body)).encode()), (b"idempotent-replayed", b"true")]
    await send({"type": "http.response.start", "status": int(record["status"]), "headers": raw})
    await send({"type": "http.response.body", "body": body})
