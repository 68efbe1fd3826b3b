"""The simulator's one cache: get-or-build, owner lifetimes, per-kind LRU capacity."""

import gc

from envs.sim.cache import Cache


class Owner:
    """Something weakly referenceable that owns entries."""


def test_builds_once_per_key_and_owner():
    cache, calls = Cache({}), []
    owner = Owner()
    build = lambda: calls.append(1) or len(calls)  # noqa: E731
    assert cache.get_or_build("k", "a", build, (owner,)) == 1
    assert cache.get_or_build("k", "a", build, (owner,)) == 1
    assert cache.get_or_build("k", "b", build, (owner,)) == 2
    assert cache.get_or_build("k", "a", build, (Owner(),)) == 3  # another owner
    assert cache.size("k") >= 2 and cache.size("other") == 0


def test_entries_go_with_their_owner():
    cache = Cache({})
    owner = Owner()
    cache.get_or_build("k", 0, lambda: "value", (owner,))
    assert cache.size() == 1
    del owner
    gc.collect()
    assert cache.size() == 0


def test_capacity_drops_least_recently_used_of_its_kind():
    cache = Cache({"small": 2})
    for k in range(2):
        cache.get_or_build("small", k, lambda: k)
    cache.get_or_build("other", 0, lambda: 0)
    cache.get_or_build("small", 0, lambda: "rebuilt")  # a hit: 0 is now the most recent
    cache.get_or_build("small", 2, lambda: 2)  # drops 1
    assert cache.size("small") == 2 and cache.size("other") == 1
    assert cache.get_or_build("small", 0, lambda: "rebuilt") == 0
    assert cache.get_or_build("small", 1, lambda: "rebuilt") == "rebuilt"


def test_clear():
    cache = Cache({})
    cache.get_or_build("a", 0, lambda: 0)
    cache.get_or_build("b", 0, lambda: 0)
    cache.clear("a")
    assert cache.size() == 1
    cache.clear()
    assert cache.size() == 0
