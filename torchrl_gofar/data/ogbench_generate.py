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
#: ``PlanOracle`` defaults (ogbench 1.2.2) used for "play".
_SEGMENT_DT = 0.4
_NOISE_SMOOTHING = 0.5
#: a cube is "out of the workspace" beyond OGBench's workspace bounds +- this (m),
#: the margin of OGBench's own instability check in ``SceneEnv.post_step``.
_HEALTH_MARGIN = 0.2
_MAX_ATTEMPTS = 20
#: progress-bar update period (steps).
_BAR_EVERY = 100
#: threshold (m) above which a cube counts as moved in :func:`play_stats`
#: (OGBench's success tolerance).
_MOVED_TOL = 0.04

_ORACLES = {
    # dataset type -> sub-task kind -> (module, class)
    "play": {
        "cube": ("ogbench.manipspace.oracles.plan.cube_plan", "CubePlanOracle"),
        "button": ("ogbench.manipspace.oracles.plan.button_plan", "ButtonPlanOracle"),
        "drawer": ("ogbench.manipspace.oracles.plan.drawer_plan", "DrawerPlanOracle"),
        "window": ("ogbench.manipspace.oracles.plan.window_plan", "WindowPlanOracle"),
    },
    "noisy": {
        "cube": ("ogbench.manipspace.oracles.markov.cube_markov", "CubeMarkovOracle"),
        "button": ("ogbench.manipspace.oracles.markov.button_markov", "ButtonMarkovOracle"),
        "drawer": ("ogbench.manipspace.oracles.markov.drawer_markov", "DrawerMarkovOracle"),
        "window": ("ogbench.manipspace.oracles.markov.window_markov", "WindowMarkovOracle"),
    },
}
#: sub-task kinds each env draws (``set_new_target``).
_KINDS = {
    "OGBench-cube-single": ("cube",),
    "OGBench-scene": ("cube", "button", "drawer", "window"),
    "OGBench-puzzle-3x3": ("button",),
}
#: The puzzle keeps the gripper closed while pressing (OGBench's puzzle env
#: closes it during its own goal-settling steps); the scene opens it between
#: presses (the oracles' default).
_GRIPPER_ALWAYS_CLOSED = {"OGBench-puzzle-3x3": True, "OGBench-scene": False}


# --------------------------------------------------------------------------- helpers


def _spec(task: GoalTask):
    from torchrl_gofar.envs.ogbench_tasks import _SPECS

    try:
        return _SPECS[task.name]
    except KeyError:
        raise ValueError(f"{task.name!r} is not an OGBench task ({', '.join(_SPECS)}).") from None


class _GlobalNumpyRandom:
    """Run code that draws from ``np.random.*`` with a private, seeded state.

    OGBench's oracles call ``np.random.uniform`` / ``np.random.normal``; this
    context swaps numpy's global legacy generator state for the private one on
    entry and back on exit, so the draws are seeded and the caller's global
    state is unchanged.
    """

    def __init__(self, seed: int) -> None:
        self._state = np.random.RandomState(seed).get_state()  # noqa: NPY002
        self._saved = None

    def __enter__(self):
        self._saved = np.random.get_state()  # noqa: NPY002
        np.random.set_state(self._state)  # noqa: NPY002
        return self

    def __exit__(self, *exc) -> None:
        self._state = np.random.get_state()  # noqa: NPY002
        np.random.set_state(self._saved)  # noqa: NPY002


def _env_kwargs(task: GoalTask) -> dict[str, Any]:
    """OGBench's registered constructor kwargs, in ``mode="data_collection"``."""
    import gymnasium
    import ogbench  # noqa: F401  (registers the gymnasium ids)

    kwargs = dict(gymnasium.spec(_spec(task).env_id).kwargs)
    kwargs.update(mode="data_collection", terminate_at_goal=False)
    return kwargs


def _make_data_collection_env(task: GoalTask):
    """OGBench's raw env class for ``task`` in ``mode="data_collection"``.

    The class and its kwargs come from OGBench's gymnasium registration; no
    TimeLimit or other wrapper is applied (episode lengths are ours).
    """
    from torchrl_gofar.envs.ogbench_tasks import _import_class

    return _import_class(_spec(task).class_path)(**_env_kwargs(task))


def _make_oracles(task: GoalTask, env, dataset_type: str, noise: float) -> dict[str, Any]:
    import importlib

    oracles = {}
    for kind in _KINDS[task.name]:
        module, name = _ORACLES[dataset_type][kind]
        cls = getattr(importlib.import_module(module), name)
        kwargs: dict[str, Any] = {"env": env}
        if dataset_type == "play":
            kwargs.update(segment_dt=_SEGMENT_DT, noise=noise, noise_smoothing=_NOISE_SMOOTHING)
        if kind == "button":
            kwargs["gripper_always_closed"] = _GRIPPER_ALWAYS_CLOSED[task.name]
        oracles[kind] = cls(**kwargs)
    return oracles


def _healthy(ob: np.ndarray, info: Mapping[str, Any], bounds: np.ndarray) -> bool:
    if not np.isfinite(ob).all():
        return False
    pos = info.get("privileged/block_0_pos")
    if pos is None:
        return True
    return bool(
        np.all(pos > bounds[0] - _HEALTH_MARGIN) and np.all(pos < bounds[1] + _HEALTH_MARGIN)
    )


def _episode_seeds(seed: int, episode: int, attempt: int) -> tuple[int, int, int]:
    env_seed, oracle_seed, noise_seed = np.random.SeedSequence(
        [seed, episode, attempt]
    ).generate_state(3)
    return int(env_seed), int(oracle_seed), int(noise_seed)


def _run_episode(
    task: GoalTask,
    env,
    oracles: dict[str, Any],
    achieved: Callable[[dict], np.ndarray],
    length: int,
    seeds: tuple[int, int, int],
    dataset_type: str,
    noise: float,
    with_state: bool,
    bar: Callable[[int], None] | None = None,
) -> dict[str, Any] | None:
    """One episode of ``length`` steps; ``None`` if the simulation went unhealthy.

    ``bar(n)`` is told of progress every ``_BAR_EVERY`` steps (and of the
    steps rolled back when an episode is discarded).
    """
    env_seed, oracle_seed, noise_seed = seeds
    rng = _GlobalNumpyRandom(oracle_seed)
    action_rng = np.random.default_rng(noise_seed)
    bounds = env.unwrapped._workspace_bounds
    ob, info = env.reset(seed=env_seed)
    obs = np.empty((length + 1, task.obs_dim), np.float32)
    ags = np.empty((length + 1, task.goal_dim), np.float64)
    acts = np.empty((length, task.action_dim), np.float32)
    states: dict[str, list] = {"qpos": [], "qvel": [], "button_states": []}

    def record(t, ob, info):
        obs[t] = ob
        ags[t] = achieved(info)
        if with_state:
            states["qpos"].append(np.asarray(info["qpos"], np.float32))
            states["qvel"].append(np.asarray(info["qvel"], np.float32))
            if "button_states" in info:
                states["button_states"].append(np.asarray(info["button_states"], np.int64))

    record(0, ob, info)
    subtasks: dict[str, list[int]] = {}  # kind -> [finished, succeeded]
    kind = str(info.get("privileged/target_task", ""))
    oracle = None
    if dataset_type != "random":
        oracle = oracles[kind]
        with rng:
            oracle.reset(ob, info)
    for t in range(length):
        if oracle is None:
            action = action_rng.uniform(-1.0, 1.0, task.action_dim)
        else:
            # The shipped oracles draw only in ``reset`` (where their plan and
            # final arm pose are sampled), so ``select_action`` runs unswapped
            # (the swap costs ~0.1 ms); the tests check that the caller's
            # global numpy state is untouched by a whole generation.
            action = np.asarray(oracle.select_action(ob, info), np.float64)
            if dataset_type == "noisy" and noise > 0:
                action = action + action_rng.normal(0.0, noise, action.shape)
        # The stored action is exactly the one executed.
        action = np.clip(action, -1.0, 1.0).astype(np.float32)
        acts[t] = action
        ob, _, _, _, info = env.step(action)
        if not _healthy(ob, info, bounds):
            if bar is not None:
                bar(-(t - t % _BAR_EVERY))
            return None
        record(t + 1, ob, info)
        if bar is not None and (t + 1) % _BAR_EVERY == 0:
            bar(_BAR_EVERY)
        if oracle is not None and oracle.done:
            stats = subtasks.setdefault(kind, [0, 0])
            stats[0] += 1
            stats[1] += int(bool(info["success"]))
            if t + 1 < length:
                ob, info = env.unwrapped.set_new_target()
                kind = str(info["privileged/target_task"])
                oracle = oracles[kind]
                with rng:
                    oracle.reset(ob, info)
    if bar is not None and length % _BAR_EVERY:
        bar(length % _BAR_EVERY)
    episode = {"obs": obs, "ag": ags.astype(np.float32), "actions": acts, "subtasks": subtasks}
    if with_state:
        for key, rows in states.items():
            if rows:
                episode[key] = np.stack(rows)
    return episode


def _generate_chunk(
    task_name: str,
    seed: int,
    episodes: list[tuple[int, int]],
    dataset_type: str,
    noise: float,
    with_state: bool,
    bar=None,
) -> list[dict[str, Any]]:
    """Generate ``episodes`` (a list of ``(episode index, length)``) in this process."""
    import ogbench  # noqa: F401  (registers the OGBench tasks' gymnasium ids)

    import torchrl_gofar.envs  # noqa: F401  (registers the tasks)

    torch.set_num_threads(1)
    task = get_task(task_name)
    env = _make_data_collection_env(task)
    oracles = _make_oracles(task, env, dataset_type, noise) if dataset_type != "random" else {}
    achieved = _spec(task).achieved
    out = []
    for index, length in episodes:
        for attempt in range(_MAX_ATTEMPTS):
            ep = _run_episode(
                task,
                env,
                oracles,
                achieved,
                length,
                _episode_seeds(seed, index, attempt),
                dataset_type,
                noise,
                with_state,
                bar,
            )
            if ep is not None:
                ep["attempts"] = attempt + 1
                out.append(ep)
                break
        else:
            raise RuntimeError(
                f"{task_name} episode {index}: the simulation went unhealthy in "
                f"{_MAX_ATTEMPTS} attempts."
            )
    return out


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


# --------------------------------------------------------------------------- public API


def npz_achieved_goal_fn(task: str | GoalTask) -> Callable[[np.ndarray], np.ndarray]:
    """``achieved_goal_fn`` for :func:`~torchrl_gofar.data.load_ogbench_npz` on OGBench ``task``.

    Maps observations ``[K, obs_dim]`` to achieved goals with
    :func:`~torchrl_gofar.envs.ogbench_tasks.achieved_goal_from_observation`.
    """
    from torchrl_gofar.envs.ogbench_tasks import achieved_goal_from_observation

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
    num_episodes = -(-num_transitions // episode_length)
    lengths = [episode_length] * num_episodes
    lengths[-1] = num_transitions - episode_length * (num_episodes - 1)
    plan = list(enumerate(lengths))
    with_state = npz_path is not None and npz_state

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=num_transitions, unit="tr", desc=f"generate {task.name} {dataset_type}")
    start = time.perf_counter()

    def advance(n: int) -> None:
        if bar is not None:
            bar.update(n)

    try:
        workers = max(1, min(int(num_workers), num_episodes))
        if workers == 1:
            episodes = _generate_chunk(
                task.name, seed, plan, dataset_type, noise, with_state, advance
            )
        else:
            # contiguous chunks, a few per worker, reassembled in episode order
            n_chunks = min(num_episodes, 4 * workers)
            bounds = np.linspace(0, num_episodes, n_chunks + 1).round().astype(int)
            chunks = [plan[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]
            ctx = mp.get_context("spawn")  # fresh interpreters: no forked simulator state
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                futures = [
                    pool.submit(
                        _generate_chunk, task.name, seed, c, dataset_type, noise, with_state
                    )
                    for c in chunks
                ]
                episodes = []
                for c, fut in zip(chunks, futures, strict=True):
                    episodes.extend(fut.result())
                    advance(sum(n for _, n in c))
    finally:
        if bar is not None:
            bar.close()
    seconds = time.perf_counter() - start

    subtasks: dict[str, list[int]] = {}
    for ep in episodes:
        for kind, (finished, ok) in ep["subtasks"].items():
            acc = subtasks.setdefault(kind, [0, 0])
            acc[0] += finished
            acc[1] += ok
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
    meta = json.loads(json.dumps(meta, default=lambda o: o.item() if hasattr(o, "item") else o))
    if not episodes:  # pragma: no cover - num_transitions >= 1
        raise DatasetError("no episodes generated.")
    records = [
        {
            "obs": ep["obs"],
            "ag": ep["ag"],
            "g": np.repeat(ep["ag"][-1:], len(ep["actions"]), axis=0),
            "actions": ep["actions"],
        }
        for ep in episodes
    ]
    dataset = EpisodicDataset.from_episode_list(records, task=task, metadata=meta)
    if npz_path is not None:
        _write_npz(Path(npz_path), episodes, with_state, overwrite)
    if path is not None:
        dataset.save(path, overwrite=overwrite)
    return dataset
