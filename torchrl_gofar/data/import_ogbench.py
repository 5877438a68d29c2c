"""Importer of OGBench ``.npz`` datasets: :func:`load_ogbench_npz`.

Every member's declared size (an array's ``.npy`` header, a raw member's
inflated size), the arrays' dtypes and shapes are checked against the file,
a memory budget and the task before anything is read; the arrays are then
parsed by ``ogbench.utils.load_dataset`` (imported lazily), in OGBench's state
layout or, with ``next_observations``, as one transition per row.

Its public names are importable from :mod:`torchrl_gofar.data`.
"""

from __future__ import annotations

import os
import warnings
import zipfile
import zlib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchrl_gofar.data._import_common import _file_sha256, _naming
from torchrl_gofar.data.dataset import (
    DatasetError,
    DatasetTaskMismatchError,
    EpisodicDataset,
)
from torchrl_gofar.envs.registry import GoalTask, get_task

__all__ = ["load_ogbench_npz"]

_OGBENCH_KEYS = ("observations", "actions", "terminals")
_KIND_NAMES = {"U": "unicode strings", "S": "byte strings", "O": "Python objects", "V": "records"}


def _npy_header(z: zipfile.ZipFile, info: zipfile.ZipInfo) -> tuple[tuple, np.dtype] | None:
    """The ``(shape, dtype)`` a member's ``.npy`` header declares, or ``None`` for raw bytes.

    ``np.load`` reads a member as an array whenever it starts with the ``.npy``
    magic, whatever its name, and as raw bytes otherwise (reading it whole).
    """
    with z.open(info) as fp:
        if fp.read(len(np.lib.format.MAGIC_PREFIX)) != np.lib.format.MAGIC_PREFIX:
            return None
    with z.open(info) as fp:
        version = np.lib.format.read_magic(fp)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(fp)
        else:
            shape, _, dtype = np.lib.format.read_array_header_2_0(fp)
    return shape, dtype


def _check_npz_sizes(path: Path) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Refuse an ``.npz`` member that declares more data than it holds or than the budget.

    ``np.load`` allocates the declared array before reading a zip member, so a
    crafted header is a ``MemoryError``, and it reads a member without the
    ``.npy`` magic whole (a deflate bomb); here every member is checked first:
    an array's header against the member's size, and the size it inflates to
    (the zip's declared size, which bounds what ``zipfile`` returns) and the
    header's against a budget of 100x the file's size (+64 MiB) shared by all
    members. Two members that ``np.load`` reads under one key (``x`` and
    ``x.npy``) are refused. Returns each array member's declared shape and
    dtype, by key (the name ``np.load`` gives it).
    """
    budget = 100 * path.stat().st_size + (64 << 20)
    headers: dict[str, tuple[tuple[int, ...], np.dtype]] = {}
    names: dict[str, str] = {}
    try:
        with zipfile.ZipFile(path) as z:
            for info in z.infolist():
                key = info.filename.removesuffix(".npy")
                if key in names:
                    raise DatasetError(
                        f"{path}: the members {names[key]} and {info.filename} are both read "
                        f"as {key!r}; refused (a corrupt or crafted file)."
                    )
                names[key] = info.filename
                if info.file_size > budget:
                    raise DatasetError(
                        f"{path}: {info.filename} inflates to {info.file_size} bytes, more than "
                        f"the budget of {budget} bytes for a file of this size (100x + 64 MiB); "
                        "refused before reading it (a corrupt or crafted file)."
                    )
                header = _npy_header(z, info)
                if header is None:  # raw bytes: np.load would read the member whole
                    budget -= info.file_size
                    continue
                shape, dtype = header
                nbytes = int(np.prod(shape, dtype=np.float64) * dtype.itemsize)
                if nbytes > info.file_size or nbytes > budget:
                    raise DatasetError(
                        f"{path}: {info.filename} declares {nbytes} bytes ({list(shape)} x "
                        f"{dtype}), more than the file holds; refused (a corrupt or crafted file)."
                    )
                budget -= nbytes
                headers[key] = (tuple(int(d) for d in shape), dtype)
    except DatasetError:
        raise
    except (
        zipfile.BadZipFile,
        ValueError,
        EOFError,
        OSError,
        RuntimeError,  # an encrypted member
        NotImplementedError,  # an unknown compression method
        zlib.error,
    ) as err:
        raise DatasetError(f"{path} is not a valid .npz file: {err}") from None
    return headers


def _npz_keys(path: Path) -> set[str]:
    with np.load(path, allow_pickle=False) as f:  # reads the zip directory only
        return set(f.files)


def _check_ogbench_shapes(
    path: Path,
    files: set[str],
    headers: dict[str, tuple[tuple[int, ...], np.dtype]],
    task: GoalTask,
) -> None:
    """Keys, dtypes and shapes, from the ``.npy`` headers (before anything is read)."""
    missing = [k for k in _OGBENCH_KEYS if k not in files]
    if missing:
        raise DatasetError(f"{path} lacks the keys {missing} (has {sorted(files)}).")
    read = [*_OGBENCH_KEYS, *(["next_observations"] if "next_observations" in files else [])]
    for key in read:
        if key not in headers:
            raise DatasetError(f"{path}: {key} must be a .npy array (it is raw bytes).")
        dtype = headers[key][1]
        if dtype.kind not in "biuf":  # strings would be parsed as numbers by astype
            raise DatasetError(
                f"{path}: {key!r} is an array of {dtype} ({_KIND_NAMES.get(dtype.kind, 'not numbers')}"
                "); it must hold numbers (bool, int or float)."
            )
    obs, act, term = (headers[k][0] for k in _OGBENCH_KEYS)
    # terminals [M] exactly: ogbench.utils.load_dataset masks rows with it
    if len(obs) != 2 or len(act) != 2 or act[0] != obs[0] or term != obs[:1]:
        raise DatasetError(
            f"{path}: observations {list(obs)}, actions {list(act)} and terminals "
            f"{list(term)} must be [M, obs], [M, act], [M]."
        )
    if obs[1] != task.obs_dim or act[1] != task.action_dim:
        raise DatasetTaskMismatchError(
            f"{path} has observations of {obs[1]} and actions of {act[1]} features; task "
            f"{task.name!r} has obs_dim={task.obs_dim}, action_dim={task.action_dim}."
        )
    if "next_observations" in files and headers["next_observations"][0] != obs:
        raise DatasetError(
            f"{path}: next_observations {list(headers['next_observations'][0])} != "
            f"observations {list(obs)}."
        )


def _ogbench_goals(task: GoalTask, achieved_goal_fn) -> Callable[[np.ndarray], torch.Tensor]:
    if achieved_goal_fn is None:
        if task.goal_dim != task.obs_dim:
            raise DatasetTaskMismatchError(
                f"task {task.name!r} has goal_dim={task.goal_dim} != obs_dim={task.obs_dim}: "
                "pass achieved_goal_fn(observations) -> achieved goals."
            )

        def achieved_goal_fn(x):
            return x

    def goals(x: np.ndarray) -> torch.Tensor:
        out = torch.as_tensor(np.asarray(achieved_goal_fn(x), dtype=np.float32))
        if tuple(out.shape) != (x.shape[0], task.goal_dim):
            raise DatasetTaskMismatchError(
                f"achieved_goal_fn returned shape {list(out.shape)}; expected "
                f"[{x.shape[0]}, {task.goal_dim}]."
            )
        return out

    return goals


def _ogbench_load_dataset(path: Path, *, compact: bool) -> dict[str, np.ndarray]:
    """``ogbench.utils.load_dataset`` (float32 observations and actions, no info keys)."""
    import ogbench.utils

    try:
        return ogbench.utils.load_dataset(
            str(path),
            ob_dtype=np.float32,
            action_dtype=np.float32,
            compact_dataset=compact,
            add_info=False,
        )
    except (ValueError, KeyError, IndexError, EOFError, OSError, zipfile.BadZipFile) as err:
        raise DatasetError(
            f"{path}: ogbench.utils.load_dataset cannot read it: {type(err).__name__}: {err}"
        ) from None


def _warn_no_final_terminal(path: Path) -> None:
    warnings.warn(
        f"{path} does not end with a terminal; its last row is taken as the end of the "
        "final trajectory.",
        stacklevel=4,  # the caller of load_ogbench_npz
    )


def _ogbench_states(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(o, o2, u, ends)`` of OGBench's state layout, by ``ogbench.utils.load_dataset``.

    Its regular (non-compact) output is the transitions: ``observations`` /
    ``next_observations`` / ``actions`` of the non-terminal rows, and
    ``terminals`` marking each trajectory's last transition.
    """
    data = _ogbench_load_dataset(path, compact=False)
    o, o2, u = data["observations"], data["next_observations"], data["actions"]
    ends = data["terminals"] > 0.5
    if len(o) != len(o2):
        # the file's last row is no terminal: load_dataset keeps it as a transition with
        # no next state; it is the final trajectory's last state instead
        _warn_no_final_terminal(path)
        o, u, ends = o[:-1], u[:-1], ends[:-1].copy()
        if ends.size:
            ends[-1] = True
    return o, o2, u, ends


def _ogbench_transitions(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(o, o2, u, ends)`` of a file that holds one transition per row.

    ``ogbench.utils.load_dataset`` never reads ``next_observations`` (its
    regular output shifts ``observations`` instead, wrong for this layout), so
    it reads the rest in its compact form (rows as stored; ``valids`` =
    ``1 - terminals``) and ``next_observations`` is read here.
    """
    data = _ogbench_load_dataset(path, compact=True)
    with np.load(path, allow_pickle=False) as f:
        o2 = np.asarray(f["next_observations"], dtype=np.float32)
    ends = data["valids"] < 0.5  # the file's terminals > 0.5
    if ends.size and not ends[-1]:
        _warn_no_final_terminal(path)
        ends = ends.copy()
        ends[-1] = True
    return data["observations"], o2, data["actions"], ends


def load_ogbench_npz(
    path: str | os.PathLike,
    task: str | GoalTask,
    *,
    achieved_goal_fn: Callable[[np.ndarray], Any] | None = None,
    metadata: Mapping[str, Any] | None = None,
    allow_nonfinite: bool = False,
) -> EpisodicDataset:
    """Load an OGBench ``.npz`` dataset, parsed by ``ogbench.utils.load_dataset``.

    OGBench files hold ``observations`` ``[M, obs]``, ``actions`` ``[M, act]``
    and ``terminals`` ``[M]`` (optionally ``qpos``, ``qvel``, ``button_states``,
    which are ignored). ``ogbench.utils.load_dataset`` turns them into
    transitions: rows are states stored trajectory by trajectory,
    ``terminals`` (0 / 1) marks the **last state** of each trajectory, and the
    transitions are ``(row i, action i, row i+1)`` for the non-terminal rows
    (the action of a terminal row is unused). A file that also holds
    ``next_observations`` is read as one transition per row instead, with
    ``terminals`` marking each trajectory's last transition
    (``load_dataset`` reads its other arrays; it ignores that key).

    Goals: OGBench's goals are observations (or an oracle representation of
    them). ``achieved_goal_fn(observations [K, obs]) -> [K, goal]`` maps
    observations to achieved goals; by default the identity, valid when the
    task's ``goal_dim`` equals its ``obs_dim``. The datasets carry no goals:
    ``desired_goal`` is set to the episode's final achieved goal (hindsight
    relabeling replaces it in training). Rewards / ``is_success`` come from
    the task's functions; trajectory ends are truncations (never terminations).
    NaN / inf are refused unless ``allow_nonfinite=True``; every ``.npy``
    header's declared size and the arrays' shapes are checked against the file
    and the task before anything is read.
    """
    task = get_task(task)
    path = Path(path)
    headers = _check_npz_sizes(path)
    files = _npz_keys(path)
    _check_ogbench_shapes(path, files, headers, task)
    goals = _ogbench_goals(task, achieved_goal_fn)
    if "next_observations" in files:
        layout = "transitions (next_observations given)"
        o, o2, u, ends = _ogbench_transitions(path)
    else:
        layout = "states (ogbench.utils.load_dataset convention)"
        o, o2, u, ends = _ogbench_states(path)
    if len(o) == 0:
        raise DatasetError(f"{path} holds no transitions.")
    ag, ag2 = goals(o), goals(o2)
    end_rows = np.flatnonzero(ends)
    lengths = torch.as_tensor(np.diff(np.concatenate([[-1], end_rows])), dtype=torch.int64)
    dg = torch.repeat_interleave(ag2[torch.as_tensor(end_rows)], lengths, dim=0)
    meta = {
        "policy": "unknown (imported OGBench dataset)",
        "source": {
            "format": "ogbench-npz",
            "path": str(path.absolute()),
            "sha256": _file_sha256(path),
            "layout": layout,
            "ignored_keys": sorted(files - {*_OGBENCH_KEYS, "next_observations"}),
            "desired_goal": "the episode's final achieved goal (OGBench datasets have no goals)",
        },
    }
    meta.update(metadata or {})
    with _naming(path):
        return EpisodicDataset.from_transitions(
            observation=o,
            next_observation=o2,
            achieved_goal=ag,
            next_achieved_goal=ag2,
            desired_goal=dg,
            action=u,
            episode_length=lengths,
            task=task,
            metadata=meta,
            allow_nonfinite=allow_nonfinite,
        )
