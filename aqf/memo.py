"""A small thread-safe map that keeps the entries stored last (the caches of :mod:`aqf.functional`)."""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Any, Hashable

__all__ = ["RecentCache"]


class RecentCache:
    """At most ``size`` entries; storing one more drops the entry stored longest ago.

    A lookup takes no lock (one dict read is atomic), so a hit costs a dict read; stores
    and eviction are serialised.
    """

    def __init__(self, size: int):
        self._size = size
        self._entries: OrderedDict[Hashable, Any] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: Hashable) -> Any | None:
        """The value stored under ``key``, or None."""
        return self._entries.get(key)

    def put(self, key: Hashable, value: Any) -> None:
        with self._lock:
            self._entries.pop(key, None)
            self._entries[key] = value
            while len(self._entries) > self._size:
                self._entries.popitem(last=False)

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()

    def __len__(self) -> int:
        return len(self._entries)
