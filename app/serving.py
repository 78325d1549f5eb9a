"""How ``aqf serve`` speaks HTTP: uvicorn's h11 protocol with a deadline for the request headers.

uvicorn closes an idle keep-alive connection (``timeout_keep_alive``) but waits for the
headers of a request as long as the client keeps sending bytes: a client trickling one
byte every few seconds holds a connection (and its memory) for ever. Here the headers of
each request must be complete within ``header_timeout`` seconds of the connection opening
or of the previous response, or the connection is closed.
"""

from __future__ import annotations

import asyncio

from uvicorn.protocols.http.h11_impl import H11Protocol


class HeaderTimeoutH11Protocol(H11Protocol):
    header_timeout: float = 10.0

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm_header_deadline()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing():
            self._arm_header_deadline()

    def connection_lost(self, exc: Exception | None) -> None:
        deadline = getattr(self, "_header_deadline", None)
        if deadline is not None:
            deadline.cancel()
        super().connection_lost(exc)

    def _arm_header_deadline(self) -> None:
        previous = getattr(self, "_header_deadline", None)
        if previous is not None:
            previous.cancel()
        cycle = self.cycle  # a new request replaces it once its headers are complete
        self._header_deadline = self.loop.call_later(self.header_timeout, self._on_header_deadline, cycle)

    def _on_header_deadline(self, cycle_at_arming: object) -> None:
        if self.cycle is cycle_at_arming and not self.transport.is_closing():
            self.transport.close()


def protocol_with_header_timeout(seconds: float) -> type[HeaderTimeoutH11Protocol]:
    """The protocol class for ``uvicorn.run(http=...)`` with this header deadline."""
    return type("HeaderTimeoutH11Protocol", (HeaderTimeoutH11Protocol,), {"header_timeout": float(seconds)})
