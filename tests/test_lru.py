"""The per-size caches' least-recently-used map (retarget._lru)."""

import pytest

from retarget._lru import LockedLRU


def test_locked_lru_keeps_the_most_recent_entries():
    cache = LockedLRU(2)
    cache.put("a", 1)
    cache.put("b", 2)
    assert cache.get("a") == 1  # now the most recent
    cache.put("c", 3)  # drops b, the least recent
    assert cache.get("b") is None and [k for k, _ in cache.items()] == ["a", "c"]
    cache.put("a", 4)
    assert cache.items() == [("c", 3), ("a", 4)] and len(cache) == 2
    cache.clear()
    assert len(cache) == 0 and cache.get("a") is None
    with pytest.raises(ValueError, match="size"):
        LockedLRU(0)
