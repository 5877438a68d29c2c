"""Importers of public offline goal-conditioned data formats into :class:`EpisodicDataset`.

- :func:`load_gofar_pickle` / :func:`save_gofar_pickle`: the GoFAR / WGCSL
  ``buffer.pkl`` (a pickled dict ``'o' [N, T+1, obs]``, ``'ag' [N, T+1, goal]``,
  ``'g' [N, T, goal]``, ``'u' [N, T, act]``), read with a restricted unpickler
  that only rebuilds numpy arrays and plain containers.
- :func:`load_minari`: a Minari HDF5 dataset directory (``data/main_data.hdf5``),
  read with the ``minari`` package when it is installed (extra ``minari``), else
  with ``h5py``; the file is checked with ``h5py`` first, both imported lazily.
- :func:`load_ogbench_npz`: an OGBench ``.npz`` dataset, parsed by
  ``ogbench.utils.load_dataset`` after its headers are checked.

Rewards and success flags are always recomputed with the task's vectorised
``reward_fn`` / ``success_fn`` of (next achieved goal, desired goal) unless
stated otherwise, so that every source follows the registry's reward convention.

This module only re-exports; each format lives in its own module:
:mod:`~torchrl_gofar.data.import_gofar` (GoFAR / WGCSL pickles and their
restricted unpickler), :mod:`~torchrl_gofar.data.import_minari` (Minari and its
HDF5 safety checks), :mod:`~torchrl_gofar.data.import_ogbench` (OGBench npz and
its ``.npy`` header checks), with the helpers they share in
:mod:`~torchrl_gofar.data._import_common`. The private helpers are re-exported
too, so that what could be imported from here before the split still can; to
monkeypatch one, patch the module that defines it.
"""

from __future__ import annotations

from torchrl_gofar._atomic import atomic_path as atomic_path
from torchrl_gofar.data._import_common import _CHUNK as _CHUNK
from torchrl_gofar.data._import_common import _file_sha256 as _file_sha256
from torchrl_gofar.data._import_common import _naming as _naming
from torchrl_gofar.data._safe_pickle import _ALLOWED_GLOBALS as _ALLOWED_GLOBALS
from torchrl_gofar.data._safe_pickle import _numpy_internal as _numpy_internal
from torchrl_gofar.data._safe_pickle import _scan_pickle as _scan_pickle
from torchrl_gofar.data.dataset import DatasetError as DatasetError
from torchrl_gofar.data.dataset import DatasetTaskMismatchError as DatasetTaskMismatchError
from torchrl_gofar.data.dataset import EpisodicDataset as EpisodicDataset
from torchrl_gofar.data.import_gofar import RestrictedUnpickler as RestrictedUnpickler
from torchrl_gofar.data.import_gofar import _check_pickle_lengths as _check_pickle_lengths
from torchrl_gofar.data.import_gofar import _safe_pickle_load as _safe_pickle_load
from torchrl_gofar.data.import_gofar import load_gofar_pickle as load_gofar_pickle
from torchrl_gofar.data.import_gofar import save_gofar_pickle as save_gofar_pickle
from torchrl_gofar.data.import_minari import _MINARI_KEPT_METADATA as _MINARI_KEPT_METADATA
from torchrl_gofar.data.import_minari import _MINARI_MAX_DEPTH as _MINARI_MAX_DEPTH
from torchrl_gofar.data.import_minari import (
    MINARI_DECOMPRESSION_RATIO as MINARI_DECOMPRESSION_RATIO,
)
from torchrl_gofar.data.import_minari import MINARI_READERS as MINARI_READERS
from torchrl_gofar.data.import_minari import _check_h5_dataset as _check_h5_dataset
from torchrl_gofar.data.import_minari import _check_h5_tree as _check_h5_tree
from torchrl_gofar.data.import_minari import _check_minari_layout as _check_minari_layout
from torchrl_gofar.data.import_minari import _check_minari_spaces as _check_minari_spaces
from torchrl_gofar.data.import_minari import _import_h5py as _import_h5py
from torchrl_gofar.data.import_minari import _minari_episode as _minari_episode
from torchrl_gofar.data.import_minari import _minari_files as _minari_files
from torchrl_gofar.data.import_minari import _minari_package as _minari_package
from torchrl_gofar.data.import_minari import _read_minari_h5py as _read_minari_h5py
from torchrl_gofar.data.import_minari import _read_minari_metadata as _read_minari_metadata
from torchrl_gofar.data.import_minari import _read_minari_package as _read_minari_package
from torchrl_gofar.data.import_minari import _scan_minari_file as _scan_minari_file
from torchrl_gofar.data.import_minari import load_minari as load_minari
from torchrl_gofar.data.import_ogbench import _OGBENCH_KEYS as _OGBENCH_KEYS
from torchrl_gofar.data.import_ogbench import _check_npz_sizes as _check_npz_sizes
from torchrl_gofar.data.import_ogbench import _check_ogbench_shapes as _check_ogbench_shapes
from torchrl_gofar.data.import_ogbench import _npz_keys as _npz_keys
from torchrl_gofar.data.import_ogbench import _ogbench_goals as _ogbench_goals
from torchrl_gofar.data.import_ogbench import _ogbench_load_dataset as _ogbench_load_dataset
from torchrl_gofar.data.import_ogbench import _ogbench_states as _ogbench_states
from torchrl_gofar.data.import_ogbench import _ogbench_transitions as _ogbench_transitions
from torchrl_gofar.data.import_ogbench import _warn_no_final_terminal as _warn_no_final_terminal
from torchrl_gofar.data.import_ogbench import load_ogbench_npz as load_ogbench_npz
from torchrl_gofar.envs.registry import GoalTask as GoalTask
from torchrl_gofar.envs.registry import get_task as get_task

__all__ = [
    "RestrictedUnpickler",
    "load_gofar_pickle",
    "load_minari",
    "load_ogbench_npz",
    "save_gofar_pickle",
]
