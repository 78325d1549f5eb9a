"""Signed webhook deliveries, as the Standard Webhooks specification defines them.

A delivery POSTs a JSON body with three headers::

    webhook-id:        the message id (the same on every retry, so receivers can deduplicate)
    webhook-timestamp: Unix seconds of this attempt
    webhook-signature: "v1," + base64(HMAC-SHA256(key, f"{id}.{timestamp}." + body))

where the key is the base64 part of a ``whsec_...`` secret. A receiver verifies it with
any Standard Webhooks library (e.g. ``standardwebhooks.Webhook(secret).verify``).

Failed attempts (a network error, a timeout, 408, 429 or 5xx) are retried with exponential
backoff, base * 2^(k-1) seconds capped at ``max_delay``; another 4xx is the receiver's
final word and is not retried. Every attempt is recorded (number, time, status code or
error, duration) for the job's ``webhook.attempts``.

Callbacks never go to loopback, private, link-local, multicast or reserved addresses
unless allowed (a receiver on the same host in tests): the host is resolved before each
attempt and every address it resolves to is checked. The body never carries measurement
values: it is the job's status document.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import ipaddress
import json
import socket
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any, Callable
from urllib.parse import urlsplit

__all__ = ["WebhookError", "check_callback_url", "deliver", "parse_secret", "sign", "signature_headers"]

SECRET_PREFIX = "whsec_"
RETRY_STATUS = frozenset({408, 429}) | frozenset(range(500, 600))


class WebhookError(ValueError):
    """A callback URL or a secret that cannot be used; ``field`` names the input."""

    def __init__(self, message: str, field: str = "callback_url"):
        super().__init__(message)
        self.field = field


def parse_secret(secret: str) -> bytes:
    """The HMAC key of a ``whsec_<base64>`` secret."""
    if not secret.startswith(SECRET_PREFIX):
        raise WebhookError("a webhook secret has the form whsec_<base64 key>", field="webhook_secret")
    try:
        key = base64.b64decode(secret[len(SECRET_PREFIX):], validate=True)
    except ValueError:
        raise WebhookError("the webhook secret is not valid base64 after whsec_", field="webhook_secret") from None
    if len(key) < 24:
        raise WebhookError("the webhook secret key must have at least 24 bytes", field="webhook_secret")
    return key


def sign(key: bytes, message_id: str, timestamp: int, body: bytes) -> str:
    """``v1,`` + base64 HMAC-SHA256 over ``{id}.{timestamp}.{body}``."""
    digest = hmac.new(key, f"{message_id}.{timestamp}.".encode() + body, hashlib.sha256).digest()
    return "v1," + base64.b64encode(digest).decode("ascii")


def signature_headers(key: bytes, message_id: str, timestamp: int, body: bytes) -> dict[str, str]:
    return {"webhook-id": message_id, "webhook-timestamp": str(timestamp),
            "webhook-signature": sign(key, message_id, timestamp, body), "content-type": "application/json"}


def _address_allowed(address: str) -> bool:
    ip = ipaddress.ip_address(address.split("%", 1)[0])
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return not (ip.is_loopback or ip.is_private or ip.is_link_local or ip.is_multicast or ip.is_reserved
                or ip.is_unspecified)


def check_callback_url(url: str, *, allow_private: bool = False, resolve: bool = True) -> None:
    """Raise :class:`WebhookError` unless ``url`` is http(s) to a public address."""
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise WebhookError("callback_url must be an absolute http:// or https:// URL")
    if parts.username or parts.password:
        raise WebhookError("callback_url must not carry credentials")
    if allow_private:
        return
    host = parts.hostname
    try:
        addresses = [host] if _is_ip(host) else (
            [info[4][0] for info in socket.getaddrinfo(host, parts.port or 443, type=socket.SOCK_STREAM)]
            if resolve else [])
    except socket.gaierror:
        raise WebhookError(f"callback_url host {host!r} does not resolve") from None
    if not all(_address_allowed(a) for a in addresses):
        raise WebhookError("callback_url points to a loopback, private or reserved address")


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


@dataclass(frozen=True)
class _Response:
    status: int | None
    error: str | None


def _post(url: str, body: bytes, headers: dict[str, str], timeout: float) -> _Response:
    request = urllib.request.Request(url, data=body, headers=headers, method="POST")
    try:
        with urllib.request.urlopen(request, timeout=timeout) as response:  # noqa: S310 - URL checked
            return _Response(response.status, None)
    except urllib.error.HTTPError as exc:
        return _Response(exc.code, None)
    except (urllib.error.URLError, OSError) as exc:
        reason = getattr(exc, "reason", exc)
        return _Response(None, type(reason).__name__ if not isinstance(reason, str) else reason)


def deliver(url: str, payload: dict[str, Any], *, secret: str, message_id: str, max_attempts: int = 5,
            base_delay: float = 2.0, max_delay: float = 300.0, timeout: float = 10.0, allow_private: bool = False,
            send: Callable[[str, bytes, dict, float], _Response] = _post,
            sleep: Callable[[float], None] = time.sleep, clock: Callable[[], float] = time.time,
            on_attempt: Callable[[list[dict]], None] | None = None) -> list[dict]:
    """POST ``payload`` signed, retrying with exponential backoff; returns the attempts.

    Each attempt is {"attempt", "at" (RFC 3339), "status_code", "error", "duration_ms",
    "delivered"}; the list stops at the first 2xx, at a final 4xx or after ``max_attempts``.
    ``on_attempt(attempts)`` is called after each attempt (to store them as they happen).
    """
    key = parse_secret(secret)
    body = json.dumps(payload, separators=(",", ":"), sort_keys=True).encode()
    attempts: list[dict] = []
    for number in range(1, max_attempts + 1):
        started = clock()
        try:
            check_callback_url(url, allow_private=allow_private)
            response = send(url, body, signature_headers(key, message_id, int(started), body), timeout)
        except WebhookError as exc:
            response = _Response(None, str(exc))
        delivered = response.status is not None and 200 <= response.status < 300
        attempts.append({"attempt": number, "at": datetime.fromtimestamp(started, timezone.utc).isoformat(),
                         "status_code": response.status, "error": response.error,
                         "duration_ms": round(1000.0 * (clock() - started), 1), "delivered": delivered})
        if on_attempt is not None:
            on_attempt(list(attempts))
        final = response.status is not None and response.status not in RETRY_STATUS
        if delivered or final or number == max_attempts:
            break
        sleep(min(base_delay * 2.0 ** (number - 1), max_delay))
    return attempts
