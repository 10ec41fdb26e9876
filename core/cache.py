"""A cache for :func:`core.match` that persists on disk, so repeated runs reuse the same tet meshes.

fTetWild does not give the same tet mesh twice for the same surface (wildmeshing/fTetWild#72),
so only a kept tetrahedralisation makes a match repeatable across processes. ``DiskCache`` is a
dict-like store: ``match(..., cache=DiskCache(path))``. Entries are pickles named by a hash of
their key (mesh content hash + the options they depend on). Load only directories you wrote
yourself: unpickling runs code.

Faults are survived: an entry is written to a temporary file and renamed into place (a process killed
mid-write leaves no half entry), each file carries a SHA-256 checksum of its contents and its own key,
and an entry that is truncated, corrupted or not the one asked for is deleted and reported missing, so
the caller recomputes it. Two processes sharing a folder (two Blender instances) take a lock per entry
while they compute it (:meth:`DiskCache.computing`): the second waits, then reads what the first wrote.
The lock is an advisory file lock that the operating system releases when its process dies, so a killed
Blender leaves no stale lock; after ``timeout`` seconds of waiting a process computes on its own.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pickle
import tempfile
import time
from collections.abc import Hashable, Iterator
from pathlib import Path

from .errors import VolFMapsError

__all__ = ["DiskCache"]

_MAGIC = b"VOLFMAPS-CACHE-1\n"


def _try_lock(handle) -> bool | None:
    """Take an exclusive lock on an open file without blocking: True, False (held elsewhere), or None (this
    platform cannot lock files)."""
    try:
        if os.name == "nt":
            import msvcrt

            handle.seek(0)
            msvcrt.locking(handle.fileno(), msvcrt.LK_NBLCK, 1)
        else:
            import fcntl

            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except (BlockingIOError, PermissionError):
        return False
    except (ImportError, OSError):
        return None


def _unlock(handle) -> None:
    with contextlib.suppress(ImportError, OSError):
        if os.name == "nt":
            import msvcrt

            handle.seek(0)
            msvcrt.locking(handle.fileno(), msvcrt.LK_UNLCK, 1)
        else:
            import fcntl

            fcntl.flock(handle.fileno(), fcntl.LOCK_UN)
_BAD = object()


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
        """The value stored under ``key``; KeyError when missing, unreadable or corrupted (then deleted)."""
        path = self._path(key)
        try:
            blob = path.read_bytes()
        except (FileNotFoundError, IsADirectoryError, PermissionError):
            raise KeyError(key) from None
        value = self._decode(blob, key)
        if value is _BAD:
            path.unlink(missing_ok=True)
            raise KeyError(key)
        return value

    @staticmethod
    def _decode(blob: bytes, key: Hashable):
        if not blob.startswith(_MAGIC) or len(blob) < len(_MAGIC) + 32:
            return _BAD
        digest, payload = blob[len(_MAGIC):len(_MAGIC) + 32], blob[len(_MAGIC) + 32:]
        if hashlib.sha256(payload).digest() != digest:
            return _BAD
        try:
            stored_key, value = pickle.loads(payload)
        except Exception:  # noqa: BLE001 - any unpickling failure means a bad entry
            return _BAD
        return value if stored_key == repr(key) else _BAD

    def __setitem__(self, key: Hashable, value) -> None:
        payload = pickle.dumps((repr(key), value), protocol=pickle.HIGHEST_PROTOCOL)
        # write to a temporary file and rename: a crash never leaves a half-written entry
        fd, tmp = tempfile.mkstemp(dir=self.directory, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(_MAGIC + hashlib.sha256(payload).digest() + payload)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self._path(key))
        except OSError as exc:
            Path(tmp).unlink(missing_ok=True)
            raise VolFMapsError(f"cannot write to the cache directory {self.directory}: {exc}") from None
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    @contextlib.contextmanager
    def computing(self, key: Hashable, timeout: float = 900.0, poll: float = 0.1, check=None) -> Iterator[bool]:
        """Hold the lock of ``key`` while computing its value, so that another process sharing this folder
        waits and reuses it instead of computing it again.

        ``check()``, when given, runs at every poll while waiting (a cancel check that raises).

        Yields
        ------
        bool
            True when the lock is held; False when it could not be taken within ``timeout`` seconds or the
            platform has no file locks (the caller then computes without it, as before).
        """
        path = self._path(key).with_suffix(".lock")
        try:
            handle = open(path, "a+b")
        except OSError:
            yield False
            return
        locked = False
        try:
            deadline = time.monotonic() + timeout
            while True:
                locked = _try_lock(handle)
                if locked or locked is None or time.monotonic() > deadline:
                    break
                if check is not None:
                    check()
                time.sleep(poll)
            yield bool(locked)
        finally:
            if locked:
                _unlock(handle)
            handle.close()

    def __len__(self) -> int:
        return sum(1 for _ in self.directory.glob("*.pkl"))

    def clear(self) -> None:
        """Delete every entry."""
        for path in self.directory.glob("*.pkl"):
            path.unlink(missing_ok=True)
        for path in self.directory.glob("*.lock"):
            with contextlib.suppress(OSError):
                path.unlink()
