"""Importer and exporter of the GoFAR / WGCSL ``buffer.pkl`` format.

- :func:`load_gofar_pickle` / :func:`save_gofar_pickle`: a pickled dict
  ``'o' [N, T+1, obs]``, ``'ag' [N, T+1, goal]``, ``'g' [N, T, goal]``,
  ``'u' [N, T, act]`` to and from :class:`EpisodicDataset`.
- :class:`RestrictedUnpickler`: the unpickler that reads it, rebuilding only
  numpy arrays and plain containers; the opcodes' declared lengths are checked
  against the file's bytes before anything is unpickled.

Re-exported by :mod:`torchrl_gofar.data.importers`.
"""

from __future__ import annotations

import _compat_pickle
import collections
import importlib
import io
import os
import pickle
import pickletools
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchrl_gofar._atomic import atomic_path
from torchrl_gofar.data._import_common import _file_sha256, _naming
from torchrl_gofar.data.dataset import (
    DatasetError,
    DatasetTaskMismatchError,
    EpisodicDataset,
)
from torchrl_gofar.envs.registry import GoalTask, get_task

__all__ = ["RestrictedUnpickler", "load_gofar_pickle", "save_gofar_pickle"]


def _numpy_internal(submodule: str, name: str):
    # numpy >= 2 keeps these in numpy._core, numpy 1.x in numpy.core; try the
    # new location first so that numpy 2 emits no deprecation warning
    for module in (f"numpy._core.{submodule}", f"numpy.core.{submodule}"):
        try:
            mod = importlib.import_module(module)
        except ImportError:
            continue
        if hasattr(mod, name):
            return getattr(mod, name)
    raise pickle.UnpicklingError(f"this numpy has no {submodule}.{name}")


def _latin1_encode(obj, encoding="latin1"):
    # protocol-2 pickles store bytes as _codecs.encode(str, "latin1")
    if encoding not in ("latin1", "latin-1") or not isinstance(obj, str):
        raise pickle.UnpicklingError(
            f"forbidden call _codecs.encode(..., {encoding!r}): only latin1 byte strings are allowed"
        )
    return obj.encode("latin1")


# (module, name) -> how to resolve it; nothing outside this table is ever imported
_ALLOWED_GLOBALS: dict[tuple[str, str], Callable[[], Any]] = {
    **{
        (f"numpy.{core}.multiarray", "_reconstruct"): (
            lambda: _numpy_internal("multiarray", "_reconstruct")
        )
        for core in ("core", "_core")
    },
    **{
        (f"numpy.{core}.multiarray", "scalar"): (lambda: _numpy_internal("multiarray", "scalar"))
        for core in ("core", "_core")
    },
    **{
        (f"numpy.{core}.numeric", "_frombuffer"): (
            lambda: _numpy_internal("numeric", "_frombuffer")
        )
        for core in ("core", "_core")
    },
    ("numpy", "ndarray"): lambda: np.ndarray,
    ("numpy", "dtype"): lambda: np.dtype,
    ("collections", "OrderedDict"): lambda: collections.OrderedDict,
    ("builtins", "set"): lambda: set,
    ("builtins", "frozenset"): lambda: frozenset,
    ("builtins", "bytearray"): lambda: bytearray,
    ("_codecs", "encode"): lambda: _latin1_encode,
}


class RestrictedUnpickler(pickle.Unpickler):
    """An unpickler that only rebuilds numpy arrays / dtypes / scalars and plain containers.

    Any other global (a class or a function, e.g. ``os.system`` reached via
    ``__reduce__``) is refused with a :class:`pickle.UnpicklingError` naming
    it, before anything is imported or called. Persistent ids are refused too.
    """

    def find_class(self, module: str, name: str):
        # protocol < 3 pickles name Python 2 modules (e.g. __builtin__.set);
        # map them as pickle.Unpickler.find_class does, then look them up
        if (module, name) in _compat_pickle.NAME_MAPPING:
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        elif module in _compat_pickle.IMPORT_MAPPING:
            module = _compat_pickle.IMPORT_MAPPING[module]
        resolve = _ALLOWED_GLOBALS.get((module, name))
        if resolve is None:
            raise pickle.UnpicklingError(
                f"forbidden global {module}.{name} in the pickle: only numpy arrays and plain "
                "containers are allowed (refusing to load a file that could execute code)."
            )
        return resolve()

    def persistent_load(self, pid):
        raise pickle.UnpicklingError("forbidden persistent id in the pickle.")


def _check_pickle_lengths(path: Path, data: bytes) -> None:
    """Refuse a pickle whose opcodes declare more bytes than the file holds.

    The unpickler allocates a declared length before reading it (a 60-byte file
    can ask for 10 TiB: ``MemoryError``); ``pickletools.genops`` over the bytes in
    memory reads at most what is there, so the scan itself is bounded.
    """
    try:
        for _ in pickletools.genops(io.BytesIO(data)):
            pass
    except ValueError as err:
        raise DatasetError(
            f"{path} is not a valid pickle ({err}); refused before allocating anything "
            "(a truncated, corrupt or crafted file)."
        ) from None


def _safe_pickle_load(path: Path) -> Any:
    data = path.read_bytes()
    _check_pickle_lengths(path, data)
    try:
        # arrays are rebuilt from bytes present in the file: numpy checks their sizes
        return RestrictedUnpickler(io.BytesIO(data)).load()
    except pickle.UnpicklingError as err:
        raise pickle.UnpicklingError(f"{path}: {err}") from None
    except (EOFError, ValueError, TypeError, KeyError, IndexError, AttributeError) as err:
        raise DatasetError(
            f"{path} is not a valid (or is a truncated) pickle: {type(err).__name__}: {err}"
        ) from None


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
        raise DatasetError(f"{path} lacks the keys {missing} (has {sorted(map(str, obj))}).")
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
            "ignored_keys": sorted(str(k) for k in obj if k not in ("o", "ag", "g", "u")),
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
