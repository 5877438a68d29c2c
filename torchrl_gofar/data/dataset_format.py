"""The on-disk format of an episodic dataset directory, and the file-level tools to write it.

A dataset directory holds ``data/`` (tensordict memory-mapped tensor files and
tensordict's own layout files) and ``metadata.json`` (written last, carrying a
self-checksum ``metadata_sha256``). This module holds the format's constants,
the content checksum (a sha256 over the tensor files in sorted key order, each
preceded by a key/dtype/shape header), the reading and checking of
``metadata.json`` and of the files it lists, the durable-write helpers (block
reservation, fsync) and the clean-up of what an interrupted save left behind.
See ``docs/data.md`` for the format itself.
"""

from __future__ import annotations

import errno
import glob
import hashlib
import json
import os
import platform
import re
import shutil
from collections.abc import Mapping, Sequence
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import torch
from tensordict import TensorDict
from torch import Tensor

from torchrl_gofar.data.errors import DatasetCorruptedError, DatasetFormatError

FORMAT_NAME = "torchrl_gofar.EpisodicDataset"
FORMAT_VERSION = 1
METADATA_FILE = "metadata.json"
DATA_DIR = "data"
_PARTIAL_MARK = ".partial-"
_OLD_MARK = ".old-"
_PARTIAL_NAME = re.compile(r"\..+\.partial-(\d+)-[0-9a-f]{12}")

_CHUNK_BYTES = 8 << 20

# distributions whose versions are recorded in metadata.json (where installed)
_VERSIONED_PACKAGES = (
    "torch",
    "torchrl",
    "tensordict",
    "numpy",
    "gymnasium",
    "gymnasium-robotics",
    "mujoco",
    "dm-control",
    "ogbench",
    "h5py",
    "torchrl-gofar",
)

# errnos of a full disk or quota: a save reports them as one DatasetWriteError
_DISK_FULL = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


# --------------------------------------------------------------------------- content checksum


def _dtype_str(dtype: torch.dtype) -> str:
    return str(dtype).removeprefix("torch.")


def _spec_header(key: str, dtype: str, shape: Sequence[int]) -> bytes:
    return f"{key}\n{dtype}\n{list(shape)}\n".encode()


def _tensor_bytes_chunks(tensor: Tensor):
    """Yield the raw (C-order) bytes of ``tensor`` in chunks, without a full copy."""
    if tensor.numel() == 0:
        return
    tensor = tensor.reshape(1) if tensor.dim() == 0 else tensor
    row_bytes = max(1, tensor[0].numel() * tensor.element_size())
    rows = max(1, _CHUNK_BYTES // row_bytes)
    for i in range(0, tensor.shape[0], rows):
        chunk = tensor[i : i + rows].detach().cpu().contiguous()
        yield chunk.reshape(-1).numpy().view(np.uint8)


def _file_chunks(path: Path):
    buf = bytearray(_CHUNK_BYTES)
    view = memoryview(buf)
    with open(path, "rb") as f:
        while True:
            n = f.readinto(buf)
            if not n:
                break
            yield view[:n]


def _hash_files(root: Path, files: Mapping[str, tuple[str, str, Sequence[int]]]):
    """Per-file sha256 and the content checksum, reading each file once in chunks."""
    total = hashlib.sha256()
    tensors = {}
    for key in sorted(files):
        rel, dtype, shape = files[key]
        total.update(_spec_header(key, dtype, shape))
        one = hashlib.sha256()
        for chunk in _file_chunks(root / rel):
            one.update(chunk)
            total.update(chunk)
        tensors[key] = {
            "file": rel,
            "dtype": dtype,
            "shape": list(shape),
            "sha256": one.hexdigest(),
        }
    return tensors, total.hexdigest()


# --------------------------------------------------------------------------- metadata.json


def _metadata_digest(meta: Mapping[str, Any]) -> str:
    body = {k: v for k, v in meta.items() if k != "metadata_sha256"}
    canonical = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(canonical.encode()).hexdigest()


def _package_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for name in _VERSIONED_PACKAGES:
        try:
            versions[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            continue
    return versions


def _read_metadata(path: Path) -> dict:
    meta_path = path / METADATA_FILE
    if not meta_path.is_file():
        raise DatasetFormatError(
            f"{path} has no {METADATA_FILE}: it is not a dataset directory (or its save was "
            "interrupted)."
        )
    try:
        meta = json.loads(meta_path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetCorruptedError(f"{meta_path} is not valid JSON: {err}") from None
    except RecursionError:  # a crafted file nested deeper than the decoder's stack
        raise DatasetCorruptedError(
            f"{meta_path} is nested deeper than Python's recursion limit: not a dataset's "
            "metadata (a few levels deep)."
        ) from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        raise DatasetFormatError(f"{meta_path} does not describe a {FORMAT_NAME} dataset.")
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise DatasetFormatError(
            f"{path} has format version {version!r}; this torchrl_gofar reads version "
            f"{FORMAT_VERSION} (upgrade torchrl_gofar to read newer datasets)."
        )
    if meta.get("metadata_sha256") != _metadata_digest(meta):
        raise DatasetCorruptedError(
            f"{meta_path} was modified after the dataset was written (its self-checksum "
            "metadata_sha256 does not match its content)."
        )
    required = (
        "task",
        "obs_dim",
        "goal_dim",
        "action_dim",
        "num_transitions",
        "num_episodes",
        "tensors",
        "checksum",
    )
    missing = [k for k in required if k not in meta]
    if missing:
        raise DatasetCorruptedError(f"{meta_path} lacks the fields {missing}.")
    _check_metadata_types(meta, meta_path)
    return meta


def _check_metadata_types(meta: Mapping[str, Any], meta_path: Path) -> None:
    """Shapes and types of the fields the loader reads (a file can carry a valid digest
    of wrong content: the digest guards against accidents, not against a crafted file)."""

    def count(value) -> bool:
        return isinstance(value, int) and not isinstance(value, bool) and value >= 0

    for key in ("obs_dim", "goal_dim", "action_dim", "num_transitions", "num_episodes"):
        if not count(meta[key]):
            raise DatasetCorruptedError(f"{meta_path}: {key} must be an integer >= 0.")
    tensors = meta["tensors"]
    if not isinstance(tensors, dict) or not tensors:
        raise DatasetCorruptedError(f"{meta_path}: 'tensors' must map keys to file entries.")
    for key, info in tensors.items():
        ok = isinstance(info, dict) and all(
            isinstance(info.get(field), str) for field in ("file", "dtype", "sha256")
        )
        shape = info.get("shape") if isinstance(info, dict) else None
        ok = ok and isinstance(shape, list) and all(count(x) for x in shape)
        if not ok:
            raise DatasetCorruptedError(
                f"{meta_path}: the entry of tensor {key!r} must hold file, dtype and sha256 "
                "strings and a shape of integers >= 0."
            )
    if not isinstance(meta["checksum"], dict) or not isinstance(meta["checksum"].get("value"), str):
        raise DatasetCorruptedError(f"{meta_path}: 'checksum' must hold a 'value' string.")
    if not isinstance(meta.get("tree_files", {}), dict):
        raise DatasetCorruptedError(f"{meta_path}: 'tree_files' must map files to digests.")


def _check_files(
    path: Path, tensors: Mapping[str, Mapping[str, Any]], tree_files: Mapping[str, str]
) -> None:
    root = path.resolve()
    for rel, digest in tree_files.items():
        full = (path / rel).resolve()
        if root not in full.parents or not full.is_file():
            raise DatasetCorruptedError(f"{path}: the file {rel} is missing.")
        if hashlib.sha256(full.read_bytes()).hexdigest() != digest:
            raise DatasetCorruptedError(
                f"{path}: {rel} (tensordict's layout file) was modified after the dataset was "
                "written."
            )
    for key, info in tensors.items():
        rel = Path(info["file"])
        full = (path / rel).resolve()
        if rel.is_absolute() or root not in full.parents:
            raise DatasetCorruptedError(f"{path}: tensor file {info['file']!r} lies outside it.")
        if not full.is_file():
            raise DatasetCorruptedError(
                f"{path}: the tensor file {info['file']} of {key!r} is missing."
            )
        try:
            dtype = getattr(torch, info["dtype"])
            expected = (
                int(np.prod(info["shape"], dtype=np.int64))
                * torch.empty((), dtype=dtype).element_size()
            )
        except (AttributeError, TypeError) as err:
            raise DatasetCorruptedError(f"{path}: bad dtype/shape for {key!r}: {err}") from None
        size = full.stat().st_size
        if size != expected:
            kind = "truncated" if size < expected else "longer than expected"
            raise DatasetCorruptedError(
                f"{path}: {info['file']} ({key!r}) has {size} bytes, expected {expected} "
                f"({info['dtype']}{info['shape']}): the file is {kind}."
            )


# --------------------------------------------------------------------------- the tensor tree

_LAYOUT_FILE = "meta.json"  # tensordict's layout file, one per directory of the tree
_TENSORDICT_TYPES = ("<class 'tensordict._td.TensorDict'>", str(TensorDict))


def _check_tree(path: Path, meta: Mapping[str, Any]) -> None:
    """Refuse, before anything is read, every entry of ``data/`` that ``metadata.json``
    does not declare as a tensor file or as one of tensordict's ``meta.json`` layout files.

    A dataset holds only raw tensor bytes, memory-mapped, and JSON. A tensordict
    tree may also hold non-tensor entries (``NonTensorData``) that tensordict's
    own loader unpickles (running any code the pickle names): such an entry in
    a ``meta.json``, a pickle file, a symbolic link, or any file not declared is
    refused by name. Only the JSON of the ``meta.json`` files is parsed here.
    """
    tensor_files = {info["file"] for info in meta["tensors"].values()}
    tree_files = set(meta.get("tree_files", {}))
    for rel in sorted(tree_files):
        if Path(rel).name != _LAYOUT_FILE:
            raise DatasetCorruptedError(
                f"{path}: metadata.json lists {rel} as a layout file; only tensordict's "
                f"{_LAYOUT_FILE} files are (refused before reading anything)."
            )
    root = path / DATA_DIR
    if root.is_symlink() or not root.is_dir():
        raise DatasetCorruptedError(f"{path}: {DATA_DIR}/ is missing or not a directory.")
    pending = [root]
    while pending:
        with os.scandir(pending.pop()) as entries:
            for entry in entries:
                rel = Path(entry.path).relative_to(path).as_posix()
                if entry.is_symlink():
                    _refuse_entry(path, rel, "a symbolic link")
                elif entry.is_dir(follow_symlinks=False):
                    pending.append(Path(entry.path))
                elif not entry.is_file(follow_symlinks=False):
                    _refuse_entry(path, rel, "not a regular file")
                elif rel not in tensor_files and rel not in tree_files:
                    _refuse_entry(path, rel, "not a file of this dataset")
    for rel in sorted(tree_files):
        _check_layout_file(path, rel, meta["tensors"])


def _refuse_entry(path: Path, rel: str, what: str) -> NoReturn:
    if Path(rel).suffix in (".pickle", ".pkl", ".pt"):
        what = "a pickle file (unpickling it could run any code)"
    raise DatasetCorruptedError(
        f"{path}: {rel} is {what}; a dataset holds only the tensor files and layout files "
        "its metadata.json declares. Refused before reading anything."
    )


def _check_layout_file(path: Path, rel: str, tensors: Mapping[str, Any]) -> None:
    """A tensordict ``meta.json`` may only describe the declared tensors and sub-directories."""
    full = path / rel
    prefix = Path(rel).parent.relative_to(DATA_DIR).as_posix()
    prefix = "" if prefix == "." else f"{prefix}/"
    try:
        layout = json.loads(full.read_bytes()) if full.is_file() else {}
    except (UnicodeDecodeError, ValueError, RecursionError) as err:
        raise DatasetCorruptedError(f"{path}: {rel} is not valid JSON: {err}") from None
    if not isinstance(layout, dict):
        raise DatasetCorruptedError(f"{path}: {rel} must hold a JSON object.")
    for key, entry in layout.items():
        where = f"{path}: {rel} entry {key!r}"
        if not isinstance(entry, dict):  # a plain field; tensordict reads only these two
            if (key == "_type" and entry not in _TENSORDICT_TYPES) or (
                key == "_is_non_tensor" and entry
            ):
                raise DatasetCorruptedError(
                    f"{where} makes {prefix or 'the tree'} a non-tensor entry ({entry!r}), which "
                    "tensordict unpickles (running any code); refused."
                )
        elif "type" in entry:
            if entry["type"] != "TensorDict":
                raise DatasetCorruptedError(
                    f"{where} is a {entry['type']!r}, not a tensor; refused (tensordict "
                    "unpickles non-tensor entries, which can run any code)."
                )
        elif f"{prefix}{key}" not in tensors:
            raise DatasetCorruptedError(
                f"{where} describes a tensor that metadata.json does not declare; refused."
            )


# --------------------------------------------------------------------------- durable writes


def _fsync_path(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError:  # some file systems cannot fsync directories
        pass
    finally:
        os.close(fd)


def _fsync_tree(root: Path) -> None:
    """fsync every file, then every directory (deepest first) under ``root``."""
    dirs = []
    for dirpath, _dirnames, filenames in os.walk(root):
        for name in filenames:
            _fsync_path(Path(dirpath) / name)
        dirs.append(Path(dirpath))
    for d in reversed(dirs):
        _fsync_path(d)


def _reserve(path: Path, nbytes: int) -> None:
    """Allocate ``nbytes`` of disk for ``path`` now (ENOSPC here, not SIGBUS later)."""
    if nbytes == 0:
        return
    fd = os.open(path, os.O_RDWR)
    try:
        try:
            os.posix_fallocate(fd, 0, nbytes)
        except OSError as err:
            if err.errno not in (errno.EOPNOTSUPP, errno.EINVAL, errno.ENOSYS):
                raise
            # no fallocate on this filesystem: ordinary writes, which fail with ENOSPC
            chunk = bytes(1 << 20)
            os.lseek(fd, 0, os.SEEK_SET)
            for start in range(0, nbytes, len(chunk)):
                os.write(fd, chunk[: min(len(chunk), nbytes - start)])
    finally:
        os.close(fd)


def _remove_tree(path: Path) -> None:
    shutil.rmtree(path, ignore_errors=True)


# --------------------------------------------------------------------------- leftovers


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _writer_pid(leftover: Path, prefix: str) -> int | None:
    """The pid in ``<prefix><pid>-<hex>``; ``None`` for names without one (older saves)."""
    pid, sep, _ = leftover.name[len(prefix) :].partition("-")
    return int(pid) if sep and pid.isdigit() else None


def _writer_alive(leftover: Path, prefix: str) -> bool:
    """Whether another live process may still be writing ``leftover`` (never this one)."""
    pid = _writer_pid(leftover, prefix)
    return pid is not None and pid != os.getpid() and _pid_alive(pid)


def _mtime(path: Path) -> float:
    try:
        return path.lstat().st_mtime
    except OSError:  # removed meanwhile
        return 0.0


def _remove_old(old: Path) -> None:
    """Remove a dataset moved aside: ``metadata.json`` first, so that a removal cut short
    never leaves a copy that :func:`_restore_interrupted` would take for a complete one."""
    (old / METADATA_FILE).unlink(missing_ok=True)
    _remove_tree(old)


def _is_complete(candidate: Path) -> bool:
    """A leftover directory with a valid ``metadata.json`` and every file it lists, at its size."""
    if candidate.is_symlink() or not candidate.is_dir():
        return False
    try:
        meta = _read_metadata(candidate)
        _check_files(candidate, meta["tensors"], meta.get("tree_files", {}))
    except (DatasetCorruptedError, DatasetFormatError, OSError):
        return False
    return True


def _restore_interrupted(path: Path) -> str | None:
    """Put a complete copy back at a missing ``path``; what was done, or ``None``.

    A save replaces a dataset by two renames (``path`` -> ``.<name>.old-<pid>-*``,
    then ``.<name>.partial-<pid>-*`` -> ``path``); killed between them, it leaves
    ``path`` missing with both copies hidden. The previous dataset (the last one
    a save completed) is moved back; without one, a complete new copy of a dead
    writer is moved in (a first save killed just before its rename). Copies of
    a live writer are left alone: it is still saving.
    """
    if path.exists() or path.is_symlink() or not path.parent.is_dir():
        return None
    name = glob.escape(path.name)
    old_prefix, new_prefix = f".{path.name}{_OLD_MARK}", f".{path.name}{_PARTIAL_MARK}"
    candidates = [
        (leftover, prefix, what)
        for pattern, prefix, what in (
            (f".{name}{_OLD_MARK}*", old_prefix, "the previous dataset"),
            (f".{name}{_PARTIAL_MARK}*", new_prefix, "the complete new copy"),
        )
        for leftover in sorted(path.parent.glob(pattern), key=_mtime, reverse=True)
    ]
    for leftover, prefix, what in candidates:
        if _writer_alive(leftover, prefix) or not _is_complete(leftover):
            continue
        try:
            os.rename(leftover, path)
        except OSError:  # another process restored it first
            return None
        _fsync_path(path.parent)
        return (
            f"{path} was missing: a save of it was interrupted between its two renames; "
            f"restored {what} from {leftover.name}"
        )
    return None


def _clean_leftovers(path: Path) -> str | None:
    """Remove what an interrupted earlier save of ``path`` left behind; a restore's note.

    First a missing ``path`` is restored (:func:`_restore_interrupted`). Then
    ``.<name>.partial-<pid>-*``: a half-written dataset, removed once its writer
    is dead (those of other datasets in the same directory too: they only hold
    disk space, and a full disk is the usual way such a save dies), and
    ``.<name>.old-*``: the previous dataset, moved aside just before the new one
    took its place, removed unless a live writer is still replacing it.
    """
    note = _restore_interrupted(path)
    own = f".{path.name}{_PARTIAL_MARK}"
    for leftover in path.parent.glob(f".*{_PARTIAL_MARK}*"):
        if leftover.name.startswith(own):
            pid = leftover.name[len(own) :].split("-", 1)[0]
        elif (found := _PARTIAL_NAME.fullmatch(leftover.name)) is not None:
            pid = found.group(1)
        else:
            continue
        if leftover.is_dir() and (not pid.isdigit() or not _pid_alive(int(pid))):
            _remove_tree(leftover)
    old_prefix = f".{path.name}{_OLD_MARK}"
    for leftover in path.parent.glob(f".{glob.escape(path.name)}{_OLD_MARK}*"):
        if not _writer_alive(leftover, old_prefix):
            _remove_old(leftover)
    return note
