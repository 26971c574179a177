"""``Recent``: a small keyed store of the values built most recently, oldest dropped first
(the compiled programs of the objective and of the strategies, the prepared scenarios of an
objective)."""

from __future__ import annotations

from collections.abc import Callable, Hashable


class Recent:
    """The ``size`` values used most recently, by key: ``get(key, build)`` returns the one
    kept for ``key`` or ``build()``'s, which it keeps, dropping the least recently used."""

    def __init__(self, size: int):
        self.size = size
        self._values: dict = {}

    def get(self, key: Hashable, build: Callable):
        value = self._values.pop(key, None)
        if value is None:
            value = build()
        self._values[key] = value  # most recent last
        while len(self._values) > self.size:
            del self._values[next(iter(self._values))]
        return value

    def clear(self) -> None:
        self._values.clear()

    def __len__(self) -> int:
        return len(self._values)
