"""Crash-safe file primitives: atomic writes, fsync, checksums and ``fcntl`` locks.

The package's one implementation of each: the episode store (``admitdiff.data.store``), exports, results and
the study's bookkeeping all write through :func:`atomic_write_bytes`, so a reader sees a whole old file or a
whole new one, never a partial write (SIGKILL and power loss included, as far as fsync reaches).
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

__all__ = ["atomic_write_bytes", "fsync_path", "sha256_file", "flock", "owner_lock"]


def fsync_path(path: Path) -> None:
    """fsync a file or a folder (a folder's fsync makes a rename inside it durable)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old or the new file, never a partial one (temp file,
    fsync, rename, fsync of the folder). The package's one atomic file write: stores, exports, results."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    fsync_path(path.parent)


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


@contextmanager
def flock(path: Path, *, blocking: bool = True) -> Iterator[bool]:
    """Exclusive ``fcntl.flock`` on ``path`` (created if needed); yields False if non-blocking and busy."""
    fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except BlockingIOError:
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


@contextmanager
def owner_lock(tmp_root: Path) -> Iterator[str]:
    """Hold ``flock`` on a fresh ``<tmp_root>/<uuid>.lock``; yields the uuid naming the temp folder.

    The inode check closes a race with a cleaner that grabbed and unlinked the new lock file between our
    ``open`` and ``flock``: then the lock we hold is on an unlinked inode and we retry with a new name.
    """
    while True:
        name = uuid.uuid4().hex
        path = tmp_root / f"{name}.lock"
        fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            try:
                same = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                try:
                    yield name
                finally:
                    path.unlink(missing_ok=True)
                return
        finally:
            os.close(fd)
