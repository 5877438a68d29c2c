"""Saving an episodic dataset to its directory atomically, and loading it back checked.

:func:`_save` and :func:`_load` are the bodies of :meth:`EpisodicDataset.save`
and :meth:`EpisodicDataset.load`. A save writes everything into a hidden
temporary sibling directory (disk blocks reserved before any write through the
memory map, every file fsync'ed, ``metadata.json`` last), then renames it into
place; a load checks the directory, ``metadata.json``, the files' sizes, the
content checksum and the tensors' dtypes / shapes before building the dataset.
The format primitives these steps use are in
:mod:`torchrl_gofar.data.dataset_format`.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import resource
import shutil
import uuid
import warnings
from collections.abc import Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from tensordict import MemoryMappedTensor, TensorDict, TensorDictBase

from torchrl_gofar._machine import machine_description
from torchrl_gofar.data.dataset_format import (
    _DISK_FULL,
    _OLD_MARK,
    _PARTIAL_MARK,
    DATA_DIR,
    FORMAT_NAME,
    FORMAT_VERSION,
    METADATA_FILE,
    _check_files,
    _check_tree,
    _clean_leftovers,
    _dtype_str,
    _fsync_path,
    _fsync_tree,
    _hash_files,
    _metadata_digest,
    _package_versions,
    _read_metadata,
    _remove_old,
    _remove_tree,
    _reserve,
    _restore_interrupted,
)
from torchrl_gofar.data.dataset_layout import _check_dims, _leaves, check_finite
from torchrl_gofar.data.errors import (
    DatasetCorruptedError,
    DatasetError,
    DatasetFormatError,
    DatasetNonFiniteError,
    DatasetTaskMismatchError,
    DatasetWriteError,
)
from torchrl_gofar.envs.registry import GoalTask, get_task

if TYPE_CHECKING:
    from torchrl_gofar.data.dataset import EpisodicDataset

# --------------------------------------------------------------------------- save


def _save(
    ds: EpisodicDataset, path: str | os.PathLike, *, overwrite: bool, allow_nonfinite: bool
) -> tuple[Path, dict]:
    """Write ``ds`` to the directory ``path`` atomically; the path and its ``metadata.json``."""
    path = Path(path).absolute()
    if not allow_nonfinite:
        check_finite(ds.data, f"saving to {path}")
    if path.parent.exists():
        # may restore a dataset an interrupted save moved aside
        if (note := _clean_leftovers(path)) is not None:
            warnings.warn(note, stacklevel=3)  # the caller of EpisodicDataset.save
    _check_target(path, overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}{_PARTIAL_MARK}{os.getpid()}-{uuid.uuid4().hex[:12]}"
    tmp.mkdir()
    try:
        try:
            meta = _write_tree(ds, tmp)
            _fsync_tree(tmp)
        except (OSError, RuntimeError) as err:
            code = _write_errno(err)
            if code not in _DISK_FULL:
                raise
            raise DatasetWriteError(code, _write_error_message(ds, path, code)) from None
        _replace(tmp, path)
    except BaseException:
        _remove_tree(tmp)
        raise
    return path, meta


def _replace(tmp: Path, path: Path) -> None:
    """Move the complete copy ``tmp`` to ``path``, the dataset there (if any) aside first.

    Killed between the two renames, the save leaves ``path`` missing: the next
    load or save restores the previous dataset (:func:`_restore_interrupted`).
    """
    if not path.exists():
        os.rename(tmp, path)
        _fsync_path(path.parent)
        return
    old = path.parent / f".{path.name}{_OLD_MARK}{os.getpid()}-{uuid.uuid4().hex[:12]}"
    os.rename(path, old)
    try:
        os.rename(tmp, path)
    except BaseException:
        os.rename(old, path)  # the previous dataset back in place
        raise
    _fsync_path(path.parent)
    _remove_old(old)


def _write_errno(err: OSError | RuntimeError) -> int | None:
    """The errno of a failed write; torch's file mapping reports it as ``RuntimeError: ... (27)``."""
    if isinstance(err, OSError):
        return err.errno
    found = re.search(r"\((\d+)\)\s*$", str(err))
    return int(found.group(1)) if found else None


def _write_error_message(ds: EpisodicDataset, path: Path, code: int) -> str:
    """``could not save the dataset to PATH: <why> (<what it needs>); nothing was changed there``."""
    needed = f"it needs {_nbytes(ds.data) / 2**20:.1f} MiB"
    if code == errno.EFBIG:
        limit = _file_size_limit()
        largest = max(t.numel() * t.element_size() for t in _leaves(ds.data).values())
        of = "" if limit is None else f" of {limit / 2**20:.1f} MiB per file"
        needed = (
            f"a file-size limit (ulimit -f){of}; its largest file needs {largest / 2**20:.1f} MiB"
        )
    return (
        f"could not save the dataset to {path}: {os.strerror(code)} ({needed}); nothing was "
        "changed there"
    )


def _file_size_limit() -> int | None:
    """The soft ``RLIMIT_FSIZE`` in bytes (``ulimit -f``), ``None`` when unlimited or unknown."""
    soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    return None if soft == resource.RLIM_INFINITY else soft


def _check_target(path: Path, overwrite: bool) -> None:
    """Refuse an existing ``path`` unless ``overwrite`` and it is a dataset or empty."""
    if path.exists():
        if not overwrite:
            raise FileExistsError(
                f"{path} already exists; pass overwrite=True to replace the dataset there."
            )
        if not path.is_dir() or (any(path.iterdir()) and not (path / METADATA_FILE).is_file()):
            raise FileExistsError(
                f"{path} exists and is not a dataset directory; refusing to replace it."
            )


def _write_tree(ds: EpisodicDataset, root: Path) -> dict:
    """Write the tensor files and ``metadata.json`` of ``ds`` under ``root``; the metadata."""
    data = ds.data
    if ds.device.type != "cpu":
        data = data.cpu()
    needed = _nbytes(ds.data)
    free = shutil.disk_usage(root).free
    if needed > free:
        raise OSError(errno.ENOSPC, f"{needed} bytes to write, {free} free")
    limit = _file_size_limit()
    largest = max(t.numel() * t.element_size() for t in _leaves(data).values())
    if limit is not None and largest > limit:  # a write past it is EFBIG (or SIGXFSZ)
        raise OSError(errno.EFBIG, f"a {largest}-byte file, the limit is {limit}")
    # A write through a memory map into a sparse file faults (SIGBUS) when the disk
    # is full; reserving every file's blocks first turns that into an ENOSPC here.
    written = data.memmap_like(root / DATA_DIR, existsok=False)
    for tensor in _leaves(written).values():
        _reserve(Path(tensor.filename), tensor.numel() * tensor.element_size())
    written.update_(data)
    files = {}
    for key, tensor in _leaves(written).items():
        rel = Path(tensor.filename).absolute().relative_to(root.absolute())
        files[key] = (rel.as_posix(), _dtype_str(tensor.dtype), list(tensor.shape))
    del written
    tensors, checksum = _hash_files(root, files)
    tensor_files = {v[0] for v in files.values()}
    tree_files = {}
    for file in sorted((root / DATA_DIR).rglob("*")):
        rel = file.relative_to(root).as_posix()
        if file.is_file() and rel not in tensor_files:
            tree_files[rel] = hashlib.sha256(file.read_bytes()).hexdigest()
    meta = _file_metadata(ds, tensors, checksum, tree_files)
    with open(root / METADATA_FILE, "w") as f:
        json.dump(meta, f, indent=2, sort_keys=True)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    return meta


def _file_metadata(ds: EpisodicDataset, tensors: dict, checksum: str, tree_files: dict) -> dict:
    """The content of ``metadata.json`` for ``ds``, its self-checksum included."""
    meta = ds.metadata
    task = ds.task
    out = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "task": ds.task_name,
        "obs_dim": ds.obs_dim,
        "goal_dim": ds.goal_dim,
        "action_dim": ds.action_dim,
        "max_steps": task.max_steps if task is not None else None,
        "num_transitions": ds.num_transitions,
        "num_episodes": ds.num_episodes,
        "policy": meta.get("policy", "unknown"),
        "seeds": meta.get("seeds"),
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "versions": _package_versions(),
        "machine": machine_description(),
        "metadata": meta,
        "tensors": tensors,
        "tree_files": tree_files,
        "checksum": {"algorithm": "sha256", "order": "sorted keys", "value": checksum},
    }
    out["metadata_sha256"] = _metadata_digest(out)
    return out


def _nbytes(data: TensorDictBase) -> int:
    return sum(t.numel() * t.element_size() for t in _leaves(data).values())


# --------------------------------------------------------------------------- load
# The load warnings point at the caller of EpisodicDataset.load, as before the
# steps moved here: stacklevel counts _load -> EpisodicDataset.load -> caller.


def _load(
    cls: type[EpisodicDataset],
    path: str | os.PathLike,
    task: str | GoalTask | None,
    *,
    verify: bool,
    device: torch.device | str,
    allow_nonfinite: bool,
) -> EpisodicDataset:
    """Load and check the dataset at ``path`` (see :meth:`EpisodicDataset.load`).

    Nothing in the directory is ever unpickled: only ``metadata.json`` and
    tensordict's ``meta.json`` files are parsed (as JSON), and only the tensor
    files ``metadata.json`` declares are memory-mapped, as raw bytes.
    """
    path = Path(path).absolute()
    if (note := _restore_interrupted(path)) is not None:
        warnings.warn(note, stacklevel=3)  # the caller of EpisodicDataset.load
    _check_dataset_dir(path)
    meta = _read_metadata(path)
    _check_tree(path, meta)
    task_obj = _resolve_task(meta, task, path)
    tensors = meta["tensors"]
    _check_files(path, tensors, meta.get("tree_files", {}))
    if verify:
        _verify_checksums(path, meta)
    else:
        warnings.warn(
            f"loading {path} without checksum verification (verify=False).",
            stacklevel=3,  # the caller of EpisodicDataset.load
        )
    data = _memmap_tensors(path, tensors, meta["num_transitions"])
    if torch.device(device).type != "cpu":
        data = data.to(device)
    return _build_loaded(cls, data, task_obj, meta, path, allow_nonfinite)


def _check_dataset_dir(path: Path) -> None:
    if not path.exists():
        raise FileNotFoundError(f"no dataset at {path}.")
    if not path.is_dir():
        raise DatasetFormatError(f"{path} is not a directory; datasets are directories.")
    if _PARTIAL_MARK in path.name:
        raise DatasetFormatError(
            f"{path} is the temporary directory of an interrupted save; it is not a dataset."
        )


def _resolve_task(
    meta: Mapping[str, Any], task: str | GoalTask | None, path: Path
) -> GoalTask | None:
    """The task asked for (checked against the recorded one) or else the recorded one.

    ``None`` (with a warning) when no task is asked for and the recorded one is
    not registered.
    """
    recorded_dims = {k: meta[k] for k in ("obs_dim", "goal_dim", "action_dim")}
    if task is not None:
        task_obj = get_task(task)
        if task_obj.name != meta["task"]:
            raise DatasetTaskMismatchError(
                f"dataset was collected for {meta['task']}, you asked for {task_obj.name} ({path})."
            )
        _check_dims(task_obj, recorded_dims, f"dataset {path}")
    else:
        try:
            task_obj = get_task(meta["task"])
        except ValueError:
            warnings.warn(
                f"dataset task {meta['task']!r} is not registered; loading without it "
                "(no task-based reward recomputation or dims check).",
                stacklevel=4,  # _resolve_task is one frame deeper
            )
            task_obj = None
        else:
            _check_dims(task_obj, recorded_dims, f"dataset {path}")
    return task_obj


def _verify_checksums(path: Path, meta: Mapping[str, Any]) -> None:
    """Compare every tensor file's sha256 and the content checksum with ``metadata.json``."""
    tensors = meta["tensors"]
    files = {k: (v["file"], v["dtype"], v["shape"]) for k, v in tensors.items()}
    per_key, checksum = _hash_files(path, files)
    for key, info in tensors.items():
        if per_key[key]["sha256"] != info["sha256"]:
            raise DatasetCorruptedError(
                f"checksum mismatch in {key!r} ({info['file']}): the file's content "
                f"changed since the dataset was written ({path})."
            )
    if checksum != meta["checksum"]["value"]:
        raise DatasetCorruptedError(f"content checksum mismatch for {path}.")


def _memmap_tensors(
    path: Path, tensors: Mapping[str, Mapping[str, Any]], num_transitions: int
) -> TensorDictBase:
    """Memory-map the declared tensor files (raw C-order bytes) into one TensorDict.

    The tree is built here from ``metadata.json``'s list, not by
    ``TensorDict.load_memmap``, which would also load (unpickle) non-tensor
    entries named by the layout files.
    """
    data = TensorDict({}, batch_size=[num_transitions], device="cpu")
    for key, info in tensors.items():
        dtype = getattr(torch, info["dtype"], None)
        if not isinstance(dtype, torch.dtype):
            raise DatasetCorruptedError(f"{path}: {key!r} has an unknown dtype {info['dtype']!r}.")
        shape = torch.Size(info["shape"])
        try:
            if shape.numel() == 0:
                tensor = torch.empty(shape, dtype=dtype)
            else:
                tensor = MemoryMappedTensor.from_filename(path / info["file"], dtype, shape)
            data.set(tuple(key.split("/")), tensor)
        except (RuntimeError, ValueError, OSError) as err:
            raise DatasetCorruptedError(
                f"{path}: could not memory-map {key!r} ({info['file']}): {err}"
            ) from None
    return data


def _build_loaded(
    cls: type[EpisodicDataset],
    data: TensorDictBase,
    task_obj: GoalTask | None,
    meta: Mapping[str, Any],
    path: Path,
    allow_nonfinite: bool,
) -> EpisodicDataset:
    """The dataset of the loaded tensors; a layout error here means a corrupted directory."""
    obj = cls.__new__(cls)
    try:
        obj._setup(
            data,
            task_obj,
            meta["task"],
            meta.get("metadata"),
            checksum=meta["checksum"]["value"],
            path=path,
            file_metadata=meta,
            allow_nonfinite=allow_nonfinite,
        )
    except (DatasetTaskMismatchError, DatasetNonFiniteError):
        raise
    except DatasetError as err:
        raise DatasetCorruptedError(f"{path}: {err}") from err
    if obj.num_episodes != meta["num_episodes"] or len(obj) != meta["num_transitions"]:
        raise DatasetCorruptedError(
            f"{path}: {len(obj)} transitions in {obj.num_episodes} episodes, metadata.json "
            f"says {meta['num_transitions']} in {meta['num_episodes']}."
        )
    return obj
