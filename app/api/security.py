"""Who is calling: the tenant from the Bearer key, and how often it may call.

Every /v1 route depends on :func:`authenticated_tenant`: ``Authorization: Bearer <key>``
(:mod:`app.domain.keys`) names the tenant, or the answer is 401 with ``WWW-Authenticate``.
With ``AQF_AUTH=disabled`` (allowed on a loopback address only, see :mod:`app.cli`) every
request is the tenant :data:`LOCAL_TENANT`. Each tenant has a request budget per minute
(``AQF_QUOTA_REQUESTS_PER_MINUTE``, per server process): over it, 429 with ``Retry-After``.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from ..domain.keys import tenant_of
from ..problems import ProblemError, field_error
from ..settings import Settings
from ..store.base import JobStore

LOCAL_TENANT = "local"
_bearer = HTTPBearer(auto_error=False, description="an API key made by `aqf keys create`")


def unauthorized(reason: str, *, invalid_token: bool) -> ProblemError:
    challenge = 'Bearer realm="aqf"' + (', error="invalid_token"' if invalid_token else "")
    return ProblemError(401, reason, errors=[field_error("authorization", reason)],
                        headers={"WWW-Authenticate": challenge})


class RateLimiter:
    """A token bucket per tenant: ``per_minute`` requests a minute, in bursts of at most ``per_minute``."""

    def __init__(self, per_minute: int):
        self.rate = per_minute / 60.0
        self.capacity = float(per_minute)
        self._buckets: dict[str, tuple[float, float]] = {}
        self._lock = threading.Lock()

    def take(self, tenant: str) -> float:
        """Spend one request of ``tenant``: 0 when allowed, else the seconds until one is."""
        now = time.monotonic()
        with self._lock:
            tokens, last = self._buckets.get(tenant, (self.capacity, now))
            tokens = min(self.capacity, tokens + (now - last) * self.rate)
            if tokens >= 1.0:
                self._buckets[tenant] = (tokens - 1.0, now)
                return 0.0
            self._buckets[tenant] = (tokens, now)
            return (1.0 - tokens) / self.rate


def tenant_for(settings: Settings, store: JobStore, key: str | None) -> str | None:
    """The tenant a key (None: no key given) stands for, or None."""
    if settings.auth == "disabled":
        return LOCAL_TENANT
    return None if key is None else tenant_of(store, key)


def bearer_key(authorization: str | None) -> str | None:
    """The key of an ``Authorization: Bearer <key>`` header value."""
    scheme, _, key = (authorization or "").partition(" ")
    return key.strip() or None if scheme.lower() == "bearer" else None


def authenticated_tenant(
    request: Request, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> str:
    """The tenant of the request (401 without a valid key, 429 over the request budget)."""
    settings = request.app.state.settings
    key = None if credentials is None else credentials.credentials
    tenant = tenant_for(settings, request.app.state.store, key)
    if tenant is None:
        if key is None:
            raise unauthorized("an API key is required: Authorization: Bearer <key>", invalid_token=False)
        raise unauthorized("the API key is unknown, malformed or revoked", invalid_token=True)
    wait = request.app.state.rate_limiter.take(tenant)
    if wait > 0:
        seconds = max(1, math.ceil(wait))
        raise ProblemError(429, f"more than {settings.quota_requests_per_minute} requests per minute "
                                "(AQF_QUOTA_REQUESTS_PER_MINUTE)",
                           errors=[field_error("request", f"rate limit; retry after {seconds} s")],
                           headers={"Retry-After": str(seconds)})
    return tenant


TenantDep = Annotated[str, Depends(authenticated_tenant)]
