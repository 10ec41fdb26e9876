"""Session state kept outside Blender data: the core's cache and the last match per object pair.

Undo does not touch it; entries are keyed by content hashes, so an edited mesh never reuses a stale
result.
"""

from __future__ import annotations

from dataclasses import dataclass

#: core.match(cache=...) storage: tetrahedralisations and eigenbases by mesh content hash.
CORE_CACHE: dict = {}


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
