"""Importer of Minari HDF5 datasets: :func:`load_minari`.

The file (``data/main_data.hdf5``) is first checked with ``h5py``, reading no
data (external links, external or virtual storage, over-deep nesting and
declared sizes beyond :data:`MINARI_DECOMPRESSION_RATIO` x the file's size are
refused), then read with the ``minari`` package when it is installed (extra
``minari``) or with the ``h5py`` fallback (:data:`MINARI_READERS`); both are
imported lazily.

Its public names are importable from :mod:`torchrl_gofar.data`.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_gofar.data._import_common import _file_sha256, _naming
from torchrl_gofar.data.dataset import DatasetError, EpisodicDataset
from torchrl_gofar.envs.registry import GoalTask, get_task

__all__ = ["MINARI_DECOMPRESSION_RATIO", "MINARI_READERS", "load_minari"]


def _import_h5py():
    try:
        import h5py
    except ImportError:  # pragma: no cover - depends on the environment
        raise ImportError(
            "load_minari needs h5py to read Minari's HDF5 files: pip install h5py "
            "(or pip install 'torchrl-gofar[minari]')"
        ) from None
    return h5py


#: the readers :func:`load_minari` can use ("auto": the minari package when installed)
MINARI_READERS = ("auto", "minari", "h5py")


def _minari_package(reader: str):
    """The ``minari`` module the reader uses, or ``None`` for the h5py fallback."""
    if reader not in MINARI_READERS:
        raise ValueError(f"reader must be one of {MINARI_READERS}, got {reader!r}.")
    if reader == "h5py":
        return None
    try:
        import minari
    except ImportError:
        if reader == "minari":
            raise ImportError(
                "load_minari(reader='minari') needs the minari package: "
                "pip install 'torchrl-gofar[minari]'"
            ) from None
        return None
    return minari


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


def _read_minari_metadata(meta_path: Path | None) -> dict:
    if meta_path is None:
        return {}
    try:
        meta = json.loads(meta_path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetError(f"{meta_path} is not valid JSON: {err}") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{meta_path} must hold a JSON object, not a {type(meta).__name__}.")
    fmt = meta.get("data_format", "hdf5")
    if fmt != "hdf5":
        raise DatasetError(
            f"{meta_path}: Minari data_format {fmt!r} is not supported (only 'hdf5')."
        )
    return meta


#: the largest total size a Minari HDF5 file may decompress to, as a multiple of its size
MINARI_DECOMPRESSION_RATIO = 100

#: how deep groups may nest inside one episode (Minari writes 2-3 levels; a cycle of
#: hard links nests forever)
_MINARI_MAX_DEPTH = 8


def _check_h5_dataset(ds, where: str, budget: list[float]) -> None:
    if ds.external:
        raise DatasetError(f"{where} keeps its data in external files {ds.external!r}; refused.")
    if ds.is_virtual:
        raise DatasetError(f"{where} is a virtual dataset (data from other files); refused.")
    shape = ds.shape or ()  # None for an empty (null) dataspace
    nbytes = int(np.prod(shape, dtype=np.float64) * ds.dtype.itemsize)
    if nbytes > budget[0]:
        raise DatasetError(
            f"{where} declares {nbytes} bytes ({shape} x {ds.dtype}), more than the file "
            "can hold; refused (a corrupt or crafted file)."
        )
    budget[0] -= nbytes


def _check_link(h5py, group, key: str, member: str) -> None:
    """Refuse ``group[key]`` if it is, or leads through, an external link (soft links followed)."""
    link = group.get(key, getlink=True)
    if isinstance(link, h5py.ExternalLink):
        raise DatasetError(
            f"{member} is an external link to {link.filename!r}: it links to another file; refused."
        )
    if isinstance(link, h5py.SoftLink):
        _check_soft_link(h5py, group, link.path, member, hops=1)


def _check_soft_link(h5py, group, target: str, member: str, hops: int) -> None:
    """Walk a soft link's ``target`` (from ``group``, where the link is) one name at a time.

    h5py resolves a soft link by its path, following any external link on the
    way into another file: every step of the path is checked here first, soft
    links on it followed in turn (at most ``_MINARI_MAX_DEPTH`` of them).
    """
    if hops > _MINARI_MAX_DEPTH:
        raise DatasetError(f"{member} is a chain of more than {_MINARI_MAX_DEPTH} soft links.")
    current = group.file["/"] if target.startswith("/") else group
    parts = [p for p in target.split("/") if p not in ("", ".")]
    for i, part in enumerate(parts):
        if not isinstance(current, h5py.Group) or part not in current:
            raise DatasetError(f"{member} is a soft link to {target!r}, which does not exist.")
        link = current.get(part, getlink=True)
        if isinstance(link, h5py.ExternalLink):
            raise DatasetError(
                f"{member} is a soft link to {target!r}, which leads through an external link "
                f"to {link.filename!r}: another file; refused."
            )
        if isinstance(link, h5py.SoftLink):
            _check_soft_link(h5py, current, link.path, member, hops + 1)
        if i < len(parts) - 1:
            current = current.get(part)


def _check_h5_tree(h5py, group, where: str, budget: list[float], depth: int = 0) -> None:
    """Refuse, anywhere under ``group``, what an untrusted file could abuse; reads no data.

    Refused: external links (another file's data), also behind soft links,
    dangling links, external raw storage (the bytes of any file on disk
    presented as a dataset), virtual datasets, groups nested deeper than
    ``_MINARI_MAX_DEPTH`` (a cycle of hard links), and declared sizes beyond
    ``budget`` (bytes left, shared by every dataset of the file) -- all before
    anything is allocated. Every dataset is checked, whichever reader reads it
    later (minari also reads ``infos``).
    """
    if depth > _MINARI_MAX_DEPTH:
        raise DatasetError(f"{where} nests groups deeper than {_MINARI_MAX_DEPTH}; refused.")
    for key in group:
        member = f"{where}/{key}"
        _check_link(h5py, group, key, member)
        obj = group.get(key)
        if obj is None:
            raise DatasetError(f"{member} is a dangling link; refused.")
        if isinstance(obj, h5py.Group):
            _check_h5_tree(h5py, obj, member, budget, depth + 1)
        elif isinstance(obj, h5py.Dataset):
            _check_h5_dataset(obj, member, budget)


def _check_minari_layout(h5py, group, where: str) -> None:
    """The goal-conditioned layout: a Dict ``observations`` group and Box arrays."""
    obs = group.get("observations")
    if not isinstance(obs, h5py.Group) or not all(
        k in obs for k in ("observation", "achieved_goal", "desired_goal")
    ):
        found = list(obs.keys()) if isinstance(obs, h5py.Group) else type(obs).__name__
        raise DatasetError(
            f"{where}/observations must be a group with observation, achieved_goal and "
            f"desired_goal (a goal-conditioned Dict space); found {found}."
        )
    for key in ("actions", "rewards", "terminations", "truncations"):
        if key not in group:
            raise DatasetError(f"{where} lacks {key!r}.")
    if not isinstance(group["actions"], h5py.Dataset):
        raise DatasetError(f"{where}/actions must be one array (a Box space).")


@contextlib.contextmanager
def _h5_errors(h5_path: Path):
    """h5py's errors on a damaged file (``OSError``, ``RuntimeError``, ``KeyError``...) as one
    line naming the file."""
    try:
        yield
    except DatasetError:
        raise
    except (OSError, RuntimeError, KeyError, ValueError, TypeError) as err:
        text = err.args[0] if isinstance(err, KeyError) and err.args else err
        raise DatasetError(
            f"{h5_path} is not a readable HDF5 file (truncated or corrupted?): "
            f"{type(err).__name__}: {text}"
        ) from None


def _scan_minari_file(h5py, h5_path: Path, meta_path: Path | None, minari_meta: dict) -> list[str]:
    """Check the whole file before any reader touches its data; the episode groups, in order."""
    with _h5_errors(h5_path):
        return _scan_minari_groups(h5py, h5_path, meta_path, minari_meta)


def _scan_minari_groups(
    h5py, h5_path: Path, meta_path: Path | None, minari_meta: dict
) -> list[str]:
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
            where = f"{h5_path}:{name}"
            if isinstance(f.get(name, getlink=True), h5py.ExternalLink):
                raise DatasetError(f"{where} links to another file; refused.")
            _check_link(h5py, f, name, where)
            group = f.get(name)
            if not isinstance(group, h5py.Group):
                raise DatasetError(f"{where} must be a group, got {type(group).__name__}.")
            _check_h5_tree(h5py, group, where, budget)
            _check_minari_layout(h5py, group, where)
    return names


def _minari_episode(where: str, o, ag, dg, u, rewards, terminations, keep_reward: bool) -> dict:
    """One episode for :meth:`EpisodicDataset.from_episode_list`, its lengths checked."""
    rewards = np.asarray(rewards).reshape(-1)
    term = np.asarray(terminations).reshape(-1).astype(bool)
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
                f"{where}: {key} has {len(arr)} entries, expected {want} for {length} actions."
            )
    if length and bool(term[:-1].any()):
        raise DatasetError(
            f"{where} is terminated at step {int(np.argmax(term))}, before its last step "
            f"{length - 1}."
        )
    episode = {"obs": o, "ag": ag, "g": dg[:-1], "actions": u, "terminated": term}
    if keep_reward:
        episode["reward"] = rewards
    return episode


def _read_minari_h5py(h5py, h5_path: Path, names: list[str], keep_reward: bool) -> list[dict]:
    """The fallback reader (no minari package): the checked arrays, read with h5py."""
    episodes = []
    with _h5_errors(h5_path), h5py.File(h5_path, "r") as f:
        for name in names:
            group = f[name]
            obs = group["observations"]
            arrays = [obs[k][()] for k in ("observation", "achieved_goal", "desired_goal")]
            arrays += [group[k][()] for k in ("actions", "rewards", "terminations")]
            episodes.append(_minari_episode(f"{h5_path}:{name}", *arrays, keep_reward))
    return episodes


def _check_minari_spaces(minari_dataset, where: str) -> None:
    import gymnasium as gym

    obs_space, act_space = minari_dataset.observation_space, minari_dataset.action_space
    keys = ("observation", "achieved_goal", "desired_goal")
    if not isinstance(obs_space, gym.spaces.Dict) or not all(
        isinstance(obs_space.spaces.get(k), gym.spaces.Box) for k in keys
    ):
        raise DatasetError(
            f"{where}: the observation space must be a goal-conditioned Dict space with Box "
            f"observation, achieved_goal and desired_goal; found {obs_space}."
        )
    if not isinstance(act_space, gym.spaces.Box):
        raise DatasetError(f"{where}: the action space must be a Box, found {act_space}.")


def _read_minari_package(
    minari, h5_path: Path, meta_path: Path | None, minari_meta: dict, names: list[str], keep: bool
) -> list[dict]:
    """Read the (already checked) episodes with ``minari.MinariDataset``."""
    data_dir = h5_path.parent
    if h5_path.name != "main_data.hdf5" or meta_path != data_dir / "metadata.json":
        raise DatasetError(
            f"{h5_path}: the minari package reads a dataset's data directory, main_data.hdf5 "
            "with its metadata.json beside it (pass reader='h5py' for a bare HDF5 file)."
        )
    for key in ("observation_space", "action_space"):
        if key not in minari_meta:
            # minari would build the environment from env_spec (gym.make: imports and runs
            # code the file names) to find the space: never for an imported file
            raise DatasetError(f"{meta_path} lacks {key!r}; refused (minari would make the env).")
    episodes = []
    try:
        dataset = minari.MinariDataset(data_dir)
        _check_minari_spaces(dataset, str(data_dir))
        ids = [int(name.split("_")[1]) for name in names]
        for name, ep in zip(names, dataset.iterate_episodes(ids), strict=True):
            obs = ep.observations
            o, ag, dg = (obs[k] for k in ("observation", "achieved_goal", "desired_goal"))
            episodes.append(
                _minari_episode(
                    f"{h5_path}:{name}", o, ag, dg, ep.actions, ep.rewards, ep.terminations, keep
                )
            )
    except DatasetError:
        raise
    except (ValueError, KeyError, TypeError, AssertionError, NotImplementedError, OSError) as err:
        raise DatasetError(
            f"{data_dir}: minari {minari.__version__} cannot read it: {type(err).__name__}: {err}"
        ) from None
    return episodes


_MINARI_KEPT_METADATA = (
    "dataset_id",
    "total_episodes",
    "total_steps",
    "algorithm_name",
    "author",
    "code_permalink",
    "minari_version",
    "data_format",
)


def load_minari(
    path: str | os.PathLike,
    task: str | GoalTask,
    *,
    recompute_reward: bool = True,
    metadata: Mapping[str, Any] | None = None,
    allow_nonfinite: bool = False,
    reader: str = "auto",
) -> EpisodicDataset:
    """Load a Minari dataset (HDF5 storage) from a local directory.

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
        reader: ``"auto"`` (default): the ``minari`` package
            (``pip install 'torchrl-gofar[minari]'``) when it is installed,
            else the h5py fallback; ``"minari"`` or ``"h5py"`` to choose.

    The ``minari`` reader opens the data directory with
    ``minari.MinariDataset`` (its ``metadata.json`` must give the observation
    and action spaces: a file that would make minari build an environment is
    refused) and reads the episodes with it. The h5py fallback, used only when
    minari is absent (or asked for; it also reads a bare HDF5 file without its
    ``metadata.json``), reads the same arrays by hand. Either way the file is
    first checked with h5py, reading no data: external links, external or
    virtual storage, and arrays declaring more bytes than the file can hold
    are refused, everywhere in each episode (``infos`` included). Episodes
    are read in the order of their numeric ids; an episode may only be
    terminated at its last step (its end is truncated otherwise).
    """
    task = get_task(task)
    minari = _minari_package(reader)
    h5py = _import_h5py()
    h5_path, meta_path = _minari_files(Path(path))
    minari_meta = _read_minari_metadata(meta_path)
    names = _scan_minari_file(h5py, h5_path, meta_path, minari_meta)
    keep = not recompute_reward
    if minari is not None:
        episodes = _read_minari_package(minari, h5_path, meta_path, minari_meta, names, keep)
    else:
        episodes = _read_minari_h5py(h5py, h5_path, names, keep)
    meta = {
        "policy": str(minari_meta.get("algorithm_name") or "unknown (imported Minari dataset)"),
        "source": {
            "format": "minari-hdf5",
            "path": str(h5_path.absolute()),
            "sha256": _file_sha256(h5_path),
            "minari": {k: minari_meta[k] for k in _MINARI_KEPT_METADATA if k in minari_meta},
            "reader": f"minari {minari.__version__}" if minari is not None else "h5py",
            "rewards": "recomputed with the task's reward_fn" if recompute_reward else "file",
        },
    }
    meta.update(metadata or {})
    with _naming(h5_path):
        return EpisodicDataset.from_episode_list(
            episodes, task=task, metadata=meta, allow_nonfinite=allow_nonfinite
        )
