"""Importer and exporter of the GoFAR / WGCSL ``buffer.pkl`` format.

- :func:`load_gofar_pickle` / :func:`save_gofar_pickle`: a pickled dict
  ``'o' [N, T+1, obs]``, ``'ag' [N, T+1, goal]``, ``'g' [N, T, goal]``,
  ``'u' [N, T, act]`` to and from :class:`EpisodicDataset`.
- the file is read by :class:`~torchrl_gofar.data._safe_pickle.RestrictedUnpickler`,
  which rebuilds only numpy arrays and plain containers; declared lengths,
  nesting depth and the sizes asked of its constructors are checked before
  anything is built.

Its public names are importable from :mod:`torchrl_gofar.data`.
"""

from __future__ import annotations

import io
import os
import pickle
import reprlib
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchrl_gofar._atomic import atomic_path
from torchrl_gofar.data._import_common import _file_sha256, _naming
from torchrl_gofar.data._safe_pickle import RestrictedUnpickler, _scan_pickle
from torchrl_gofar.data.dataset import (
    DatasetError,
    DatasetTaskMismatchError,
    EpisodicDataset,
)
from torchrl_gofar.envs.registry import GoalTask, get_task

__all__ = ["load_gofar_pickle", "save_gofar_pickle"]


def _check_pickle_lengths(path: Path, data: bytes) -> None:
    """Refuse a pickle whose opcodes declare more bytes than the file holds, nest too deep,
    or point past their memo (:func:`~torchrl_gofar.data._safe_pickle._scan_pickle`).

    The unpickler allocates a declared length before reading it (a 60-byte file
    can ask for 10 TiB: ``MemoryError``); ``pickletools.genops`` over the bytes in
    memory reads at most what is there, so the scan itself is bounded.
    """
    try:
        _scan_pickle(data)
    except DatasetError as err:
        raise DatasetError(f"{path}: {err}") from None


def _safe_pickle_load(path: Path) -> Any:
    """The object pickled in ``path``, read by :class:`RestrictedUnpickler`; one-line errors."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise DatasetError(f"cannot read {path}: {err.strerror or err}") from None
    try:
        return RestrictedUnpickler(io.BytesIO(data)).load()
    except pickle.UnpicklingError as err:
        raise pickle.UnpicklingError(f"{path}: {err}") from None
    except DatasetError as err:
        raise DatasetError(f"{path}: {err}") from None
    except (MemoryError, RecursionError, OverflowError) as err:
        raise DatasetError(
            f"{path}: the pickle could not be rebuilt ({type(err).__name__}); refused"
        ) from None
    except (EOFError, ValueError, TypeError, KeyError, IndexError, AttributeError) as err:
        raise DatasetError(
            f"{path} is not a valid (or is a truncated) pickle: {type(err).__name__}: {err}"
        ) from None


def _key_name(key: Any) -> str:
    """A buffer key for a message: a string as is, anything else shortened (never a huge repr)."""
    return key if isinstance(key, str) else reprlib.repr(key)


def load_gofar_pickle(
    path: str | os.PathLike,
    task: str | GoalTask,
    *,
    metadata: Mapping[str, Any] | None = None,
    allow_nonfinite: bool = False,
) -> EpisodicDataset:
    """Load a GoFAR / WGCSL ``buffer.pkl`` without executing pickle code.

    Args:
        path: the pickle file: a dict with ``'o'`` ``[N, T+1, obs]``, ``'ag'``
            ``[N, T+1, goal]``, ``'g'`` ``[N, T, goal]`` and ``'u'`` ``[N, T, act]``
            (other keys are ignored and listed in the metadata).
        task: the task the buffer was collected on; its dims are checked.
        metadata: extra user metadata.
        allow_nonfinite: accept NaN / inf (refused by default, naming the key and row).

    Rewards and ``is_success`` are recomputed with the task's functions of
    (next achieved goal, goal); episodes are never terminated (truncated at T).

    Raises:
        pickle.UnpicklingError: the file references a forbidden global.
        DatasetError / DatasetTaskMismatchError: bad content or shapes.
    """
    task = get_task(task)
    path = Path(path)
    obj = _safe_pickle_load(path)
    if not isinstance(obj, Mapping):
        raise DatasetError(f"{path} holds a {type(obj).__name__}; expected a dict of arrays.")
    missing = [k for k in ("o", "ag", "g", "u") if k not in obj]
    if missing:
        raise DatasetError(f"{path} lacks the keys {missing} (has {sorted(map(_key_name, obj))}).")
    arrays = {}
    for key in ("o", "ag", "g", "u"):
        value = obj[key]
        if not isinstance(value, np.ndarray) or value.dtype.kind not in "biuf":
            raise DatasetError(f"{path}: {key!r} must be a numeric numpy array.")
        if value.ndim != 3:
            raise DatasetError(f"{path}: {key!r} has shape {list(value.shape)}; expected 3 dims.")
        arrays[key] = value
    n, steps = arrays["u"].shape[:2]
    want = {
        "o": (n, steps + 1, task.obs_dim, "obs_dim"),
        "ag": (n, steps + 1, task.goal_dim, "goal_dim"),
        "g": (n, steps, task.goal_dim, "goal_dim"),
        "u": (n, steps, task.action_dim, "action_dim"),
    }
    for key, (e, t, dim, dim_name) in want.items():
        shape = arrays[key].shape
        if shape[:2] != (e, t):
            raise DatasetError(
                f"{path}: {key!r} has shape {list(shape)}; expected [{e}, {t}, ...] "
                f"(N={n} episodes of T={steps} steps from 'u')."
            )
        if shape[2] != dim:
            raise DatasetTaskMismatchError(
                f"{path}: {key!r} has {shape[2]} features but task {task.name!r} has "
                f"{dim_name}={dim}."
            )
    if steps != task.max_steps:
        warnings.warn(
            f"{path} has episodes of {steps} steps; task {task.name!r} runs {task.max_steps}.",
            stacklevel=2,
        )
    meta = {
        "policy": "unknown (imported GoFAR/WGCSL buffer)",
        "source": {
            "format": "gofar_pickle",
            "path": str(path.absolute()),
            "sha256": _file_sha256(path),
            "ignored_keys": sorted(_key_name(k) for k in obj if k not in ("o", "ag", "g", "u")),
        },
    }
    meta.update(metadata or {})
    with _naming(path):
        return EpisodicDataset.from_episodes(
            arrays["o"],
            arrays["ag"],
            arrays["g"],
            arrays["u"],
            task=task,
            metadata=meta,
            allow_nonfinite=allow_nonfinite,
        )


def save_gofar_pickle(
    dataset: EpisodicDataset, path: str | os.PathLike, *, overwrite: bool = False
) -> Path:
    """Write a fixed-length-episode dataset as a GoFAR / WGCSL ``buffer.pkl`` (float32).

    The file (pickle protocol 4, a dict of numpy arrays ``'o'``, ``'ag'``,
    ``'g'``, ``'u'``) is written to a temporary sibling, fsync'ed and renamed.
    Rewards, flags and metadata are not part of that format. Files written
    with numpy 2 need numpy >= 1.26 to be read back.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists; pass overwrite=True to replace it.")
    lengths = dataset.episode_length
    steps = int(lengths[0])
    if not bool((lengths == steps).all()):
        raise DatasetError(
            "the GoFAR pickle format needs fixed-length episodes; this dataset has lengths "
            f"{int(lengths.min())}..{int(lengths.max())}."
        )
    e = dataset.num_episodes
    data = dataset.data

    def episodes(key, with_last_next: bool) -> np.ndarray:
        cur = data.get(key).detach().cpu().reshape(e, steps, -1)
        if with_last_next:
            last = data.get(("next", key)).detach().cpu().reshape(e, steps, -1)[:, -1:]
            cur = torch.cat([cur, last], 1)
        return np.ascontiguousarray(cur.numpy(), dtype=np.float32)

    buffer = {
        "o": episodes("observation", True),
        "ag": episodes("achieved_goal", True),
        "g": episodes("desired_goal", False),
        "u": episodes("action", False),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        pickle.dump(buffer, f, protocol=4)
    return path
