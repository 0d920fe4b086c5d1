"""Atomic file writes (a killed run leaves the old file or the new one, never half of one) and the lock that keeps
two runs off one output (:func:`exclusive_lock`)."""

from __future__ import annotations

import fcntl
import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from ocp_snam.errors import InputError


class LockedError(InputError):
    """Another process holds the lock of an output (:func:`exclusive_lock`); the CLI exits 2 with one line."""


@contextmanager
def exclusive_lock(path: str | os.PathLike, field: str = "--out", what: str | None = None,
                   wait: bool = False) -> Iterator[Path]:
    """Hold an exclusive, non-blocking ``fcntl.flock`` on the file ``path`` (created with its folder) for the block.

    A second holder, in this process or another, gets :class:`LockedError` (``field``: "<what> is in use by
    another run (lock <path>)") at once instead of waiting; with ``wait`` it blocks until the lock is free. The lock goes with the file descriptor: it is released
    when the block ends and, by the OS, when the process dies (SIGKILL included), so a killed run leaves no stale
    lock. The lock file itself stays (empty): removing it while another process may have it open would let two
    runs lock two different files of one name. A caller may remove it only where every later run would be refused
    anyway (references.generate does, once the finished dataset exists).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except (BlockingIOError, PermissionError):
            raise LockedError(field, f"{what or path} is in use by another run (lock {path}); wait for it to "
                                     "finish or write elsewhere") from None
        try:
            yield path
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` when the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as indented JSON atomically (NaN is written as ``null``)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(_nan_to_none(obj), indent=2, sort_keys=False) + "\n")


def _nan_to_none(obj: Any) -> Any:
    if isinstance(obj, float) and obj != obj:
        return None
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_nan_to_none(v) for v in obj]
    return obj
