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

This module holds :class:`EpisodicDataset`; the work behind its methods lives
in sibling modules:

* :mod:`~torchrl_gofar.data.errors`: the ``Dataset*Error`` classes;
* :mod:`~torchrl_gofar.data.dataset_layout`: the layout checks, the episode
  index, :func:`check_finite`;
* :mod:`~torchrl_gofar.data.dataset_builders`: the ``from_*`` constructors;
* :mod:`~torchrl_gofar.data.mixing`: ``concat``, ``mix`` and :func:`mix_datasets`;
* :mod:`~torchrl_gofar.data.dataset_format`: the on-disk format (checksum,
  ``metadata.json``, file checks, fsync, leftovers of interrupted saves);
* :mod:`~torchrl_gofar.data.dataset_io`: the ``save`` / ``load`` procedures.
"""

from __future__ import annotations

import errno  # noqa: F401
import hashlib
import json
import os
import platform  # noqa: F401
import re  # noqa: F401
import shutil  # noqa: F401
import uuid  # noqa: F401
import warnings  # noqa: F401
from collections.abc import Mapping, Sequence
from datetime import datetime, timezone  # noqa: F401
from importlib import metadata as importlib_metadata  # noqa: F401
from pathlib import Path
from typing import Any

import numpy as np  # noqa: F401
import torch
from tensordict import TensorDict, TensorDictBase  # noqa: F401
from torch import Tensor

from torchrl_gofar.data.dataset_builders import (  # noqa: F401
    _as_bool,
    _as_float,
    _as_tensor,
    _episode_list_as_transitions,
    _episodes_as_transitions,
    _transitions_tensordict,
)
from torchrl_gofar.data.dataset_format import (  # noqa: F401
    _CHUNK_BYTES,
    _DISK_FULL,
    _OLD_MARK,
    _PARTIAL_MARK,
    _PARTIAL_NAME,
    _VERSIONED_PACKAGES,
    DATA_DIR,
    FORMAT_NAME,
    FORMAT_VERSION,
    METADATA_FILE,
    _check_files,
    _check_metadata_types,
    _clean_leftovers,
    _dtype_str,
    _file_chunks,
    _fsync_path,
    _fsync_tree,
    _hash_files,
    _metadata_digest,
    _package_versions,
    _pid_alive,
    _read_metadata,
    _remove_tree,
    _reserve,
    _spec_header,
    _tensor_bytes_chunks,
)
from torchrl_gofar.data.dataset_io import _load, _save
from torchrl_gofar.data.dataset_layout import (  # noqa: F401
    _BOOL_KEYS,
    _GOAL_KEYS,
    _build_episode_index,
    _check_dims,
    _dims_of,
    _first_true,
    _key_str,
    _leaves,
    _validate_layout,
    check_finite,
)
from torchrl_gofar.data.errors import (  # noqa: F401
    DatasetCorruptedError,
    DatasetError,
    DatasetFormatError,
    DatasetNonFiniteError,
    DatasetTaskMismatchError,
    DatasetWriteError,
)
from torchrl_gofar.data.mixing import (  # noqa: F401
    _apportion,
    _check_compatible,
    _concat,
    _episode_rows,
    _like,
    _mix,
    _source_summary,
    mix_datasets,
)
from torchrl_gofar.data.packed_storage import PackedTensorStorage
from torchrl_gofar.envs.registry import GoalTask, get_task

# The imports marked F401 keep every name this module defined or imported before
# it was split importable from it (tests and sibling modules use private ones).
# Note: save / load look the format helpers up in dataset_io, so monkeypatch
# them there (e.g. ``torchrl_gofar.data.dataset_io._fsync_tree``).

__all__ = [
    "DatasetCorruptedError",
    "DatasetError",
    "DatasetFormatError",
    "DatasetTaskMismatchError",
    "EpisodicDataset",
    "FORMAT_VERSION",
    "mix_datasets",
]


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
        from torchrl.data import (
            ImmutableDatasetWriter,
            RandomSampler,
            TensorDictReplayBuffer,
            TensorStorage,
        )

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
