"""Episodic offline datasets in TorchRL's TED layout, saved as memory-mapped tensors.

A dataset holds ``N`` transitions stored episode by episode, contiguously
(episode ``e`` occupies rows ``episode_start[e] .. episode_start[e] +
episode_length[e] - 1`` in time order), as one :class:`~tensordict.TensorDict`
of batch size ``[N]``::

    observation, achieved_goal, desired_goal, action        float32 [N, dim]
    next: observation, achieved_goal, desired_goal          float32 [N, dim]
    next: reward                                            float32 [N, 1]
    next: done, terminated, truncated, is_success           bool    [N, 1]
    episode, step                                           int64   [N]

The episode index (``episode_start`` / ``episode_length``) is rebuilt and
validated from ``episode`` / ``step`` whenever a dataset is built or loaded.
See ``docs/data.md`` for the on-disk format, the metadata and the checksum.

This module is the one concept of a dataset: the ``Dataset*Error`` classes,
:class:`EpisodicDataset`, then the work behind its methods, in this order:

* the layout checks and the episode index (:func:`check_finite`);
* the ``from_*`` constructors' array handling;
* ``concat``, ``mix`` and :func:`mix_datasets`;
* the on-disk format: the content checksum (a sha256 over the tensor files in
  sorted key order, each preceded by a key/dtype/shape header), the reading and
  checking of ``metadata.json`` and of the files it lists, the durable-write
  helpers (block reservation, fsync) and the clean-up of what an interrupted
  save left behind;
* ``save``: everything is written into a hidden temporary sibling directory
  (disk blocks reserved before any write through the memory map, every file
  fsync'ed, ``metadata.json`` last), then renamed into place;
* ``load``: the directory, ``metadata.json``, the files' sizes, the content
  checksum and the tensors' dtypes / shapes are checked before the dataset is
  built; nothing is ever unpickled.
"""

from __future__ import annotations

import errno
import glob
import hashlib
import json
import os
import platform
import re
import resource
import shutil
import uuid
import warnings
from collections.abc import Mapping, Sequence
from datetime import datetime, timezone
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import torch
from tensordict import MemoryMappedTensor, TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import (
    ImmutableDatasetWriter,
    RandomSampler,
    TensorDictReplayBuffer,
    TensorStorage,
)

from torchrl_gofar._machine import machine_description
from torchrl_gofar.data.packed_storage import PackedTensorStorage
from torchrl_gofar.envs.registry import GoalTask, get_task

__all__ = [
    "DatasetCorruptedError",
    "DatasetError",
    "DatasetFormatError",
    "DatasetNonFiniteError",
    "DatasetTaskMismatchError",
    "DatasetWriteError",
    "EpisodicDataset",
    "FORMAT_VERSION",
    "check_finite",
    "mix_datasets",
]


# --------------------------------------------------------------------------- errors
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


# --------------------------------------------------------------------------- format constants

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


# --------------------------------------------------------------------------- dataset


class EpisodicDataset:
    """An offline goal-conditioned dataset: TED-layout transitions plus an episode index.

    Args:
        data: a TensorDict of batch size ``[N]`` in the layout of this module
            (see ``docs/data.md``). Extra entries are kept (and saved).
        task: the registered task name (or :class:`~torchrl_gofar.envs.GoalTask`)
            the data was collected for; its dims are checked against the data.
        metadata: a JSON-serialisable dict describing the data. The keys
            ``"policy"`` (collection policy, a string) and ``"seeds"`` are
            recorded at the top level of ``metadata.json`` too.

    Raises:
        DatasetError: when the layout, dtypes, shapes, episode ids / steps or
            done flags are inconsistent (the message names the first bad row).
    """

    def __init__(
        self,
        data: TensorDictBase,
        task: str | GoalTask,
        metadata: Mapping[str, Any] | None = None,
        *,
        allow_nonfinite: bool = False,
    ) -> None:
        task_obj = get_task(task)
        self._setup(data, task_obj, task_obj.name, metadata, allow_nonfinite=allow_nonfinite)

    def _setup(
        self,
        data: TensorDictBase,
        task: GoalTask | None,
        task_name: str,
        metadata: Mapping[str, Any] | None,
        *,
        checksum: str | None = None,
        path: Path | None = None,
        file_metadata: dict | None = None,
        allow_nonfinite: bool = False,
    ) -> None:
        if not isinstance(data, TensorDictBase):
            raise DatasetError(f"expected a TensorDict, got {type(data).__name__}.")
        dims = _dims_of(task, data)
        _validate_layout(data, dims)
        if not allow_nonfinite:
            check_finite(data, None if path is None else str(path))
        meta = dict(metadata or {})
        try:
            json.dumps(meta)
        except (TypeError, ValueError) as err:
            raise DatasetError(f"metadata must be JSON-serialisable: {err}") from None
        self._data = data
        self._task = task
        self._task_name = task_name
        self._dims = dims
        self._metadata = meta
        self._episode_start, self._episode_length = _build_episode_index(data)
        self._checksum = checksum
        self._path = path
        self._file_metadata = file_metadata

    # ------------------------------------------------------------------ accessors
    @property
    def data(self) -> TensorDictBase:
        """The transitions (batch size ``[N]``); memory-mapped when loaded from disk."""
        return self._data

    @property
    def task(self) -> GoalTask | None:
        """The task, or ``None`` for a loaded dataset whose task is not registered here."""
        return self._task

    @property
    def task_name(self) -> str:
        return self._task_name

    @property
    def obs_dim(self) -> int:
        return self._dims["obs_dim"]

    @property
    def goal_dim(self) -> int:
        return self._dims["goal_dim"]

    @property
    def action_dim(self) -> int:
        return self._dims["action_dim"]

    @property
    def metadata(self) -> dict[str, Any]:
        """The user metadata (collection policy, seeds, composition, ...)."""
        return self._metadata

    @property
    def file_metadata(self) -> dict | None:
        """The full ``metadata.json`` of the directory this dataset was saved to / loaded from."""
        return self._file_metadata

    @property
    def checksum(self) -> str | None:
        """The content checksum recorded at the last save/load (``None`` before)."""
        return self._checksum

    @property
    def path(self) -> Path | None:
        return self._path

    @property
    def episode_start(self) -> Tensor:
        """``[E]`` int64: first row of each episode."""
        return self._episode_start

    @property
    def episode_length(self) -> Tensor:
        """``[E]`` int64: number of transitions of each episode."""
        return self._episode_length

    @property
    def episode_end(self) -> Tensor:
        """``[E]`` int64: one past the last row of each episode (``start + length``)."""
        return self._episode_start + self._episode_length

    @property
    def num_episodes(self) -> int:
        return int(self._episode_start.shape[0])

    @property
    def num_transitions(self) -> int:
        return int(self._data.batch_size[0])

    @property
    def device(self) -> torch.device:
        return self._data.get("observation").device

    def __len__(self) -> int:
        return self.num_transitions

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(task={self._task_name!r}, num_transitions="
            f"{self.num_transitions}, num_episodes={self.num_episodes}, obs_dim={self.obs_dim}, "
            f"goal_dim={self.goal_dim}, action_dim={self.action_dim}, device={self.device})"
        )

    def episode(self, index: int) -> TensorDictBase:
        """The transitions of episode ``index`` (a view of :attr:`data`)."""
        if not -self.num_episodes <= index < self.num_episodes:
            raise IndexError(f"episode {index} out of range ({self.num_episodes} episodes).")
        s = int(self._episode_start[index])
        return self._data[s : s + int(self._episode_length[index])]

    def episode_stats(self) -> dict[str, float]:
        """Episode counts, lengths, success at the last step, return (and final distance)."""
        last = self.episode_end - 1
        success = self._data.get(("next", "is_success")).reshape(-1)[last]
        reward = self._data.get(("next", "reward")).reshape(-1)
        ret = torch.zeros(self.num_episodes, dtype=torch.float64, device=reward.device)
        ret.index_add_(0, self._data.get("episode"), reward.to(torch.float64))
        lengths = self._episode_length.to(torch.float64)
        stats = {
            "num_episodes": self.num_episodes,
            "num_transitions": self.num_transitions,
            "mean_length": float(lengths.mean()),
            "min_length": int(self._episode_length.min()),
            "max_length": int(self._episode_length.max()),
            "success_rate": float(success.to(torch.float64).mean()),
            "mean_return": float(ret.mean()),
            "terminated_rate": float(
                self._data.get(("next", "terminated")).reshape(-1)[last].to(torch.float64).mean()
            ),
        }
        if self._task is not None:
            ag = self._data.get(("next", "achieved_goal"))[last]
            dg = self._data.get(("next", "desired_goal"))[last]
            stats["mean_final_distance"] = float(self._task.distance_fn(ag, dg).mean())
        return stats

    # ------------------------------------------------------------------ checksums
    def compute_checksum(self) -> str:
        """sha256 of the tensors in memory, as recorded by :meth:`save` (see docs/data.md)."""
        total = hashlib.sha256()
        for key, tensor in _leaves(self._data).items():
            total.update(_spec_header(key, _dtype_str(tensor.dtype), tensor.shape))
            for chunk in _tensor_bytes_chunks(tensor):
                total.update(chunk)
        return total.hexdigest()

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_transitions(
        cls,
        *,
        observation,
        next_observation,
        achieved_goal,
        next_achieved_goal,
        desired_goal,
        action,
        episode_length,
        task: str | GoalTask,
        reward=None,
        is_success=None,
        terminated=None,
        metadata: Mapping[str, Any] | None = None,
        allow_nonfinite: bool = False,
    ) -> EpisodicDataset:
        """Build a dataset from flat ``[N, dim]`` transition arrays stored episode by episode.

        ``episode_length`` ([E], summing to N) splits the rows into episodes.
        ``reward`` / ``is_success`` default to the task's ``reward_fn`` /
        ``success_fn`` of ``(next_achieved_goal, desired_goal)``. ``terminated``
        ([N], default all False) may only be True at an episode's last step;
        every episode end that is not terminated is marked truncated.
        """
        task = get_task(task)
        data = _transitions_tensordict(
            observation=observation,
            next_observation=next_observation,
            achieved_goal=achieved_goal,
            next_achieved_goal=next_achieved_goal,
            desired_goal=desired_goal,
            action=action,
            episode_length=episode_length,
            task=task,
            reward=reward,
            is_success=is_success,
            terminated=terminated,
        )
        return cls(data, task, metadata, allow_nonfinite=allow_nonfinite)

    @classmethod
    def from_episodes(
        cls,
        obs,
        ag,
        g,
        actions,
        *,
        task: str | GoalTask,
        reward=None,
        is_success=None,
        terminated=None,
        metadata: Mapping[str, Any] | None = None,
        allow_nonfinite: bool = False,
    ) -> EpisodicDataset:
        """Build a dataset from episode-major arrays of fixed-length episodes.

        Args:
            obs: ``[E, T+1, obs_dim]`` observations (the last is the final next state).
            ag: ``[E, T+1, goal_dim]`` achieved goals.
            g: ``[E, T, goal_dim]`` desired goals.
            actions: ``[E, T, action_dim]``.
            task: the task (name or object); its dims are checked.
            reward, is_success: ``[E, T]`` (or ``[E, T, 1]``); recomputed with the
                task's ``reward_fn`` / ``success_fn`` of (next achieved goal, goal)
                when not given.
            terminated: ``[E, T]`` bool, only allowed at the last step (default:
                no termination; episodes end truncated).
            metadata: see :class:`EpisodicDataset`.
        """
        arrays = _episodes_as_transitions(
            obs, ag, g, actions, reward=reward, is_success=is_success, terminated=terminated
        )
        return cls.from_transitions(
            **arrays, task=task, metadata=metadata, allow_nonfinite=allow_nonfinite
        )

    @classmethod
    def from_episode_list(
        cls,
        episodes: Sequence[Mapping[str, Any]],
        *,
        task: str | GoalTask,
        metadata: Mapping[str, Any] | None = None,
        allow_nonfinite: bool = False,
    ) -> EpisodicDataset:
        """Build a dataset from a list of (possibly variable-length) episodes.

        Each episode is a mapping with ``"obs"`` ``[L+1, obs_dim]``, ``"ag"``
        ``[L+1, goal_dim]``, ``"g"`` ``[L, goal_dim]``, ``"actions"`` ``[L,
        action_dim]`` and optionally ``"reward"``, ``"is_success"``,
        ``"terminated"`` (``[L]``; give them for all episodes or for none).
        """
        arrays = _episode_list_as_transitions(episodes)
        return cls.from_transitions(
            **arrays, task=task, metadata=metadata, allow_nonfinite=allow_nonfinite
        )

    # ------------------------------------------------------------------ combining
    @classmethod
    def concat(
        cls,
        datasets: Sequence[EpisodicDataset],
        metadata: Mapping[str, Any] | None = None,
        *,
        allow_nonfinite: bool = False,
    ) -> EpisodicDataset:
        """Concatenate datasets of the same task (episodes renumbered, order kept).

        NaN / inf in a float column is refused unless ``allow_nonfinite=True``.
        """
        return _concat(datasets, metadata, allow_nonfinite)

    @classmethod
    def mix(
        cls,
        datasets_with_fractions: Sequence[tuple[EpisodicDataset, float]],
        *,
        num_transitions: int | None = None,
        num_episodes: int | None = None,
        seed: int,
        metadata: Mapping[str, Any] | None = None,
        allow_nonfinite: bool = False,
    ) -> EpisodicDataset:
        """Build a mixture of whole episodes drawn without replacement from each source.

        Args:
            datasets_with_fractions: ``[(dataset, fraction), ...]`` with fractions
                summing to 1, e.g. ``[(expert, 0.1), (random, 0.9)]``.
            num_transitions: the size in transitions; each source contributes the
                fewest of its (randomly chosen) episodes covering its share
                ``round(fraction * num_transitions)`` (exact for fixed-length
                episodes whose length divides the share).
            num_episodes: alternatively the size in episodes; each source gives
                exactly its share (largest-remainder rounding, summing to it).
            seed: seeds the episode choice and the shuffle of episode order.
            metadata: extra user metadata (the composition is always recorded
                under ``"mixture"``).
            allow_nonfinite: accept NaN / inf in float columns (refused by default).

        The source of an episode is not recorded in the data (as in the paper's
        G.3); episodes are shuffled so that their order does not reveal it.
        """
        return _mix(
            datasets_with_fractions,
            num_transitions=num_transitions,
            num_episodes=num_episodes,
            seed=seed,
            metadata=metadata,
            allow_nonfinite=allow_nonfinite,
        )

    # ------------------------------------------------------------------ replay buffer
    def to_replay_buffer(
        self,
        batch_size: int,
        *,
        sampler=None,
        transforms: Sequence = (),
        device: torch.device | str | None = None,
        prefetch: int | None = None,
        generator: torch.Generator | None = None,
        packed: bool = False,
    ):
        """A :class:`~torchrl.data.TensorDictReplayBuffer` over this dataset's tensors.

        The storage is a :class:`~torchrl.data.TensorStorage` wrapping
        :attr:`data` itself (no copy; memory-mapped when loaded), written
        through an :class:`~torchrl.data.ImmutableDatasetWriter` (extending
        raises). Samples carry every entry, including ``episode``, ``step``
        and the buffer's ``index`` (the row). ``transforms`` are appended in
        order with ``rb.append_transform``. Passing a ``device`` other than
        the data's copies the data there once. ``packed=True`` stores the
        columns in a :class:`~torchrl_gofar.data.packed_storage.PackedTensorStorage`
        (an in-memory copy packed by dtype: a batch is one gather per dtype,
        what a training loop wants) instead of wrapping :attr:`data`.
        """
        data = self._data
        if device is not None and torch.device(device) != self.device:
            data = data.to(device)
        leaf_device = data.get("observation").device
        kwargs = {}
        if generator is not None:
            kwargs["generator"] = generator
        rb = TensorDictReplayBuffer(
            storage=(
                PackedTensorStorage(data, device=leaf_device)
                if packed
                else TensorStorage(data, device=leaf_device)
            ),
            sampler=sampler if sampler is not None else RandomSampler(),
            writer=ImmutableDatasetWriter(),
            batch_size=batch_size,
            prefetch=prefetch,
            **kwargs,
        )
        for transform in transforms:
            rb.append_transform(transform)
        return rb

    # ------------------------------------------------------------------ save / load
    def save(
        self, path: str | os.PathLike, *, overwrite: bool = False, allow_nonfinite: bool = False
    ) -> Path:
        """Write the dataset to the directory ``path``, atomically.

        The tensors are written as raw memory-mapped files under ``path/data/``
        and described in ``path/metadata.json`` (written last), in a hidden
        temporary sibling directory, fsync'ed, then renamed to ``path``. An
        existing ``path`` is refused unless ``overwrite=True`` (and then only if
        it is a dataset or empty); killed between the two renames of a replace,
        the next load or save puts the previous dataset back (with a warning).

        Disk blocks are reserved before any byte is written through the memory
        map, and ``ulimit -f`` is checked first, so a full disk or a file-size
        limit is a :class:`DatasetWriteError` (nothing changed at ``path``),
        never a signal. NaN / inf is refused unless ``allow_nonfinite=True``.

        Returns:
            the path written.
        """
        path, meta = _save(self, path, overwrite=overwrite, allow_nonfinite=allow_nonfinite)
        self._checksum = meta["checksum"]["value"]
        self._path = path
        self._file_metadata = meta
        return path

    @classmethod
    def load(
        cls,
        path: str | os.PathLike,
        task: str | GoalTask | None = None,
        *,
        verify: bool = True,
        device: torch.device | str = "cpu",
        allow_nonfinite: bool = False,
    ) -> EpisodicDataset:
        """Load a dataset written by :meth:`save`, memory-mapping its tensors (never unpickling).

        Args:
            path: the dataset directory.
            task: if given, the dataset's task name and dims must match it.
                Otherwise the recorded task is looked up in the registry (a
                warning is issued and :attr:`task` is ``None`` if it is not
                registered).
            verify: check the content checksum (reads the files once, in
                chunks, through the page cache). ``False`` skips it with a
                warning; sizes, metadata and layout are always checked.
            device: ``"cpu"`` keeps the tensors memory-mapped; another device
                copies them there.
            allow_nonfinite: accept NaN / inf in float columns (by default a
                :class:`DatasetNonFiniteError` names the column and first row).

        Raises:
            FileNotFoundError: no directory at ``path``.
            DatasetFormatError: not a dataset (e.g. an interrupted save) or an
                unknown format version.
            DatasetCorruptedError: missing / truncated / modified files or metadata, or
                a file in ``data/`` that ``metadata.json`` does not declare (e.g. a pickle).
            DatasetTaskMismatchError: the dataset was collected for another task.
        """
        return _load(cls, path, task, verify=verify, device=device, allow_nonfinite=allow_nonfinite)


# --------------------------------------------------------------------------- layout

_GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")
_BOOL_KEYS = ("done", "terminated", "truncated", "is_success")


def _key_str(key) -> str:
    return "/".join(key) if isinstance(key, tuple) else str(key)


def _leaves(data: TensorDictBase) -> dict[str, Tensor]:
    """Leaf tensors keyed by ``"a/b"`` strings, in the canonical (sorted) order."""
    out = {}
    for key, value in data.items(include_nested=True, leaves_only=True):
        if not isinstance(value, Tensor):
            raise DatasetError(
                f"entry {_key_str(key)!r} is a {type(value).__name__}; datasets hold tensors only."
            )
        out[_key_str(key)] = value
    return dict(sorted(out.items()))


def check_finite(data: TensorDictBase, where: str | None = None) -> None:
    """Raise :class:`DatasetNonFiniteError` if a float column of ``data`` holds NaN or inf.

    The message names the column, how many rows are bad and the first one, so
    that the episode can be found and fixed.
    """
    for key, column in _leaves(data).items():
        if not column.is_floating_point() or column.numel() == 0:
            continue
        bad = ~torch.isfinite(column.reshape(column.shape[0], -1)).all(-1)
        if bool(bad.any()):
            rows = bad.nonzero().reshape(-1)
            raise DatasetNonFiniteError(
                ("" if where is None else f"{where}: ")
                + f"column {key!r} holds NaN or inf in {rows.numel()} row(s), the first "
                f"is row {int(rows[0])}; NaN in the data turns every trained weight into NaN. "
                "Fix or drop those episodes (or pass allow_nonfinite=True to keep them)."
            )


def _first_true(mask: Tensor) -> int:
    return int(torch.argmax(mask.to(torch.int8)))


def _build_episode_index(data: TensorDictBase) -> tuple[Tensor, Tensor]:
    """Validate ``episode`` / ``step`` / done flags and return (start, length), vectorised."""
    episode = data.get("episode")
    step = data.get("step")
    n = episode.shape[0]
    is_start = torch.ones(n, dtype=torch.bool, device=episode.device)
    is_start[1:] = episode[1:] != episode[:-1]
    if int(episode[0]) != 0:
        raise DatasetError(f"the first row belongs to episode {int(episode[0])}; ids start at 0.")
    bad_id = is_start[1:] & (episode[1:] != episode[:-1] + 1)
    if bool(bad_id.any()):
        i = _first_true(bad_id) + 1
        raise DatasetError(
            f"row {i}: episode {int(episode[i])} follows episode {int(episode[i - 1])}; episodes "
            "must be stored contiguously with ids 0..E-1 in order."
        )
    expected = torch.zeros_like(step)
    expected[1:] = step[:-1] + 1
    expected[is_start] = 0
    bad_step = step != expected
    if bool(bad_step.any()):
        i = _first_true(bad_step)
        raise DatasetError(
            f"row {i}: episode {int(episode[i])} has step {int(step[i])} where step "
            f"{int(expected[i])} was expected (steps must run 0..L-1 in order)."
        )
    is_end = torch.ones_like(is_start)
    is_end[:-1] = is_start[1:]
    done = data.get(("next", "done")).reshape(n)
    terminated = data.get(("next", "terminated")).reshape(n)
    truncated = data.get(("next", "truncated")).reshape(n)
    if not bool((done == is_end).all()):
        i = _first_true(done != is_end)
        where = "ends" if bool(is_end[i]) else "does not end"
        raise DatasetError(
            f"row {i}: episode {int(episode[i])} {where} at step {int(step[i])} but "
            f"('next', 'done') is {bool(done[i])}; done must be True exactly at episode ends."
        )
    if not bool((done == (terminated | truncated)).all()):
        i = _first_true(done != (terminated | truncated))
        raise DatasetError(
            f"row {i}: ('next', 'done') is {bool(done[i])} but terminated={bool(terminated[i])}, "
            f"truncated={bool(truncated[i])}; done must equal terminated | truncated."
        )
    start = torch.nonzero(is_start).squeeze(1).to(torch.int64)
    length = torch.diff(start, append=torch.tensor([n], device=start.device))
    return start, length


def _validate_layout(data: TensorDictBase, dims: dict[str, int]) -> None:
    if not isinstance(data, TensorDictBase):
        raise DatasetError(f"expected a TensorDict, got {type(data).__name__}.")
    if data.batch_dims != 1:
        raise DatasetError(f"expected a batch size [N], got {list(data.batch_size)}.")
    if data.batch_size[0] == 0:
        raise DatasetError("the dataset is empty.")
    n = data.batch_size[0]
    feature = {
        "observation": dims["obs_dim"],
        "achieved_goal": dims["goal_dim"],
        "desired_goal": dims["goal_dim"],
    }
    expected: dict[tuple | str, tuple[torch.dtype, tuple[int, ...]]] = {}
    for k, d in feature.items():
        expected[k] = (torch.float32, (n, d))
        expected[("next", k)] = (torch.float32, (n, d))
    expected["action"] = (torch.float32, (n, dims["action_dim"]))
    expected[("next", "reward")] = (torch.float32, (n, 1))
    for k in _BOOL_KEYS:
        expected[("next", k)] = (torch.bool, (n, 1))
    expected["episode"] = (torch.int64, (n,))
    expected["step"] = (torch.int64, (n,))
    present = {_key_str(k) for k in data.keys(include_nested=True, leaves_only=True)}
    missing = [_key_str(k) for k in expected if _key_str(k) not in present]
    if missing:
        raise DatasetError(f"the dataset lacks the entries {missing} of the TED layout.")
    for key, (dtype, shape) in expected.items():
        t = data.get(key)
        if not isinstance(t, Tensor):
            raise DatasetError(f"entry {_key_str(key)!r} must be a tensor.")
        if t.dtype != dtype:
            raise DatasetError(f"entry {_key_str(key)!r} has dtype {t.dtype}; expected {dtype}.")
        if tuple(t.shape) != shape:
            raise DatasetError(
                f"entry {_key_str(key)!r} has shape {list(t.shape)}; expected {list(shape)}."
            )
    _leaves(data)  # every leaf must be a tensor


def _dims_of(task: GoalTask | None, data: TensorDictBase | None = None) -> dict[str, int]:
    if task is not None:
        return {"obs_dim": task.obs_dim, "goal_dim": task.goal_dim, "action_dim": task.action_dim}
    try:
        return {
            "obs_dim": int(data.get("observation").shape[-1]),
            "goal_dim": int(data.get("achieved_goal").shape[-1]),
            "action_dim": int(data.get("action").shape[-1]),
        }
    except KeyError as err:
        raise DatasetError(f"the dataset lacks an entry of the TED layout: {err}") from None


def _check_dims(task: GoalTask, dims: Mapping[str, int], what: str) -> None:
    for name, value in dims.items():
        if getattr(task, name) != value:
            raise DatasetTaskMismatchError(
                f"{what} has {name}={value}, but task {task.name!r} has {name}="
                f"{getattr(task, name)}."
            )


# --------------------------------------------------------------------------- builders
# The array side of the from_* constructors: numpy arrays / tensors coerced to float32 and
# bool tensors, their shapes checked against the task, the derived columns (next desired
# goal, reward and success from the task when not given, done flags, episode, step) made;
# the constructor validates the layout afterwards.


def _as_tensor(x, name: str) -> Tensor:
    if isinstance(x, Tensor):
        return x
    arr = np.asarray(x)
    if arr.dtype.kind not in "biuf":
        raise DatasetError(f"{name} has dtype {arr.dtype}; expected a numeric array.")
    if not arr.dtype.isnative:  # e.g. a big-endian array from a file: torch reads native only
        arr = arr.astype(arr.dtype.newbyteorder("="))
    return torch.as_tensor(arr)


def _as_float(x, name: str) -> Tensor:
    t = _as_tensor(x, name)
    if t.is_complex():
        raise DatasetError(f"{name} has dtype {t.dtype}; expected a real number array.")
    return t.to(torch.float32)


def _as_bool(x, name: str, shape: Sequence[int]) -> Tensor:
    t = _as_tensor(x, name)
    if t.dtype.is_floating_point:
        t = t > 0.5
    t = t.to(torch.bool)
    try:
        return t.reshape(*shape)
    except RuntimeError:
        raise DatasetError(
            f"{name} has shape {tuple(t.shape)}; expected {tuple(shape)} (or with a trailing 1)."
        ) from None


def _transitions_tensordict(
    *,
    observation,
    next_observation,
    achieved_goal,
    next_achieved_goal,
    desired_goal,
    action,
    episode_length,
    task: GoalTask,
    reward=None,
    is_success=None,
    terminated=None,
) -> TensorDict:
    """The TED-layout TensorDict of flat ``[N, dim]`` arrays (see ``from_transitions``)."""
    lengths = torch.as_tensor(np.asarray(episode_length), dtype=torch.int64).reshape(-1)
    if lengths.numel() == 0 or bool((lengths <= 0).any()):
        raise DatasetError("episode lengths must be positive (and there must be episodes).")
    n = int(lengths.sum())
    arrays = {
        "observation": (observation, task.obs_dim),
        ("next", "observation"): (next_observation, task.obs_dim),
        "achieved_goal": (achieved_goal, task.goal_dim),
        ("next", "achieved_goal"): (next_achieved_goal, task.goal_dim),
        "desired_goal": (desired_goal, task.goal_dim),
        "action": (action, task.action_dim),
    }
    tensors = {}
    for key, (value, dim) in arrays.items():
        t = _as_float(value, _key_str(key))
        if t.dim() != 2 or t.shape[0] != n or t.shape[1] != dim:
            raise DatasetTaskMismatchError(
                f"{_key_str(key)} has shape {list(t.shape)}; expected [{n}, {dim}] "
                f"(sum of episode lengths, task {task.name!r})."
            )
        tensors[key] = t
    dg = tensors["desired_goal"]
    tensors[("next", "desired_goal")] = dg.clone()
    next_ag = tensors[("next", "achieved_goal")]
    if reward is None:
        reward_t = task.reward_fn(next_ag, dg).to(torch.float32).reshape(n, 1)
    else:
        reward_t = _as_float(reward, "reward").reshape(n, 1)
    if is_success is None:
        success_t = task.success_fn(next_ag, dg).to(torch.bool).reshape(n, 1)
    else:
        success_t = _as_bool(is_success, "is_success", (n, 1))
    episode = torch.repeat_interleave(
        torch.arange(lengths.numel(), dtype=torch.int64), lengths, output_size=n
    )
    starts = torch.cumsum(lengths, 0) - lengths
    step = torch.arange(n, dtype=torch.int64) - torch.repeat_interleave(
        starts, lengths, output_size=n
    )
    is_end = torch.zeros(n, 1, dtype=torch.bool)
    is_end[starts + lengths - 1] = True
    if terminated is None:
        term_t = torch.zeros(n, 1, dtype=torch.bool)
    else:
        term_t = _as_bool(terminated, "terminated", (n, 1))
        if bool((term_t & ~is_end).any()):
            i = _first_true((term_t & ~is_end).reshape(-1))
            raise DatasetError(
                f"row {i} (episode {int(episode[i])}, step {int(step[i])}) is terminated "
                "before its episode's last step; an episode must end at termination."
            )
    tensors[("next", "reward")] = reward_t
    tensors[("next", "is_success")] = success_t
    tensors[("next", "terminated")] = term_t
    tensors[("next", "truncated")] = is_end & ~term_t
    tensors[("next", "done")] = is_end.clone()
    tensors["episode"] = episode
    tensors["step"] = step
    data = TensorDict(batch_size=[n])
    for key, value in tensors.items():
        data.set(key, value)
    return data


def _episodes_as_transitions(
    obs, ag, g, actions, *, reward=None, is_success=None, terminated=None
) -> dict[str, Any]:
    """Episode-major arrays of fixed-length episodes as the flat arrays of ``from_transitions``.

    Returns the keyword arguments of :meth:`EpisodicDataset.from_transitions`
    other than ``task``, ``metadata`` and ``allow_nonfinite``.
    """
    obs_t = _as_float(obs, "obs")
    ag_t = _as_float(ag, "ag")
    g_t = _as_float(g, "g")
    u_t = _as_float(actions, "actions")
    for name, t in (("obs", obs_t), ("ag", ag_t), ("g", g_t), ("actions", u_t)):
        if t.dim() != 3:
            raise DatasetError(f"{name} must be [E, T(+1), dim], got shape {list(t.shape)}.")
    e, t1 = obs_t.shape[:2]
    steps = t1 - 1
    if steps < 1:
        raise DatasetError(f"obs has {t1} steps; episodes need T+1 >= 2 observations.")
    for name, t, want in (("ag", ag_t, t1), ("g", g_t, steps), ("actions", u_t, steps)):
        if t.shape[0] != e or t.shape[1] != want:
            raise DatasetError(
                f"{name} has shape {list(t.shape)}; expected [{e}, {want}, ...] to match "
                f"obs {list(obs_t.shape)} ([E, T+1, ...])."
            )
    n = e * steps

    def flat(x, name):
        if x is None:
            return None
        x = torch.as_tensor(np.asarray(x) if not isinstance(x, Tensor) else x)
        if x.numel() != n:
            raise DatasetError(f"{name} has shape {list(x.shape)}; expected [{e}, {steps}].")
        return x.reshape(n)

    return {
        "observation": obs_t[:, :-1].reshape(n, -1),
        "next_observation": obs_t[:, 1:].reshape(n, -1),
        "achieved_goal": ag_t[:, :-1].reshape(n, -1),
        "next_achieved_goal": ag_t[:, 1:].reshape(n, -1),
        "desired_goal": g_t.reshape(n, -1),
        "action": u_t.reshape(n, -1),
        "episode_length": torch.full((e,), steps, dtype=torch.int64),
        "reward": flat(reward, "reward"),
        "is_success": flat(is_success, "is_success"),
        "terminated": flat(terminated, "terminated"),
    }


def _episode_list_as_transitions(episodes: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """A list of (possibly variable-length) episodes as the flat arrays of ``from_transitions``.

    Returns the keyword arguments of :meth:`EpisodicDataset.from_transitions`
    other than ``task``, ``metadata`` and ``allow_nonfinite``.
    """
    if len(episodes) == 0:
        raise DatasetError("no episodes given.")
    parts: dict[str, list[Tensor]] = {k: [] for k in ("o", "o2", "ag", "ag2", "g", "u")}
    optional = {k: [] for k in ("reward", "is_success", "terminated")}
    lengths = []
    for i, ep in enumerate(episodes):
        missing = [k for k in ("obs", "ag", "g", "actions") if k not in ep]
        if missing:
            raise DatasetError(f"episode {i} lacks {missing}.")
        o, a = _as_float(ep["obs"], "obs"), _as_float(ep["ag"], "ag")
        g, u = _as_float(ep["g"], "g"), _as_float(ep["actions"], "actions")
        length = u.shape[0] if u.dim() == 2 else -1
        if (
            length < 1
            or o.dim() != 2
            or a.dim() != 2
            or g.dim() != 2
            or o.shape[0] != length + 1
            or a.shape[0] != length + 1
            or g.shape[0] != length
        ):
            raise DatasetError(
                f"episode {i}: expected obs/ag [L+1, dim] and g/actions [L, dim] with L >= 1, "
                f"got obs {list(o.shape)}, ag {list(a.shape)}, g {list(g.shape)}, "
                f"actions {list(u.shape)}."
            )
        lengths.append(length)
        parts["o"].append(o[:-1])
        parts["o2"].append(o[1:])
        parts["ag"].append(a[:-1])
        parts["ag2"].append(a[1:])
        parts["g"].append(g)
        parts["u"].append(u)
        for k in optional:
            if k in ep and ep[k] is not None:
                v = torch.as_tensor(np.asarray(ep[k]) if not isinstance(ep[k], Tensor) else ep[k])
                if v.numel() != length:
                    raise DatasetError(
                        f"episode {i}: {k} has {v.numel()} entries, expected {length}."
                    )
                optional[k].append(v.reshape(length))
    opt = {}
    for k, vals in optional.items():
        if vals and len(vals) != len(episodes):
            raise DatasetError(f"{k} is given for some episodes but not all.")
        opt[k] = torch.cat(vals) if vals else None
    cat = {k: torch.cat(v) for k, v in parts.items()}
    return {
        "observation": cat["o"],
        "next_observation": cat["o2"],
        "achieved_goal": cat["ag"],
        "next_achieved_goal": cat["ag2"],
        "desired_goal": cat["g"],
        "action": cat["u"],
        "episode_length": torch.tensor(lengths, dtype=torch.int64),
        **opt,
    }


# --------------------------------------------------------------------------- concat / mix
# A mixture draws whole episodes without replacement from each source, in proportion to
# its fraction, shuffles their order and records its composition under "mixture".


def mix_datasets(
    datasets_with_fractions: Sequence[tuple[EpisodicDataset, float]],
    *,
    num_transitions: int | None = None,
    num_episodes: int | None = None,
    seed: int,
    metadata: Mapping[str, Any] | None = None,
) -> EpisodicDataset:
    """Alias of :meth:`EpisodicDataset.mix`."""
    return EpisodicDataset.mix(
        datasets_with_fractions,
        num_transitions=num_transitions,
        num_episodes=num_episodes,
        seed=seed,
        metadata=metadata,
    )


# --------------------------------------------------------------------------- concat / mix helpers


def _check_compatible(datasets: Sequence[EpisodicDataset]) -> None:
    if not datasets:
        raise DatasetError("no datasets given.")
    first = datasets[0]
    keys = {k: (v.dtype, tuple(v.shape[1:])) for k, v in _leaves(first.data).items()}
    for i, d in enumerate(datasets[1:], 1):
        if d.task_name != first.task_name:
            raise DatasetTaskMismatchError(
                f"dataset {i} was collected for {d.task_name}, dataset 0 for {first.task_name}."
            )
        other = {k: (v.dtype, tuple(v.shape[1:])) for k, v in _leaves(d.data).items()}
        if other != keys:
            diff = sorted(set(other.items()) ^ set(keys.items()))
            raise DatasetError(f"dataset {i} has other entries than dataset 0: {diff}.")


def _source_summary(d: EpisodicDataset) -> dict:
    return {
        "task": d.task_name,
        "num_episodes": d.num_episodes,
        "num_transitions": d.num_transitions,
        "policy": d.metadata.get("policy", "unknown"),
        "seeds": d.metadata.get("seeds"),
        "checksum": d.checksum,
        "path": str(d.path) if d.path is not None else None,
    }


def _like(
    template: EpisodicDataset, data: TensorDictBase, metadata, allow_nonfinite: bool = False
) -> EpisodicDataset:
    obj = EpisodicDataset.__new__(EpisodicDataset)
    obj._setup(data, template.task, template.task_name, metadata, allow_nonfinite=allow_nonfinite)
    return obj


def _episode_rows(start: Tensor, length: Tensor) -> Tensor:
    """Row indices of the episodes ``(start, length)``, concatenated in the given order."""
    total = int(length.sum())
    offsets = torch.cumsum(length, 0) - length
    return torch.arange(total, dtype=torch.int64) + torch.repeat_interleave(
        start - offsets, length, output_size=total
    )


def _apportion(fractions: Sequence[float], total: int) -> list[int]:
    """Integer counts proportional to ``fractions`` summing exactly to ``total``."""
    ideal = [f * total for f in fractions]
    counts = [int(np.floor(x + 1e-9)) for x in ideal]
    left = total - sum(counts)
    order = sorted(range(len(ideal)), key=lambda i: (-(ideal[i] - counts[i]), i))
    for i in order[:left]:
        counts[i] += 1
    return counts


# --------------------------------------------------------------------------- concat


def _concat(
    datasets: Sequence[EpisodicDataset],
    metadata: Mapping[str, Any] | None,
    allow_nonfinite: bool,
) -> EpisodicDataset:
    """Concatenate datasets of the same task (see :meth:`EpisodicDataset.concat`)."""
    datasets = list(datasets)
    _check_compatible(datasets)
    data = torch.cat([d.data.to(datasets[0].device) for d in datasets], 0)
    offsets = np.cumsum([0] + [d.num_episodes for d in datasets[:-1]])
    shift = torch.repeat_interleave(
        torch.as_tensor(offsets, dtype=torch.int64, device=data.device),
        torch.tensor([len(d) for d in datasets], device=data.device),
    )
    data.set("episode", data.get("episode") + shift)
    if metadata is None:
        metadata = {
            "policy": "concatenation of: "
            + "; ".join(str(d.metadata.get("policy", "unknown")) for d in datasets),
            "seeds": [d.metadata.get("seeds") for d in datasets],
            "concat": [_source_summary(d) for d in datasets],
        }
    return _like(datasets[0], data, metadata, allow_nonfinite)


# --------------------------------------------------------------------------- mix


def _mix(
    datasets_with_fractions: Sequence[tuple[EpisodicDataset, float]],
    *,
    num_transitions: int | None,
    num_episodes: int | None,
    seed: int,
    metadata: Mapping[str, Any] | None,
    allow_nonfinite: bool,
) -> EpisodicDataset:
    """A mixture of whole episodes from each source (see :meth:`EpisodicDataset.mix`)."""
    datasets, fractions, total = _check_mix_request(
        datasets_with_fractions, num_transitions, num_episodes
    )
    shares = _apportion(fractions, int(total))
    gen = torch.Generator().manual_seed(int(seed))
    chosen = _choose_episodes(datasets, shares, by_episodes=num_episodes is not None, gen=gen)
    src_id = torch.cat([torch.full((len(c),), i, dtype=torch.int64) for i, c in enumerate(chosen)])
    local = torch.cat(chosen)
    # shuffled so that the order of the episodes does not reveal their source
    order = torch.randperm(local.numel(), generator=gen)
    src_id, local = src_id[order], local[order]
    out, lengths, composition = _gather_episodes(datasets, fractions, src_id, local)
    meta = dict(metadata or {})
    meta.setdefault(
        "policy",
        "mixture: "
        + ", ".join(
            f"{100 * f:g}% {d.metadata.get('policy', 'unknown')}"
            for d, f in zip(datasets, fractions, strict=True)
        ),
    )
    meta.setdefault(
        "seeds", {"mixture": int(seed), "sources": [d.metadata.get("seeds") for d in datasets]}
    )
    meta["mixture"] = {
        "seed": int(seed),
        "requested": {"num_transitions": num_transitions, "num_episodes": num_episodes},
        "num_transitions": len(out),
        "num_episodes": int(lengths.numel()),
        "components": composition,
    }
    return _like(datasets[0], out, meta, allow_nonfinite)


def _check_mix_request(
    datasets_with_fractions: Sequence[tuple[EpisodicDataset, float]],
    num_transitions: int | None,
    num_episodes: int | None,
) -> tuple[list[EpisodicDataset], list[float], int | float]:
    """The sources, their fractions and the requested size, after checking all three."""
    pairs = list(datasets_with_fractions)
    if not pairs:
        raise DatasetError("mix needs at least one (dataset, fraction) pair.")
    if (num_transitions is None) == (num_episodes is None):
        raise DatasetError("give exactly one of num_transitions or num_episodes.")
    datasets = [d for d, _ in pairs]
    fractions = [float(f) for _, f in pairs]
    if any(f < 0 for f in fractions) or abs(sum(fractions) - 1.0) > 1e-6:
        raise DatasetError(f"fractions must be >= 0 and sum to 1, got {fractions}.")
    _check_compatible(datasets)
    total = num_transitions if num_transitions is not None else num_episodes
    if int(total) != total or total <= 0:
        raise DatasetError(f"the requested size must be a positive integer, got {total}.")
    return datasets, fractions, total


def _choose_episodes(
    datasets: Sequence[EpisodicDataset],
    shares: Sequence[int],
    *,
    by_episodes: bool,
    gen: torch.Generator,
) -> list[Tensor]:
    """Per source, the local ids of its randomly chosen episodes covering its share.

    A share counts episodes when ``by_episodes``, transitions otherwise.
    """
    chosen = []
    for i, (d, share) in enumerate(zip(datasets, shares, strict=True)):
        perm = torch.randperm(d.num_episodes, generator=gen)
        if by_episodes:
            k = share
        else:
            cum = torch.cumsum(d.episode_length.cpu()[perm], 0)
            # fewest episodes whose lengths add up to at least the share
            k = int(torch.searchsorted(cum, torch.tensor(share))) + 1 if share > 0 else 0
        if k > d.num_episodes:
            need = f"{share} episodes" if by_episodes else f"{share} transitions"
            raise DatasetError(
                f"source {i} has {d.num_episodes} episodes ({len(d)} transitions), too few "
                f"for its share of {need}."
            )
        chosen.append(perm[:k])
    return chosen


def _gather_episodes(
    datasets: Sequence[EpisodicDataset],
    fractions: Sequence[float],
    src_id: Tensor,
    local: Tensor,
) -> tuple[TensorDictBase, Tensor, list[dict]]:
    """Copy episode ``local[j]`` of source ``src_id[j]`` to the ``j``-th place, renumbered.

    Returns the mixed transitions, the length of each of their episodes and the
    composition (per source: fraction, episodes, transitions, source summary).
    """
    device = datasets[0].device
    lengths = torch.empty(local.numel(), dtype=torch.int64)
    for i, d in enumerate(datasets):
        sel = src_id == i
        lengths[sel] = d.episode_length.cpu()[local[sel]]
    n = int(lengths.sum())
    dest_start = torch.cumsum(lengths, 0) - lengths
    out = datasets[0].data.apply(
        lambda t: torch.empty((n, *t.shape[1:]), dtype=t.dtype, device=device),
        batch_size=[n],
    )
    composition = []
    for i, d in enumerate(datasets):
        sel = src_id == i
        src_rows = _episode_rows(d.episode_start.cpu()[local[sel]], lengths[sel])
        dst_rows = _episode_rows(dest_start[sel], lengths[sel])
        if dst_rows.numel():
            out[dst_rows.to(device)] = d.data[src_rows.to(d.device)].to(device)
        composition.append(
            {
                "fraction": fractions[i],
                "num_episodes": int(sel.sum()),
                "num_transitions": int(lengths[sel].sum()),
                "source": _source_summary(d),
            }
        )
    out.set(
        "episode",
        torch.repeat_interleave(
            torch.arange(lengths.numel(), dtype=torch.int64), lengths, output_size=n
        ).to(device),
    )
    return out, lengths, composition


# --------------------------------------------------------------------------- format: checksum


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


# --------------------------------------------------------------------------- format: metadata.json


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


# --------------------------------------------------------------------------- format: tensor tree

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


# --------------------------------------------------------------------------- format: durable writes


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


# --------------------------------------------------------------------------- format: leftovers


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
# The load warnings point at the caller of EpisodicDataset.load: stacklevel counts
# _load -> EpisodicDataset.load -> caller.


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
