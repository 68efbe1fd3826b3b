"""The simulator's one cache: what is built per scene, model or argument signature.

Everything the simulator builds once and reuses lives in `CACHE`, one `Cache` owned by
this floor: settle and executor engines, canonical MJX models and stacked Worlds,
compiled MJX programs, the camera's observers and its C ray-casting setups. An entry is
keyed by (kind, its owners' identities, a key) and has one eviction policy:

- it is dropped when any of its owners (a Scene, an MjModel) is garbage-collected;
- each kind holds at most its capacity (`CAPACITY`, None: unbounded); past it the least
  recently used entry of that kind is dropped.
"""

from __future__ import annotations

import weakref
from collections import OrderedDict
from typing import Any, Callable, Mapping, Sequence

# Entries each kind may hold (the least recently used go first); a kind not named here is
# bounded only by its owners' lifetimes.
CAPACITY = {
    "world": 8,  # stacked Worlds (envs.physics.world.cached_world)
    "program": 16,  # compiled MJX programs (envs.sim.programs)
    "observer": 16,  # jitted camera observers (envs.world.camera)
    "c_rays": 128,  # C ray-casting setups, about 0.5 MB each: a closed-loop chunk's scenes fit
}


class Cache:
    """Get-or-build store with owner lifetimes and per-kind LRU capacities (module doc)."""

    def __init__(self, capacity: Mapping[str, int | None] = CAPACITY):
        self.capacity = dict(capacity)  # kind -> most entries held (None: unbounded)
        self._entries: OrderedDict = OrderedDict()  # (kind, owner ids, key) -> value

    def get_or_build(self, kind: str, key, build: Callable[[], Any],
                     owners: Sequence[object] = ()) -> Any:
        """The entry (kind, owners, key), built by `build()` on first use.

        owners: objects whose collection drops the entry (compared by identity; they must
        accept weak references). key: hashable, what else the built value depends on.
        """
        full = (kind, tuple(id(o) for o in owners), key)
        if full in self._entries:
            self._entries.move_to_end(full)
            return self._entries[full]
        value = build()
        self._entries[full] = value
        for owner in owners:
            weakref.finalize(owner, self._entries.pop, full, None)
        limit = self.capacity.get(kind)
        if limit is not None:
            held = [k for k in self._entries if k[0] == kind]
            for old in held[:max(0, len(held) - limit)]:
                del self._entries[old]
        return value

    def size(self, kind: str | None = None) -> int:
        """Entries held (of `kind`, or of every kind)."""
        return sum(kind is None or k[0] == kind for k in self._entries)

    def clear(self, kind: str | None = None) -> None:
        """Drops the entries of `kind` (None: every entry)."""
        for k in [k for k in self._entries if kind is None or k[0] == kind]:
            del self._entries[k]


CACHE = Cache()  # the simulator's cache (module docstring)
