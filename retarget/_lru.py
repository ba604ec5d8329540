"""A small least-recently-used map shared between threads, for the per-size caches.

The library keeps, per image size or sparsity pattern, what a job of that size would make
again (assembly plans, orderings, index maps, located maps, condition estimates). Each is
read and filled by any thread; a value is made outside the lock, so two threads may both
make it, and either copy is right.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Hashable
from typing import Generic, TypeVar

Value = TypeVar("Value")


class LockedLRU(Generic[Value]):
    """At most ``size`` entries, the least recently read or written dropped first.

    Parameters
    ----------
    size : int
        Largest number of entries, >= 1.
    """

    def __init__(self, size: int):
        if size < 1:
            raise ValueError(f"size must be at least 1, got {size!r}")
        self.size = size
        self._entries: OrderedDict[Hashable, Value] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: Hashable) -> Value | None:
        """The value of ``key`` (now the most recent), or None."""
        with self._lock:
            value = self._entries.get(key)
            if value is not None:
                self._entries.move_to_end(key)
            return value

    def put(self, key: Hashable, value: Value) -> None:
        """Keep ``value`` under ``key`` as the most recent entry."""
        with self._lock:
            self._entries[key] = value
            self._entries.move_to_end(key)
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)

    def items(self) -> list[tuple[Hashable, Value]]:
        """The entries, least recent first (a copy)."""
        with self._lock:
            return list(self._entries.items())

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()

    def __len__(self) -> int:
        with self._lock:
            return len(self._entries)
