"""Generate OGBench-style datasets with OGBench's own scripted oracles.

The ``ogbench`` wheel ships the scripted oracles that OGBench's datasets are
collected with (``ogbench.manipspace.oracles.plan`` and ``.markov``) but not
the repository's data-generation scripts. This module drives those oracles,
through their public interface only, on OGBench's raw environment classes
(the ones the gymnasium ids ``cube-single-v0`` / ``scene-v0`` /
``puzzle-3x3-v0`` build, with the same constructor kwargs) in the envs'
built-in ``mode="data_collection"``:

- at reset the env randomises the scene and picks a first sub-task target
  (``set_new_target``); ``info["privileged/target_task"]`` names its kind
  (``"cube"``, ``"button"``, ``"drawer"``, ``"window"``) and the
  ``privileged/target_*`` entries describe it;
- the oracle of that kind is ``reset(ob, info)`` (it plans from the info),
  then queried with ``select_action(ob, info)`` every step; once its ``done``
  flag rises (the plan is finished, or the Markov oracle reached its final arm
  pose or its step budget) the env's ``set_new_target()`` draws the next
  sub-task and the matching oracle is reset on the ``(ob, info)`` it returns;
- this repeats until the episode's length (1000 steps for "play"), whether or
  not the sub-tasks succeed.

Dataset types (see ``docs/data.md``, "Generating OGBench datasets"):

- ``"play"``: the non-Markovian plan oracles (``CubePlanOracle``,
  ``ButtonPlanOracle``, ``DrawerPlanOracle``, ``WindowPlanOracle``) with their
  own temporally correlated plan noise (``noise`` = ``PlanOracle``'s ``noise``,
  default 0.1, smoothed with ``noise_smoothing`` = 0.5 steps), i.e. the play
  behaviour the plan oracles implement;
- ``"noisy"``: the Markov oracles with i.i.d. Gaussian action noise of std
  ``noise`` (default 0.2, our choice), clipped to ``[-1, 1]``;
- ``"random"``: uniform random actions in the same env (a baseline).

The dynamics are OGBench's, unmodified: ``mode="data_collection"`` only
changes how the scene and targets are drawn, and ``terminate_at_goal=False``
only stops the env from flagging sub-task successes as terminations. Scene
episodes whose cube leaves the workspace (a rare simulator instability that
OGBench's own ``task`` mode repairs in place and its data-collection mode
leaves to the caller) are discarded and redrawn with the next attempt seed.

Reproducibility: episode ``e`` (attempt ``k``) is seeded by
``numpy.random.SeedSequence([seed, e, k])``: the env's ``reset(seed=...)``,
the oracles' draws and the action noise all derive from it. The oracles draw
from numpy's *global* legacy generator (``np.random.uniform`` / ``normal``,
only in their ``reset``, where plans and final arm poses are sampled), so
their resets run with that generator swapped for a private one and restored
afterwards: the caller's global numpy state is left untouched and the same
seed gives identical data, whatever the number of workers.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchrl_gofar._atomic import atomic_path
from torchrl_gofar.data.dataset import DatasetError, EpisodicDataset
from torchrl_gofar.data.ogbench_rollout import (
    _GRIPPER_ALWAYS_CLOSED,
    _KINDS,
    _NOISE_SMOOTHING,
    _ORACLES,
    _SEGMENT_DT,
    _env_kwargs,
    _generate_chunk,
    _spec,
)
from torchrl_gofar.envs.ogbench_tasks import achieved_goal_from_observation
from torchrl_gofar.envs.registry import GoalTask, get_task

__all__ = [
    "DATASET_TYPES",
    "PLAY_EPISODE_LENGTH",
    "generate_ogbench_dataset",
    "npz_achieved_goal_fn",
    "play_stats",
]

#: supported ``dataset_type`` values.
DATASET_TYPES = ("play", "noisy", "random")
#: steps (transitions) per generated episode; OGBench's play episodes are 1000 steps.
PLAY_EPISODE_LENGTH = 1000
#: default ``noise`` per dataset type (plan noise scale / Gaussian action std).
_DEFAULT_NOISE = {"play": 0.1, "noisy": 0.2, "random": 0.0}
#: threshold (m) above which a cube counts as moved in :func:`play_stats`
#: (OGBench's success tolerance).
_MOVED_TOL = 0.04


# --------------------------------------------------------------------------- helpers


def _write_npz(path: Path, episodes: list[dict[str, Any]], with_state: bool, overwrite: bool):
    """OGBench layout: every episode's ``L+1`` states, ``terminals`` = 1 on its last one."""
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists; pass overwrite=True to replace it.")
    arrays: dict[str, np.ndarray] = {
        "observations": np.concatenate([ep["obs"] for ep in episodes]),
        # the last state of a trajectory has no action in the data: zeros
        "actions": np.concatenate(
            [np.concatenate([ep["actions"], np.zeros_like(ep["actions"][:1])]) for ep in episodes]
        ),
        "terminals": np.concatenate(
            [np.eye(1, len(ep["obs"]), len(ep["obs"]) - 1, dtype=np.float32)[0] for ep in episodes]
        ),
    }
    if with_state:
        for key in ("qpos", "qvel", "button_states"):
            if key in episodes[0]:
                arrays[key] = np.concatenate([ep[key] for ep in episodes])
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)
    return path


def _checked_arguments(
    task: str | GoalTask,
    num_transitions: int,
    seed: int,
    dataset_type: str,
    noise: float | None,
    episode_length: int,
    path: str | os.PathLike | None,
    npz_path: str | os.PathLike | None,
    overwrite: bool,
) -> tuple[GoalTask, int, int, float]:
    """Validate the arguments: ``(task, num_transitions, episode_length, noise)``."""
    task = get_task(task)
    _spec(task)
    if dataset_type not in DATASET_TYPES:
        raise ValueError(f"dataset_type must be one of {DATASET_TYPES}, got {dataset_type!r}.")
    if isinstance(num_transitions, bool) or int(num_transitions) < 1:
        raise ValueError(f"num_transitions must be a positive integer, got {num_transitions!r}.")
    if isinstance(seed, bool) or int(seed) < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}.")
    if int(episode_length) < 1:
        raise ValueError(f"episode_length must be positive, got {episode_length!r}.")
    num_transitions, episode_length = int(num_transitions), int(episode_length)
    noise = float(_DEFAULT_NOISE[dataset_type] if noise is None else noise)
    if noise < 0 or not math.isfinite(noise):
        raise ValueError(f"noise must be a finite number >= 0, got {noise!r}.")
    for out in (path, npz_path):
        if out is not None and Path(out).exists() and not overwrite:
            raise FileExistsError(f"{out} already exists; pass overwrite=True to replace it.")
    return task, num_transitions, episode_length, noise


def _episode_plan(num_transitions: int, episode_length: int) -> list[tuple[int, int]]:
    """``(episode index, length)`` pairs: full episodes, the last shortened to fit."""
    num_episodes = -(-num_transitions // episode_length)
    lengths = [episode_length] * num_episodes
    lengths[-1] = num_transitions - episode_length * (num_episodes - 1)
    return list(enumerate(lengths))


def _generate_in_pool(
    task_name: str,
    seed: int,
    plan: list[tuple[int, int]],
    dataset_type: str,
    noise: float,
    with_state: bool,
    workers: int,
    advance: Callable[[int], None],
) -> list[dict[str, Any]]:
    """The episodes of ``plan`` from ``workers`` spawned processes, in episode order."""
    num_episodes = len(plan)
    # contiguous chunks, a few per worker, reassembled in episode order
    n_chunks = min(num_episodes, 4 * workers)
    bounds = np.linspace(0, num_episodes, n_chunks + 1).round().astype(int)
    chunks = [plan[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]
    ctx = mp.get_context("spawn")  # fresh interpreters: no forked simulator state
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = [
            pool.submit(_generate_chunk, task_name, seed, c, dataset_type, noise, with_state)
            for c in chunks
        ]
        episodes = []
        for c, fut in zip(chunks, futures, strict=True):
            episodes.extend(fut.result())
            advance(sum(n for _, n in c))
    return episodes


def _generate_episodes(
    task: GoalTask,
    seed: int,
    plan: list[tuple[int, int]],
    dataset_type: str,
    noise: float,
    with_state: bool,
    num_workers: int,
    progress: bool,
) -> tuple[list[dict[str, Any]], int, float]:
    """The episodes of ``plan`` (in order), the number of workers used and the seconds taken."""
    num_transitions = sum(n for _, n in plan)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=num_transitions, unit="tr", desc=f"generate {task.name} {dataset_type}")
    start = time.perf_counter()

    def advance(n: int) -> None:
        if bar is not None:
            bar.update(n)

    try:
        workers = max(1, min(int(num_workers), len(plan)))
        if workers == 1:
            episodes = _generate_chunk(
                task.name, seed, plan, dataset_type, noise, with_state, advance
            )
        else:
            episodes = _generate_in_pool(
                task.name, seed, plan, dataset_type, noise, with_state, workers, advance
            )
    finally:
        if bar is not None:
            bar.close()
    return episodes, workers, time.perf_counter() - start


def _subtask_totals(episodes: list[dict[str, Any]]) -> dict[str, list[int]]:
    """Sub-task kind -> ``[finished, succeeded]`` summed over the episodes."""
    subtasks: dict[str, list[int]] = {}
    for ep in episodes:
        for kind, (finished, ok) in ep["subtasks"].items():
            acc = subtasks.setdefault(kind, [0, 0])
            acc[0] += finished
            acc[1] += ok
    return subtasks


def _generation_metadata(
    task: GoalTask,
    seed: int,
    dataset_type: str,
    noise: float,
    episode_length: int,
    num_episodes: int,
    episodes: list[dict[str, Any]],
    seconds: float,
    workers: int,
    metadata: Mapping[str, Any] | None,
) -> dict[str, Any]:
    """The dataset metadata (how it was generated), JSON-clean, updated with ``metadata``."""
    subtasks = _subtask_totals(episodes)
    spec = _spec(task)
    meta: dict[str, Any] = {
        "policy": (
            f"OGBench {dataset_type} oracles" if dataset_type != "random" else "uniform random"
        ),
        "seeds": {"base": seed, "episode_seed": "numpy SeedSequence([seed, episode, attempt])"},
        "source": {
            "format": "ogbench-oracle-generated",
            "generator": "torchrl_gofar.data.ogbench_generate",
            "env": f"{spec.class_path} (gymnasium id {spec.env_id})",
            "env_kwargs": _env_kwargs(task),
            "dataset_type": dataset_type,
            "oracles": (
                {k: _ORACLES[dataset_type][k][1] for k in _KINDS[task.name]}
                if dataset_type != "random"
                else {}
            ),
            "noise": noise,
            "noise_smoothing": _NOISE_SMOOTHING if dataset_type == "play" else None,
            "segment_dt": _SEGMENT_DT if dataset_type == "play" else None,
            "gripper_always_closed": _GRIPPER_ALWAYS_CLOSED.get(task.name),
            "episode_length": episode_length,
            "num_episodes": num_episodes,
            "discarded_episodes": int(sum(ep["attempts"] - 1 for ep in episodes)),
            "subtasks": {
                k: {"finished": v[0], "succeeded": v[1]} for k, v in sorted(subtasks.items())
            },
            "desired_goal": "the episode's final achieved goal",
        },
        "task_source": task.source,
        "generation_seconds": round(seconds, 1),
        "workers": workers,
    }
    meta.update(metadata or {})
    # JSON-clean (numpy scalars) before it reaches the dataset metadata
    return json.loads(json.dumps(meta, default=lambda o: o.item() if hasattr(o, "item") else o))


def _episode_records(episodes: list[dict[str, Any]]) -> list[dict[str, np.ndarray]]:
    """:meth:`EpisodicDataset.from_episode_list` records; the goal is the final achieved goal."""
    return [
        {
            "obs": ep["obs"],
            "ag": ep["ag"],
            "g": np.repeat(ep["ag"][-1:], len(ep["actions"]), axis=0),
            "actions": ep["actions"],
        }
        for ep in episodes
    ]


# --------------------------------------------------------------------------- public API


def npz_achieved_goal_fn(task: str | GoalTask) -> Callable[[np.ndarray], np.ndarray]:
    """``achieved_goal_fn`` for :func:`~torchrl_gofar.data.load_ogbench_npz` on OGBench ``task``.

    Maps observations ``[K, obs_dim]`` to achieved goals with
    :func:`~torchrl_gofar.envs.ogbench_tasks.achieved_goal_from_observation`.
    """
    task = get_task(task)
    _spec(task)

    def fn(observations: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(np.asarray(observations, np.float32))
        return achieved_goal_from_observation(task, x).numpy()

    return fn


def play_stats(dataset: EpisodicDataset) -> dict[str, float]:
    """How much an OGBench dataset manipulates its objects, per episode.

    From ``achieved_goal``: the cube's largest displacement from its initial
    position (cube, scene), the number of steps at which a button state
    changes (scene, puzzle), the drawer / window travel (scene). Returns the
    fraction of episodes in which the object(s) moved (cube > 0.04 m, or any
    button change, or drawer / window travel > 0.04) and per-kind means.
    """
    name = dataset.task_name
    if name not in _KINDS:
        raise ValueError(f"play_stats needs an OGBench dataset, got task {name!r}.")
    data = dataset.data
    ag = data["achieved_goal"]
    ag2 = data[("next", "achieved_goal")]
    start, length = dataset.episode_start, dataset.episode_length
    ep = data["episode"]
    first = ag[start][ep]  # every row's episode-initial achieved goal
    e = dataset.num_episodes
    out: dict[str, float] = {"episodes": float(e)}
    moved = torch.zeros(e, dtype=torch.bool)

    def per_episode_max(x):
        return torch.zeros(e, dtype=x.dtype).scatter_reduce(0, ep, x, "amax", include_self=True)

    def per_episode_sum(x):
        return torch.zeros(e, dtype=x.dtype).index_add(0, ep, x)

    if name in ("OGBench-cube-single", "OGBench-scene"):
        disp = per_episode_max(torch.linalg.norm(ag2[:, :3] - first[:, :3], dim=-1))
        out["mean_max_cube_displacement_m"] = float(disp.mean())
        out["cube_moved_fraction"] = float((disp > _MOVED_TOL).float().mean())
        moved |= disp > _MOVED_TOL
    if name in ("OGBench-scene", "OGBench-puzzle-3x3"):
        cols = slice(3, 5) if name == "OGBench-scene" else slice(None)
        changes = ((ag2[:, cols] > 0.5) != (ag[:, cols] > 0.5)).any(-1).to(torch.float32)
        presses = per_episode_sum(changes)
        out["mean_button_changes"] = float(presses.mean())
        out["buttons_changed_fraction"] = float((presses > 0).float().mean())
        moved |= presses > 0
    if name == "OGBench-scene":
        travel = per_episode_max((ag2[:, 5:7] - first[:, 5:7]).abs().amax(-1))
        out["drawer_or_window_moved_fraction"] = float((travel > _MOVED_TOL).float().mean())
        moved |= travel > _MOVED_TOL
    out["moved_fraction"] = float(moved.float().mean())
    out["mean_episode_length"] = float(length.float().mean())
    return out


def generate_ogbench_dataset(
    task: str | GoalTask,
    *,
    num_transitions: int,
    seed: int = 0,
    dataset_type: str = "play",
    noise: float | None = None,
    episode_length: int = PLAY_EPISODE_LENGTH,
    path: str | os.PathLike | None = None,
    npz_path: str | os.PathLike | None = None,
    npz_state: bool = True,
    num_workers: int = 1,
    overwrite: bool = False,
    progress: bool = True,
    metadata: Mapping[str, Any] | None = None,
) -> EpisodicDataset:
    """Generate an OGBench dataset for ``task`` with OGBench's scripted oracles.

    Args:
        task: ``"OGBench-cube-single"``, ``"OGBench-scene"`` or
            ``"OGBench-puzzle-3x3"``.
        num_transitions: exact number of transitions; episodes have
            ``episode_length`` steps except the last, which is shortened to
            fit.
        seed: base seed (episode ``e``, attempt ``k`` uses
            ``SeedSequence([seed, e, k])``); the same arguments give the same
            tensors (and checksum).
        dataset_type: ``"play"`` (plan oracles with their temporally
            correlated plan noise), ``"noisy"`` (Markov oracles + Gaussian
            action noise) or ``"random"`` (uniform random actions).
        noise: plan-noise scale (play, default 0.1, OGBench's ``PlanOracle``
            default) or action-noise std (noisy, default 0.2); ignored for
            random.
        episode_length: steps per episode (default 1000, OGBench's play
            episodes).
        path: save the :class:`EpisodicDataset` there (atomically).
        npz_path: also write an OGBench-format ``.npz`` there (atomically):
            ``observations`` (``L+1`` rows per episode), ``actions`` (zeros on
            each episode's last row), ``terminals`` (1.0 on each episode's
            last row) and, if ``npz_state``, ``qpos`` / ``qvel`` (float32) and
            ``button_states`` (scene, puzzle). Read it back with
            ``load_ogbench_npz(npz_path, task, achieved_goal_fn=npz_achieved_goal_fn(task))``.
        npz_state: include ``qpos`` / ``qvel`` / ``button_states`` in the ``.npz``.
        num_workers: processes (``<= 1``: in this process). The data do not
            depend on it.
        overwrite: replace existing outputs.
        progress: show a progress bar with transitions/s.
        metadata: extra user metadata.

    Returns:
        the dataset: ``achieved_goal`` read from the simulator state as
        :mod:`torchrl_gofar.envs.ogbench_tasks` does, ``desired_goal`` = the
        episode's final achieved goal (as :func:`load_ogbench_npz`), rewards
        and ``is_success`` from the task's ``reward_fn`` / ``success_fn``,
        episode ends truncated.
    """
    task, num_transitions, episode_length, noise = _checked_arguments(
        task, num_transitions, seed, dataset_type, noise, episode_length, path, npz_path, overwrite
    )
    plan = _episode_plan(num_transitions, episode_length)
    with_state = npz_path is not None and npz_state
    episodes, workers, seconds = _generate_episodes(
        task, seed, plan, dataset_type, noise, with_state, num_workers, progress
    )
    meta = _generation_metadata(
        task,
        seed,
        dataset_type,
        noise,
        episode_length,
        len(plan),
        episodes,
        seconds,
        workers,
        metadata,
    )
    if not episodes:  # pragma: no cover - num_transitions >= 1
        raise DatasetError("no episodes generated.")
    records = _episode_records(episodes)
    dataset = EpisodicDataset.from_episode_list(records, task=task, metadata=meta)
    if npz_path is not None:
        _write_npz(Path(npz_path), episodes, with_state, overwrite)
    if path is not None:
        dataset.save(path, overwrite=overwrite)
    return dataset
