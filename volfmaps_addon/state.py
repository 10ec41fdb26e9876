"""Session state kept outside Blender data: the core's cache and the last match per object pair.

Undo does not touch it; entries are keyed by content hashes, so an edited mesh never reuses a stale
result.
"""

from __future__ import annotations

from dataclasses import dataclass

#: core.match(cache=...) storage: tetrahedralisations and eigenbases by mesh content hash.
CORE_CACHE: dict = {}


class LayeredCache:
    """The session cache in front of a :class:`core.DiskCache`: reads fall through, writes go to both."""

    def __init__(self, memory: dict, disk) -> None:
        self.memory, self.disk = memory, disk

    def __contains__(self, key) -> bool:
        return key in self.memory or key in self.disk

    def __getitem__(self, key):
        if key not in self.memory:
            self.memory[key] = self.disk[key]
        return self.memory[key]

    def __setitem__(self, key, value) -> None:
        self.memory[key] = value
        self.disk[key] = value


def core_cache(directory: str = ""):
    """The cache operators pass to the core: the session dict, backed by ``directory`` when given.

    fTetWild gives a different tet mesh on every run; a kept folder makes results repeat across
    Blender sessions.
    """
    if not directory:
        return CORE_CACHE
    from ..core import DiskCache

    return LayeredCache(CORE_CACHE, DiskCache(directory))


@dataclass
class StoredMatch:
    """A match result with what it was computed from."""

    key: tuple
    result: object


#: (source object name, target object name) -> StoredMatch
MATCHES: dict = {}


def clear() -> None:
    """Forget everything (on unregister, and in tests)."""
    CORE_CACHE.clear()
    MATCHES.clear()
