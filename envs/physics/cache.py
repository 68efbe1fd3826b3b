"""The one cache of what the physics builds per scene or model (settle and executor
engines, canonical MJX models): an entry lives as long as its owner."""

from __future__ import annotations

import weakref
from typing import Any, Callable

_CACHE: dict = {}


def cached(owner, kind: str, key, build: Callable[[], Any]):
    """`build()` for (owner, kind, key), built on first use and dropped with `owner`."""
    full = (id(owner), kind, key)
    if full not in _CACHE:
        _CACHE[full] = build()
        weakref.finalize(owner, _CACHE.pop, full, None)
    return _CACHE[full]


def cached_count(kind: str) -> int:
    """Entries of `kind` held by `cached`."""
    return sum(k[1] == kind for k in _CACHE)
