"""The errors raised for invalid, corrupted or unwritable episodic datasets.

They live apart from :mod:`torchrl_gofar.data.dataset` so that the modules it is
built from (layout checks, on-disk format, save / load, mixing) can raise them
without importing it; ``dataset`` re-exports every one of them.
"""

from __future__ import annotations

__all__ = [
    "DatasetCorruptedError",
    "DatasetError",
    "DatasetFormatError",
    "DatasetNonFiniteError",
    "DatasetTaskMismatchError",
    "DatasetWriteError",
]


class DatasetError(ValueError):
    """Base class of the errors raised for invalid datasets."""


class DatasetCorruptedError(DatasetError):
    """A saved dataset is incomplete, truncated, modified or otherwise corrupted."""


class DatasetFormatError(DatasetError):
    """A directory is not a dataset of a format version this package reads."""


class DatasetTaskMismatchError(DatasetError):
    """A dataset was collected for another task (or other shapes) than the one asked for."""


class DatasetNonFiniteError(DatasetError):
    """A float column holds NaN or inf (pass ``allow_nonfinite=True`` to accept it)."""


class DatasetWriteError(OSError):
    """A dataset could not be written (e.g. the disk is full); nothing at the target changed."""
