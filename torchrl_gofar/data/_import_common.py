"""Helpers shared by the importers (``import_gofar``, ``import_minari``, ``import_ogbench``).

- :func:`_file_sha256`: the SHA-256 of a source file, read in 8 MiB chunks,
  recorded in each imported dataset's ``metadata["source"]["sha256"]``.
- :func:`_naming`: a context manager that puts the source file's name in front
  of a :class:`DatasetError` raised while building the dataset.
"""

from __future__ import annotations

import contextlib
import hashlib
from pathlib import Path

from torchrl_gofar.data.dataset import DatasetError

_CHUNK = 8 << 20


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


@contextlib.contextmanager
def _naming(path: Path):
    """Put the source file's name in front of a dataset error raised while importing it."""
    try:
        yield
    except DatasetError as err:
        raise type(err)(f"{path}: {err}") from None
