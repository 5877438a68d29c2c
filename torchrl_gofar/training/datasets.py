"""The recipe's dataset: a given directory, or one collected once and cached.

A run either names an :class:`~torchrl_gofar.data.EpisodicDataset` directory
(``dataset.path``) or lets the recipe collect the paper's composition for the
task (G.3: random actions for FetchReach / D'ClawTurn, 10% expert + 90%
random episodes elsewhere) at ``dataset.transitions`` transitions. Collected
datasets are cached under ``$TORCHRL_GOFAR_CACHE`` (default
``~/.cache/torchrl_gofar/datasets``) by task, composition, size and seed, so
the next run (any algorithm, any training seed) loads the same bytes.

The cached dataset is exactly what ``recipes/collect.py`` writes for the same
arguments (both call :func:`collect_composition`).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping
from pathlib import Path

from torchrl_gofar.data import EXPERT_TASKS, EpisodicDataset, collect
from torchrl_gofar.envs.registry import get_task
from torchrl_gofar.training.config import DATASET_COMPOSITIONS
from torchrl_gofar.training.schema import restorable_dataset

__all__ = ["cache_dir", "collect_composition", "dataset_cache_path", "prepare_dataset"]


def cache_dir(root: str | os.PathLike | None = None) -> Path:
    """The dataset cache: ``root``, else ``$TORCHRL_GOFAR_CACHE``, else ``~/.cache/torchrl_gofar/datasets``."""
    if root is not None:
        return Path(root).expanduser()
    env = os.environ.get("TORCHRL_GOFAR_CACHE")
    if env:
        return Path(env).expanduser()
    return Path("~/.cache/torchrl_gofar/datasets").expanduser()


def dataset_cache_path(task: str, composition: str, transitions: int, seed: int, root=None) -> Path:
    return cache_dir(root) / f"{task}-{composition}-{transitions}-seed{seed}"


def _spec_note(name: str, policies: Mapping[str, object]) -> str:
    # a part collected with another named policy (e.g. "expert:noise=0.2") says which
    spec = policies.get(name, name)
    return f"; {spec}" if isinstance(spec, str) and spec != name else ""


def collect_composition(
    task: str,
    mixture: Mapping[str, float],
    *,
    num_episodes: int,
    path: str | os.PathLike,
    seed: int = 0,
    num_workers: int | None = None,
    shard_episodes: int = 50,
    overwrite: bool = False,
    progress: bool = True,
    policies: Mapping[str, object] | None = None,
    backend: str = "local",
) -> EpisodicDataset:
    """Collect ``num_episodes`` episodes made of ``mixture`` (``{"expert": 0.1, "random": 0.9}``).

    Each part is collected with its own seed (``seed * 10 + i`` for the i-th
    part when there are several) in a resumable work directory next to
    ``path``; the parts are mixed by whole episodes (sources unlabelled) and
    saved atomically at ``path``. ``policies`` maps a part name to a policy
    other than its name (e.g. a trained expert checkpoint for ``"expert"``).
    ``backend`` is :func:`~torchrl_gofar.data.collect`'s (``"local"`` or ``"ray"``).
    """
    task_obj = get_task(task)
    path = Path(path)
    policies = dict(policies or {})
    total = sum(mixture.values())
    if abs(total - 1.0) > 1e-6 or any(f < 0 for f in mixture.values()):
        raise ValueError(f"mixture fractions must be >= 0 and sum to 1, got {dict(mixture)}.")
    if "expert" in mixture and "expert" not in policies and task_obj.name not in EXPERT_TASKS:
        raise ValueError(
            f"{task_obj.name} has no scripted expert (tasks with one: {list(EXPERT_TASKS)}); "
            "collect its expert part with a trained policy (recipes/train_her_expert.py, "
            "recipes/collect.py --policy CKPT) and pass dataset.path."
        )
    common = dict(
        num_workers=num_workers, shard_episodes=shard_episodes, progress=progress, backend=backend
    )
    if len(mixture) == 1:
        (name,) = mixture
        return collect(
            task_obj.name,
            policies.get(name, name),
            num_episodes=num_episodes,
            path=path,
            seed=seed,
            overwrite=overwrite,
            **common,
        )
    parts, part_dirs = [], []
    for i, (name, frac) in enumerate(mixture.items()):
        part_dir = path.parent / f".{path.name}.{name}"
        part_dirs.append(part_dir)
        part = collect(
            task_obj.name,
            policies.get(name, name),
            num_episodes=round(num_episodes * frac),
            work_dir=part_dir,
            seed=seed * 10 + i,
            description=f"{name} ({frac:.0%} of the mixture)" + _spec_note(name, policies),
            **common,
        )
        parts.append((part, frac))
    ds = EpisodicDataset.mix(parts, num_episodes=num_episodes, seed=seed)
    ds.save(path, overwrite=overwrite)
    # only now: an interruption during a later part (or the mixing) resumes every
    # finished part from its shards instead of collecting it again
    for part_dir in part_dirs:
        shutil.rmtree(part_dir, ignore_errors=True)
    return EpisodicDataset.load(path, task=task_obj.name)


def prepare_dataset(cfg: Mapping, *, log=print) -> EpisodicDataset:
    """The dataset of a resolved recipe config (see :func:`~torchrl_gofar.training.resolve_config`).

    Raises:
        FileNotFoundError: ``dataset.path`` does not exist.
        DatasetTaskMismatchError: the dataset was collected for another task.
    """
    task = cfg["task"]["name"]
    d = cfg["dataset"]
    if d["path"] is not None:
        path = Path(d["path"]).expanduser()
        if not path.exists() and not restorable_dataset(path):  # else the load restores it
            raise FileNotFoundError(
                f"dataset.path {str(path)!r} does not exist (collect one with recipes/collect.py, "
                "or leave dataset.path unset to let the recipe collect and cache one)."
            )
        return EpisodicDataset.load(path, task=task, verify=d["verify"])
    path = dataset_cache_path(task, d["composition"], d["transitions"], d["seed"], d["cache_dir"])
    if not path.exists():
        episodes = -(-d["transitions"] // get_task(task).max_steps)
        log(
            f"collecting the {d['composition']} {task} dataset ({episodes} episodes, "
            f"{d['transitions']} transitions) into the cache: {path}"
        )
        path.parent.mkdir(parents=True, exist_ok=True)
        collect_composition(
            task,
            DATASET_COMPOSITIONS[d["composition"]],
            num_episodes=episodes,
            path=path,
            seed=d["seed"],
            num_workers=d["workers"],
            progress=cfg["progress"],
        )
    return EpisodicDataset.load(path, task=task, verify=d["verify"])
