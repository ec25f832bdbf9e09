"""What a clone works out from the source alone, kept for the next target with the same source.

A build farm clones one rig onto many heads; a batch worker keeps one of these per source
(fmc_pipeline/batch/worker.py), so the source's skin, mesh graph, eye and lip contours, their
side labels and the moving vertices are worked out once, not once per target. Every entry is
the very value the first target's clone computed (the same arrays, never recomputed), and the
warnings its making gave are replayed into each later clone's report in their place, so a
clone with the cache returns exactly what one without it returns.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Hashable
from typing import Any

import numpy as np


class SourceCache:
    """Source-side values of :func:`fmc_pipeline.cloning.clone.clone` by key.

    Bound to one source face (its points array): handed another face, it forgets what it held
    rather than return the old face's values.
    """

    def __init__(self) -> None:
        self._points: np.ndarray | None = None
        self._values: dict[Hashable, tuple[Any, tuple[str, ...]]] = {}

    def get(self, points: np.ndarray, key: Hashable,
            make: Callable[[list[str]], Any], warnings: list[str]) -> Any:
        """``make(warnings)`` the first time ``key`` is asked for on this face; its value and
        the warnings it appended are kept, and the warnings are appended again on every hit."""
        if self._points is not points:
            self._points, self._values = points, {}
        if key not in self._values:
            emitted: list[str] = []
            self._values[key] = (_frozen(make(emitted)), tuple(emitted))
        value, emitted = self._values[key]
        warnings.extend(emitted)
        return value

    def __len__(self) -> int:
        return len(self._values)


def _frozen(value: Any) -> Any:
    """The arrays in ``value`` made read-only: a later clone that wrote into a kept array would
    change what every following target gets, so such a write raises instead."""
    if isinstance(value, np.ndarray):
        value.setflags(write=False)
    elif isinstance(value, tuple | list):
        for item in value:
            _frozen(item)
    elif isinstance(value, dict):
        for item in value.values():
            _frozen(item)
    elif hasattr(value, "__dict__"):  # an Opening, a MeshGraph: their arrays
        for item in vars(value).values():
            if isinstance(item, np.ndarray):
                item.setflags(write=False)
    return value


def parts_key(parts: dict[str, np.ndarray]) -> tuple[tuple[str, str], ...]:
    """The source's parts as a key (they decide its skin): names and a digest of the indices."""
    return tuple(sorted((name, hashlib.blake2b(np.ascontiguousarray(indices, dtype=np.int64)
                                               .tobytes(), digest_size=16).hexdigest())
                        for name, indices in parts.items()))


def once(cache: SourceCache | None, points: np.ndarray, key: Hashable,
         make: Callable[[list[str]], Any], warnings: list[str]) -> Any:
    """``make(warnings)``, through ``cache`` when there is one."""
    if cache is None:
        return make(warnings)
    return cache.get(points, key, make, warnings)
