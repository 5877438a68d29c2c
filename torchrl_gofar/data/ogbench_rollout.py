"""Roll out OGBench's scripted oracles in the envs' data-collection mode.

The engine of :func:`~torchrl_gofar.data.ogbench_generate.generate_ogbench_dataset`
(see :mod:`torchrl_gofar.data.ogbench_generate` for the protocol, the dataset
types and the seeding): which oracle class drives each sub-task kind, how
OGBench's raw env is built, one seeded episode (:func:`_run_episode`, discarded
when the simulation goes unhealthy) and a chunk of episodes with their retries
(:func:`_generate_chunk`, the unit of work of a worker process). Importing it
imports no simulator (OGBench is imported when an episode is rolled out).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch

from torchrl_gofar.envs.ogbench_tasks import _SPECS, _import_class
from torchrl_gofar.envs.registry import GoalTask, get_task

__all__: list[str] = []

#: ``PlanOracle`` defaults (ogbench 1.2.2) used for "play".
_SEGMENT_DT = 0.4
_NOISE_SMOOTHING = 0.5
#: a cube is "out of the workspace" beyond OGBench's workspace bounds +- this (m),
#: the margin of OGBench's own instability check in ``SceneEnv.post_step``.
_HEALTH_MARGIN = 0.2
_MAX_ATTEMPTS = 20
#: progress-bar update period (steps).
_BAR_EVERY = 100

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


def _spec(task: GoalTask):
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
