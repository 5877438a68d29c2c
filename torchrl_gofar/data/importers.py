"""Importers of public offline goal-conditioned data formats into :class:`EpisodicDataset`.

- :func:`load_gofar_pickle` / :func:`save_gofar_pickle`: the GoFAR / WGCSL
  ``buffer.pkl`` (a pickled dict ``'o' [N, T+1, obs]``, ``'ag' [N, T+1, goal]``,
  ``'g' [N, T, goal]``, ``'u' [N, T, act]``), read with a restricted unpickler
  that only rebuilds numpy arrays and plain containers.
- :func:`load_minari`: a Minari HDF5 dataset directory (``data/main_data.hdf5``);
  needs ``h5py``, imported lazily.
- :func:`load_ogbench_npz`: an OGBench ``.npz`` dataset.

Rewards and success flags are always recomputed with the task's vectorised
``reward_fn`` / ``success_fn`` of (next achieved goal, desired goal) unless
stated otherwise, so that every source follows the registry's reward convention.
"""

from __future__ import annotations

import _compat_pickle
import collections
import contextlib
import hashlib
import importlib
import io
import json
import os
import pickle
import pickletools
import re
import warnings
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchrl_gofar._atomic import atomic_path
from torchrl_gofar.data.dataset import (
    DatasetError,
    DatasetTaskMismatchError,
    EpisodicDataset,
)
from torchrl_gofar.envs.registry import GoalTask, get_task

__all__ = [
    "RestrictedUnpickler",
    "load_gofar_pickle",
    "load_minari",
    "load_ogbench_npz",
    "save_gofar_pickle",
]

_CHUNK = 8 << 20


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


# --------------------------------------------------------------------------- GoFAR / WGCSL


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


@contextlib.contextmanager
def _naming(path: Path):
    """Put the source file's name in front of a dataset error raised while importing it."""
    try:
        yield
    except DatasetError as err:
        raise type(err)(f"{path}: {err}") from None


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


def _check_npz_sizes(path: Path) -> None:
    """Refuse an ``.npz`` member whose ``.npy`` header declares more data than it holds.

    ``np.load`` allocates the declared array before reading a zip member, so a
    crafted header is a ``MemoryError``; here each header is read first and its
    size checked against the member's size and a budget of 100x the file's size
    (+64 MiB) shared by all members (a decompression bomb is refused too).
    """
    budget = 100 * path.stat().st_size + (64 << 20)
    try:
        with zipfile.ZipFile(path) as z:
            for info in z.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                with z.open(info) as fp:
                    version = np.lib.format.read_magic(fp)
                    if version == (1, 0):
                        shape, _, dtype = np.lib.format.read_array_header_1_0(fp)
                    else:
                        shape, _, dtype = np.lib.format.read_array_header_2_0(fp)
                nbytes = int(np.prod(shape, dtype=np.float64) * dtype.itemsize)
                if nbytes > info.file_size or nbytes > budget:
                    raise DatasetError(
                        f"{path}: {info.filename} declares {nbytes} bytes ({list(shape)} x "
                        f"{dtype}), more than the file holds; refused (a corrupt or crafted file)."
                    )
                budget -= nbytes
    except DatasetError:
        raise
    except (zipfile.BadZipFile, ValueError, EOFError) as err:
        raise DatasetError(f"{path} is not a valid .npz file: {err}") from None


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


# --------------------------------------------------------------------------- Minari


def _import_h5py():
    try:
        import h5py
    except ImportError:  # pragma: no cover - depends on the environment
        raise ImportError(
            "load_minari needs h5py to read Minari's HDF5 files: pip install h5py"
        ) from None
    return h5py


def _minari_files(path: Path) -> tuple[Path, Path | None]:
    if path.is_file():
        h5 = path
    elif (path / "data" / "main_data.hdf5").is_file():
        h5 = path / "data" / "main_data.hdf5"
    elif (path / "main_data.hdf5").is_file():
        h5 = path / "main_data.hdf5"
    else:
        raise FileNotFoundError(
            f"no Minari dataset at {path} (expected {path}/data/main_data.hdf5)."
        )
    for candidate in (h5.parent / "metadata.json", h5.parent.parent / "metadata.json"):
        if candidate.is_file():
            return h5, candidate
    return h5, None


#: the largest total size a Minari HDF5 file may decompress to, as a multiple of its size
MINARI_DECOMPRESSION_RATIO = 100


def _read_h5_array(h5py, parent, key: str, where: str, budget: list[float]) -> np.ndarray:
    """Read one HDF5 dataset, refusing what an untrusted file could abuse.

    Refused: external links (another file's data), external raw storage (the
    bytes of any file on disk presented as a dataset), virtual datasets, and
    declared sizes beyond what the file can hold (``budget``: bytes left, shared
    by every read of the file) -- checked before anything is allocated.
    """
    link = parent.get(key, getlink=True)
    if isinstance(link, h5py.ExternalLink):
        raise DatasetError(f"{where} is an external link to {link.filename!r}; refused.")
    ds = parent[key]
    if not isinstance(ds, h5py.Dataset):
        raise DatasetError(f"{where} must be an array, got {type(ds).__name__}.")
    if ds.external:
        raise DatasetError(f"{where} keeps its data in external files {ds.external!r}; refused.")
    if ds.is_virtual:
        raise DatasetError(f"{where} is a virtual dataset (data from other files); refused.")
    nbytes = int(np.prod(ds.shape, dtype=np.float64) * ds.dtype.itemsize)
    if nbytes > budget[0]:
        raise DatasetError(
            f"{where} declares {nbytes} bytes ({ds.shape} x {ds.dtype}), more than the file "
            "can hold; refused (a corrupt or crafted file)."
        )
    budget[0] -= nbytes
    return ds[()]


def load_minari(
    path: str | os.PathLike,
    task: str | GoalTask,
    *,
    recompute_reward: bool = True,
    metadata: Mapping[str, Any] | None = None,
    allow_nonfinite: bool = False,
) -> EpisodicDataset:
    """Load a Minari dataset (HDF5 storage) from a local directory, without ``minari``.

    Args:
        path: the dataset directory (holding ``data/main_data.hdf5`` and
            ``data/metadata.json``), its ``data`` directory, or the HDF5 file.
            Each ``episode_<id>`` group must hold ``observations`` as a group
            with ``observation`` / ``achieved_goal`` / ``desired_goal``
            (``[L+1, dim]``, a goal-conditioned Dict observation space),
            ``actions`` ``[L, act]``, ``rewards``, ``terminations`` and
            ``truncations`` ``[L]``. ``infos`` are ignored.
        task: the task the data comes from; dims are checked.
        recompute_reward: recompute rewards with the task's ``reward_fn``
            (default) or keep the file's. ``is_success`` is always recomputed.
        metadata: extra user metadata.
        allow_nonfinite: accept NaN / inf (refused by default, naming the key and row).

    Episodes are read in the order of their numeric ids; an episode may only be
    terminated at its last step (its end is truncated otherwise).
    """
    h5py = _import_h5py()
    task = get_task(task)
    h5_path, meta_path = _minari_files(Path(path))
    minari_meta: dict = {}
    if meta_path is not None:
        try:
            minari_meta = json.loads(meta_path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raise DatasetError(f"{meta_path} is not valid JSON: {err}") from None
        fmt = minari_meta.get("data_format", "hdf5")
        if fmt != "hdf5":
            raise DatasetError(
                f"{meta_path}: Minari data_format {fmt!r} is not supported (only 'hdf5')."
            )
    episodes = []
    # what a file of this size can honestly decompress to (float data rarely compresses
    # 20x; the margin keeps small test files working): a bound before any allocation
    budget = [MINARI_DECOMPRESSION_RATIO * os.path.getsize(h5_path) + (64 << 20)]
    with h5py.File(h5_path, "r") as f:
        names = [k for k in f.keys() if re.fullmatch(r"episode_\d+", k)]
        names.sort(key=lambda k: int(k.split("_")[1]))
        if not names:
            raise DatasetError(f"{h5_path} holds no episode_<id> groups.")
        expected_total = minari_meta.get("total_episodes")
        if expected_total is not None and int(expected_total) != len(names):
            raise DatasetError(
                f"{h5_path} holds {len(names)} episodes but {meta_path} says {expected_total}: "
                "the dataset is incomplete."
            )
        for name in names:
            for parent, key in ((f, name), (f[name], "observations")):
                if isinstance(parent.get(key, getlink=True), h5py.ExternalLink):
                    raise DatasetError(f"{h5_path}:{name} links to another file; refused.")
            group = f[name]
            # any member resolved below (even by a type check) must not open another file
            members = [(group, k) for k in group]
            if isinstance(group.get("observations"), h5py.Group):
                members += [(group["observations"], k) for k in group["observations"]]
            for parent, key in members:
                if isinstance(parent.get(key, getlink=True), h5py.ExternalLink):
                    raise DatasetError(
                        f"{h5_path}:{parent.name}/{key} is an external link to another file; "
                        "refused."
                    )
            obs = group.get("observations")
            if not isinstance(obs, h5py.Group) or not all(
                k in obs for k in ("observation", "achieved_goal", "desired_goal")
            ):
                found = list(obs.keys()) if isinstance(obs, h5py.Group) else type(obs).__name__
                raise DatasetError(
                    f"{h5_path}:{name}/observations must be a group with observation, "
                    f"achieved_goal and desired_goal (a goal-conditioned Dict space); found "
                    f"{found}."
                )
            for key in ("actions", "rewards", "terminations", "truncations"):
                if key not in group:
                    raise DatasetError(f"{h5_path}:{name} lacks {key!r}.")

            def read(parent, key, where=f"{h5_path}:{name}"):  # noqa: B023 (used at once)
                return _read_h5_array(h5py, parent, key, f"{where}/{key}", budget)

            o = read(obs, "observation", f"{h5_path}:{name}/observations")
            ag = read(obs, "achieved_goal", f"{h5_path}:{name}/observations")
            dg = read(obs, "desired_goal", f"{h5_path}:{name}/observations")
            if not isinstance(group["actions"], h5py.Dataset):
                raise DatasetError(f"{h5_path}:{name}/actions must be one array (a Box space).")
            u = read(group, "actions")
            rewards = np.asarray(read(group, "rewards")).reshape(-1)
            term = np.asarray(read(group, "terminations")).reshape(-1).astype(bool)
            length = len(u)
            for key, arr, want in (
                ("observation", o, length + 1),
                ("achieved_goal", ag, length + 1),
                ("desired_goal", dg, length + 1),
                ("rewards", rewards, length),
                ("terminations", term, length),
            ):
                if len(arr) != want:
                    raise DatasetError(
                        f"{h5_path}:{name}: {key} has {len(arr)} entries, expected {want} "
                        f"for {length} actions."
                    )
            if length and bool(term[:-1].any()):
                raise DatasetError(
                    f"{h5_path}:{name} is terminated at step {int(np.argmax(term))}, before its "
                    f"last step {length - 1}."
                )
            episode = {"obs": o, "ag": ag, "g": dg[:-1], "actions": u, "terminated": term}
            if not recompute_reward:
                episode["reward"] = rewards
            episodes.append(episode)
    kept = {
        k: minari_meta[k]
        for k in (
            "dataset_id",
            "total_episodes",
            "total_steps",
            "algorithm_name",
            "author",
            "code_permalink",
            "minari_version",
            "data_format",
        )
        if k in minari_meta
    }
    meta = {
        "policy": str(minari_meta.get("algorithm_name") or "unknown (imported Minari dataset)"),
        "source": {
            "format": "minari-hdf5",
            "path": str(h5_path.absolute()),
            "sha256": _file_sha256(h5_path),
            "minari": kept,
            "rewards": "recomputed with the task's reward_fn" if recompute_reward else "file",
        },
    }
    meta.update(metadata or {})
    with _naming(h5_path):
        return EpisodicDataset.from_episode_list(
            episodes, task=task, metadata=meta, allow_nonfinite=allow_nonfinite
        )


# --------------------------------------------------------------------------- OGBench


def load_ogbench_npz(
    path: str | os.PathLike,
    task: str | GoalTask,
    *,
    achieved_goal_fn: Callable[[np.ndarray], Any] | None = None,
    metadata: Mapping[str, Any] | None = None,
    allow_nonfinite: bool = False,
) -> EpisodicDataset:
    """Load an OGBench ``.npz`` dataset.

    OGBench files hold ``observations`` ``[M, obs]``, ``actions`` ``[M, act]``
    and ``terminals`` ``[M]`` (optionally ``qpos``, ``qvel``, ``button_states``,
    which are ignored). As in ``ogbench.utils.load_dataset``: rows are states
    stored trajectory by trajectory, ``terminals`` marks the **last state** of
    each trajectory, and the transitions are ``(row i, action i, row i+1)`` for
    the non-terminal rows (the action of a terminal row is unused). A file that
    also holds ``next_observations`` is read as one transition per row instead,
    with ``terminals`` marking each trajectory's last transition.

    Goals: OGBench's goals are observations (or an oracle representation of
    them). ``achieved_goal_fn(observations [K, obs]) -> [K, goal]`` maps
    observations to achieved goals; by default the identity, valid when the
    task's ``goal_dim`` equals its ``obs_dim``. The datasets carry no goals:
    ``desired_goal`` is set to the episode's final achieved goal (hindsight
    relabeling replaces it in training). Rewards / ``is_success`` come from
    the task's functions; trajectory ends are truncations (never terminations).
    NaN / inf are refused unless ``allow_nonfinite=True``; every ``.npy``
    header's declared size is checked against the file before anything is read.
    """
    task = get_task(task)
    path = Path(path)
    _check_npz_sizes(path)
    with np.load(path, allow_pickle=False) as f:
        files = set(f.files)
        missing = [k for k in ("observations", "actions", "terminals") if k not in files]
        if missing:
            raise DatasetError(f"{path} lacks the keys {missing} (has {sorted(files)}).")
        obs = np.asarray(f["observations"], dtype=np.float32)
        actions = np.asarray(f["actions"], dtype=np.float32)
        terminals = np.asarray(f["terminals"]).reshape(-1) > 0.5
        next_obs = (
            np.asarray(f["next_observations"], dtype=np.float32)
            if "next_observations" in files
            else None
        )
    m = obs.shape[0]
    if obs.ndim != 2 or actions.ndim != 2 or actions.shape[0] != m or terminals.shape[0] != m:
        raise DatasetError(
            f"{path}: observations {list(obs.shape)}, actions {list(actions.shape)} and "
            f"terminals {list(terminals.shape)} must be [M, obs], [M, act], [M]."
        )
    if obs.shape[1] != task.obs_dim or actions.shape[1] != task.action_dim:
        raise DatasetTaskMismatchError(
            f"{path} has observations of {obs.shape[1]} and actions of {actions.shape[1]} "
            f"features; task {task.name!r} has obs_dim={task.obs_dim}, "
            f"action_dim={task.action_dim}."
        )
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

    if not terminals[-1]:
        warnings.warn(
            f"{path} does not end with a terminal; its last row is taken as the end of the "
            "final trajectory.",
            stacklevel=2,
        )
        terminals = terminals.copy()
        terminals[-1] = True
    if next_obs is None:
        layout = "states (ogbench.utils.load_dataset convention)"
        rows = np.flatnonzero(~terminals)
        if rows.size == 0:
            raise DatasetError(f"{path} holds no transitions.")
        ag_all = goals(obs)
        o, o2, u = obs[rows], obs[rows + 1], actions[rows]
        ag, ag2 = ag_all[rows], ag_all[rows + 1]
        ends = terminals[rows + 1]
    else:
        layout = "transitions (next_observations given)"
        if next_obs.shape != obs.shape:
            raise DatasetError(
                f"{path}: next_observations {list(next_obs.shape)} != observations "
                f"{list(obs.shape)}."
            )
        o, o2, u = obs, next_obs, actions
        ag, ag2 = goals(o), goals(o2)
        ends = terminals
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
            "ignored_keys": sorted(
                files - {"observations", "actions", "terminals", "next_observations"}
            ),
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
