"""API keys: made here, stored as a hash, checked on every request (the CLI and the API share this).

A key is ``aqf_<id>_<secret>``: ``id`` (12 hex digits) finds the record, ``secret`` (43
URL-safe characters, 256 random bits) is checked against its SHA-256 in constant time. The
secret itself is shown once, when the key is made, and never stored. A fast hash is enough
for a random secret of this size (no dictionary to guess from); a revoked key fails at
its next request, as nothing is cached.
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
from typing import Any

from ..store.base import JobStore

KEY_PATTERN = re.compile(r"aqf_(?P<id>[0-9a-f]{12})_(?P<secret>[A-Za-z0-9_-]{43})")
NAME_PATTERN = re.compile(r"[A-Za-z0-9._-]{1,200}")


def _digest(secret: str) -> str:
    return hashlib.sha256(secret.encode("ascii")).hexdigest()


def create_key(store: JobStore, *, name: str, tenant: str | None = None) -> tuple[dict[str, Any], str]:
    """A new key of ``tenant`` (default: ``name``): its record and the key itself (shown once)."""
    tenant = tenant or name
    for what, value in (("name", name), ("tenant", tenant)):
        if not NAME_PATTERN.fullmatch(value):
            raise ValueError(f"{what} {value!r}: use 1-200 letters, digits, '.', '_' or '-'")
    key_id, secret = secrets.token_hex(6), secrets.token_urlsafe(32)
    record = store.create_api_key(key_id, name=name, tenant=tenant, secret_sha256=_digest(secret))
    return record, f"aqf_{key_id}_{secret}"


def tenant_of(store: JobStore, key: str) -> str | None:
    """The tenant of an active key, or None (unknown, malformed, revoked or wrong secret)."""
    m = KEY_PATTERN.fullmatch(key)
    if m is None:
        return None
    record = store.get_api_key(m["id"])
    if record is None or record["revoked_at"] is not None:
        return None
    if not hmac.compare_digest(record["secret_sha256"], _digest(m["secret"])):
        return None
    return str(record["tenant"])


def find_key(store: JobStore, id_or_name: str) -> list[dict[str, Any]]:
    """The active keys with this id, or else this name."""
    active = [k for k in store.list_api_keys() if k["revoked_at"] is None]
    return [k for k in active if k["id"] == id_or_name] or [k for k in active if k["name"] == id_or_name]
