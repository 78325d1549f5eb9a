"""ASGI middleware: requests over ``max_body_bytes`` get 413 problem+json before any parsing."""

from __future__ import annotations

from starlette.exceptions import HTTPException as StarletteHTTPException

from ..problems import field_error
from .guards import send_problem


class BodyTooLarge(StarletteHTTPException):
    """Raised from ``receive`` when a streamed body passes the limit; rendered as 413 problem+json."""

    def __init__(self, max_bytes: int):
        super().__init__(413, f"the request body is larger than the limit of {max_bytes} bytes (AQF_MAX_BODY_BYTES)")


class BodySizeLimitMiddleware:
    def __init__(self, app, max_bytes: int):
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers") or [])
        cl = headers.get(b"content-length")
        if cl is not None:
            try:
                if int(cl) > self.max_bytes:
                    return await self._reject(scope, send)
            except ValueError:
                pass
        received = 0

        async def limited_receive():
            nonlocal received
            msg = await receive()
            if msg["type"] == "http.request":
                received += len(msg.get("body", b""))
                if received > self.max_bytes:
                    raise BodyTooLarge(self.max_bytes)
            return msg

        started = False

        async def tracking_send(message):
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except BodyTooLarge:  # raised outside the routes (a middleware reading the body)
            if started:
                raise
            await self._reject(scope, send)

    async def _reject(self, scope, send):
        await send_problem(
            send, scope, 413, f"the request body is larger than the limit of {self.max_bytes} bytes "
            "(AQF_MAX_BODY_BYTES)", [field_error("body", f"larger than {self.max_bytes} bytes")],
            headers={"connection": "close"})
