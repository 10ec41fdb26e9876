"""A cache for :func:`core.match` that persists on disk, so repeated runs reuse the same tet meshes.

fTetWild does not give the same tet mesh twice for the same surface (wildmeshing/fTetWild#72),
so only a kept tetrahedralisation makes a match repeatable across processes. ``DiskCache`` is a
dict-like store: ``match(..., cache=DiskCache(path))``. Entries are pickles named by a hash of
their key (mesh content hash + the options they depend on). Load only directories you wrote
yourself: unpickling runs code.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import tempfile
from collections.abc import Hashable
from pathlib import Path

from .errors import VolFMapsError

__all__ = ["DiskCache"]


class DiskCache:
    """Dict-like cache of pickled values in a directory.

    Parameters
    ----------
    directory : str or Path
        Created if missing.
    """

    def __init__(self, directory: str | os.PathLike) -> None:
        self.directory = Path(directory).expanduser()
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise VolFMapsError(f"cannot create the cache directory {self.directory}: {exc}") from None

    def _path(self, key: Hashable) -> Path:
        return self.directory / (hashlib.sha1(repr(key).encode()).hexdigest() + ".pkl")

    def __contains__(self, key: Hashable) -> bool:
        return self._path(key).is_file()

    def __getitem__(self, key: Hashable):
        path = self._path(key)
        try:
            with open(path, "rb") as fh:
                return pickle.load(fh)
        except FileNotFoundError:
            raise KeyError(key) from None
        except (pickle.UnpicklingError, EOFError, AttributeError, ImportError) as exc:
            raise VolFMapsError(f"the cache entry {path} is unreadable ({exc}); delete it") from None

    def __setitem__(self, key: Hashable, value) -> None:
        # write to a temporary file and rename: a crash never leaves a half-written entry
        fd, tmp = tempfile.mkstemp(dir=self.directory, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                pickle.dump(value, fh, protocol=pickle.HIGHEST_PROTOCOL)
            os.replace(tmp, self._path(key))
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def __len__(self) -> int:
        return sum(1 for _ in self.directory.glob("*.pkl"))

    def clear(self) -> None:
        """Delete every entry."""
        for path in self.directory.glob("*.pkl"):
            path.unlink(missing_ok=True)
