"""Atomic file writes: a file is either its old content, its complete new content, or absent.

Every writer in the package (checkpoints, collection shards, importers'
outputs, run summaries, planners) goes through :func:`atomic_path`: write to
a temporary name beside the target, flush it to disk, then ``os.replace``. On
any error (a full disk raises ``OSError`` or, from ``torch.save``,
``RuntimeError``) the temporary file is removed and the error propagates, so
each caller turns it into its own message.

The temporary name is ``.<name>.partial-<pid>-<12 hex>``: unique per process
and call (two writers of one path never share a temporary), hidden, and
recognisable as a leftover of a dead writer by its pid.
"""

from __future__ import annotations

import errno
import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_path", "atomic_write_text", "temp_name"]


def temp_name(path: str | os.PathLike) -> Path:
    """A fresh temporary path beside ``path`` (see the module docstring)."""
    path = Path(path)
    return path.with_name(f".{path.name}.partial-{os.getpid()}-{uuid.uuid4().hex[:12]}")


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_path(path: str | os.PathLike, *, fsync: bool = True) -> Iterator[Path]:
    """Yield a temporary path to write; on exit it replaces ``path`` atomically.

    >>> import tempfile, pathlib
    >>> target = pathlib.Path(tempfile.mkdtemp()) / "out.txt"
    >>> with atomic_path(target) as tmp:
    ...     _ = tmp.write_text("done")
    >>> target.read_text(), sorted(p.name for p in target.parent.iterdir())
    ('done', ['out.txt'])
    """
    path = Path(path)
    tmp = temp_name(path)
    try:
        yield tmp
        if fsync:
            _fsync_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically (UTF-8)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_failure_hint(err: BaseException) -> str:
    """Why a write most likely failed, in words: a file-size limit or a full disk.

    An ``OSError`` carries its errno; torch's writer raises a ``RuntimeError`` without
    one, so there a finite ``ulimit -f`` is named as the likely cause.
    """
    if getattr(err, "errno", None) == errno.EFBIG:
        return "the file exceeds the file-size limit (ulimit -f)."
    import resource  # POSIX only: imported where used (the module is read on any platform)

    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if getattr(err, "errno", None) is None and limit != resource.RLIM_INFINITY:
        return f"is the file-size limit (ulimit -f: {limit} bytes) too small, or the disk full?"
    return "is the disk full?"
