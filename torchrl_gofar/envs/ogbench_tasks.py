"""OGBench manipulation tasks (``cube-single``, ``scene``, ``puzzle-3x3``) as goal tasks.

The simulators are OGBench's own (package ``ogbench``, the ``-play-v0`` env
variants, i.e. the gymnasium ids ``cube-single-v0``, ``scene-v0`` and
``puzzle-3x3-v0``). Only the environments are used: OGBench's datasets are
downloaded from a web host that these machines cannot reach.

Keys (see :mod:`torchrl_gofar.envs.registry` for the contract):

- ``observation``: OGBench's state observation vector, as float32.
- ``achieved_goal``: exactly the object state that OGBench's success check
  compares (cube: the cube position in metres; puzzle: the 9 button states in
  {0, 1}; scene: cube position, 2 button states, drawer and window joint
  positions). It is read from the simulator's raw (float64) state that OGBench
  reports in ``info`` (``privileged/block_0_pos``, ``button_states``,
  ``privileged/drawer_pos``, ``privileged/window_pos``), not by undoing the
  observation's scaling; :func:`achieved_goal_from_observation` gives the same
  quantities from observations (e.g. for datasets) to float32 rounding.
- ``desired_goal``: the same quantities of the evaluation goal, read from the
  targets that OGBench's success check compares against (the cube target's
  mocap position, the target button states, the target drawer / window
  positions), which equal the ``goal`` entries of OGBench's task table.
- ``goal_observation``: OGBench's full goal observation (``info["goal"]``),
  which OGBench's reference agents condition on; constant within an episode.
- ``task_id`` (int64, ``[1]``): the evaluation task (1..5) of the episode.

Reward: OGBench's own goal-conditioned reward, ``1.0`` on success else ``0.0``
(``ManipSpaceEnv.compute_reward``), so ``return_offset = 0``. Success is
judged after the action (``success_timing="post"``) and the episode terminates
at the first success (``terminate_at_goal=True``), as in OGBench.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.data import Composite, Unbounded
from torchrl.envs.gym_like import BaseInfoDictReader

from torchrl_gofar.envs.registry import GoalTask, register_task

__all__ = [
    "CUBE_TOLERANCE",
    "DRAWER_TOLERANCE",
    "EVAL_TASKS",
    "OGBENCH_TASKS",
    "RAW_FACTORIES",
    "WINDOW_TOLERANCE",
    "achieved_goal_from_observation",
]

#: OGBench's success tolerances (``cube_env.py`` / ``scene_env.py``,
#: ``_compute_successes``): ``||cube - target||_2 <= 0.04`` m and
#: ``|joint - target| <= 0.04`` for the drawer and window slides.
CUBE_TOLERANCE = 0.04
DRAWER_TOLERANCE = 0.04
WINDOW_TOLERANCE = 0.04
#: OGBench's observation scaling (``compute_observation``).
_XYZ_CENTER = (0.425, 0.0, 0.0)
_XYZ_SCALER = 10.0
_DRAWER_SCALER = 18.0
_WINDOW_SCALER = 15.0
#: number of fixed evaluation goals per env.
NUM_EVAL_TASKS = 5
#: independent streams derived from a reset seed (task draws, goal settling).
_TASK_STREAM = 0x7A5C
_SETTLE_STREAM = 0x5E77


# --- goal functions --------------------------------------------------------------


def _binary(x: Tensor) -> Tensor:
    # Button states are {0, 1}; comparing thresholded values equals OGBench's
    # exact integer comparison on them and tolerates float noise in goals.
    return x > 0.5


def _cube_ok(achieved: Tensor, desired: Tensor) -> Tensor:
    d = achieved - desired
    return torch.sqrt((d * d).sum(-1)) <= CUBE_TOLERANCE


def _cube_distance(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
    """Euclidean distance (m) between the cube and its target."""
    d = achieved_goal - desired_goal
    return torch.sqrt((d * d).sum(-1))


def _cube_success(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
    """OGBench cube success: ``||cube - target||_2 <= 0.04`` (inclusive)."""
    return _cube_ok(achieved_goal, desired_goal)


def _puzzle_parts(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
    return _binary(achieved_goal) == _binary(desired_goal)


def _puzzle_success(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
    """OGBench puzzle success: every button state equals its target state."""
    return _puzzle_parts(achieved_goal, desired_goal).all(-1)


def _puzzle_distance(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
    """Number of buttons whose state differs from the target (0..9)."""
    return (~_puzzle_parts(achieved_goal, desired_goal)).sum(-1).to(torch.float32)


def _scene_parts(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
    """``[..., 5]`` bool: cube, button 0, button 1, drawer, window satisfied."""
    cube = _cube_ok(achieved_goal[..., 0:3], desired_goal[..., 0:3])
    buttons = _binary(achieved_goal[..., 3:5]) == _binary(desired_goal[..., 3:5])
    drawer = (achieved_goal[..., 5] - desired_goal[..., 5]).abs() <= DRAWER_TOLERANCE
    window = (achieved_goal[..., 6] - desired_goal[..., 6]).abs() <= WINDOW_TOLERANCE
    return torch.cat([cube[..., None], buttons, drawer[..., None], window[..., None]], -1)


def _scene_success(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
    """OGBench scene success: cube, both buttons, drawer and window all satisfied."""
    return _scene_parts(achieved_goal, desired_goal).all(-1)


def _scene_distance(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
    """Number of unsatisfied sub-goals (0..5), OGBench's single-task reward negated."""
    return (~_scene_parts(achieved_goal, desired_goal)).sum(-1).to(torch.float32)


def _reward_from(success_fn: Callable[[Tensor, Tensor], Tensor]):
    def reward_fn(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
        """OGBench's goal-conditioned reward: 1.0 on success, else 0.0."""
        return success_fn(achieved_goal, desired_goal).to(torch.float32)

    return reward_fn


# --- per-env extraction ------------------------------------------------------------


def _cube_achieved(info: dict) -> np.ndarray:
    return np.asarray(info["privileged/block_0_pos"], dtype=np.float64)


def _cube_desired(unwrapped) -> np.ndarray:
    return np.asarray(unwrapped._data.mocap_pos[unwrapped._cube_target_mocap_ids[0]], np.float64)


def _scene_achieved(info: dict) -> np.ndarray:
    return np.concatenate(
        [
            np.asarray(info["privileged/block_0_pos"], np.float64),
            np.asarray(info["button_states"], np.float64),
            np.asarray(info["privileged/drawer_pos"], np.float64).reshape(1),
            np.asarray(info["privileged/window_pos"], np.float64).reshape(1),
        ]
    )


def _scene_desired(unwrapped) -> np.ndarray:
    return np.concatenate(
        [
            np.asarray(unwrapped._data.mocap_pos[unwrapped._cube_target_mocap_ids[0]], np.float64),
            np.asarray(unwrapped._target_button_states, np.float64),
            [float(unwrapped._target_drawer_pos), float(unwrapped._target_window_pos)],
        ]
    )


def _puzzle_achieved(info: dict) -> np.ndarray:
    return np.asarray(info["button_states"], np.float64)


def _puzzle_desired(unwrapped) -> np.ndarray:
    return np.asarray(unwrapped._target_button_states, np.float64)


def _cube_from_obs(obs: Tensor) -> Tensor:
    center = obs.new_tensor(_XYZ_CENTER)
    return obs[..., 19:22] / _XYZ_SCALER + center


def _scene_from_obs(obs: Tensor) -> Tensor:
    # layout: proprio 19 | cube pos 3, quat 4, cos/sin yaw 2 | per button:
    # one-hot state 2, joint pos 1, vel 1 | drawer pos, vel | window pos, vel.
    return torch.cat(
        [
            _cube_from_obs(obs),
            obs[..., [29, 33]],
            obs[..., 36:37] / _DRAWER_SCALER,
            obs[..., 38:39] / _WINDOW_SCALER,
        ],
        -1,
    )


def _puzzle_from_obs(obs: Tensor) -> Tensor:
    # layout: proprio 19 | per button: one-hot state 2, joint pos 1, vel 1;
    # the one-hot's second entry is the state.
    return obs[..., 20:55:4]


@dataclass(frozen=True)
class _Spec:
    name: str
    env_id: str
    dataset_name: str
    class_path: str
    obs_dim: int
    goal_dim: int
    max_steps: int
    task_names: tuple[str, ...]
    achieved: Callable[[dict], np.ndarray]
    desired: Callable[[Any], np.ndarray]
    from_obs: Callable[[Tensor], Tensor]


_SPECS: dict[str, _Spec] = {
    spec.name: spec
    for spec in (
        _Spec(
            name="OGBench-cube-single",
            env_id="cube-single-v0",
            dataset_name="cube-single-play-v0",
            class_path="ogbench.manipspace.envs.cube_env:CubeEnv",
            obs_dim=28,
            goal_dim=3,
            max_steps=200,
            task_names=(
                "task1_horizontal",
                "task2_vertical1",
                "task3_vertical2",
                "task4_diagonal1",
                "task5_diagonal2",
            ),
            achieved=_cube_achieved,
            desired=_cube_desired,
            from_obs=_cube_from_obs,
        ),
        _Spec(
            name="OGBench-scene",
            env_id="scene-v0",
            dataset_name="scene-play-v0",
            class_path="ogbench.manipspace.envs.scene_env:SceneEnv",
            obs_dim=40,
            goal_dim=7,
            max_steps=750,
            task_names=(
                "task1_open",
                "task2_unlock_and_lock",
                "task3_rearrange_medium",
                "task4_put_in_drawer",
                "task5_rearrange_hard",
            ),
            achieved=_scene_achieved,
            desired=_scene_desired,
            from_obs=_scene_from_obs,
        ),
        _Spec(
            name="OGBench-puzzle-3x3",
            env_id="puzzle-3x3-v0",
            dataset_name="puzzle-3x3-play-v0",
            class_path="ogbench.manipspace.envs.puzzle_env:PuzzleEnv",
            obs_dim=55,
            goal_dim=9,
            max_steps=500,
            task_names=("task1", "task2", "task3", "task4", "task5"),
            achieved=_puzzle_achieved,
            desired=_puzzle_desired,
            from_obs=_puzzle_from_obs,
        ),
    )
}

#: registry names of the OGBench tasks.
OGBENCH_TASKS: tuple[str, ...] = tuple(_SPECS)
#: OGBench's names of the five evaluation goals (``task_id`` 1..5 in order).
EVAL_TASKS: dict[str, tuple[str, ...]] = {name: s.task_names for name, s in _SPECS.items()}


def achieved_goal_from_observation(task: str | GoalTask, observation: Tensor) -> Tensor:
    """The ``achieved_goal`` of OGBench state observations ``[..., obs_dim]``.

    Undoes OGBench's observation scaling (positions are stored as
    ``(x - (0.425, 0, 0)) * 10``, the drawer as ``18 x``, the window as
    ``15 x``; button states as one-hot pairs), so it matches the env's
    ``achieved_goal`` (read from the raw simulator state) to float32 rounding
    for positions and exactly for button states. Use it to relabel datasets
    of observations, or on ``goal_observation`` to get an approximate goal.
    """
    name = task.name if isinstance(task, GoalTask) else task
    try:
        spec = _SPECS[name]
    except KeyError:
        raise ValueError(f"{name!r} is not an OGBench task ({', '.join(_SPECS)}).") from None
    if observation.shape[-1] != spec.obs_dim:
        raise ValueError(
            f"{name} observations have {spec.obs_dim} entries, got shape {tuple(observation.shape)}."
        )
    return spec.from_obs(observation)


# --- environment construction --------------------------------------------------------


def _import_class(path: str):
    import importlib

    module, _, attr = path.partition(":")
    return getattr(importlib.import_module(module), attr)


_SEEDED_CLASSES: dict[str, type] = {}


def _seeded_class(class_path: str) -> type:
    """The OGBench env class with its goal-settling random actions seeded.

    At reset OGBench places the scene in the goal state and takes 2 (cube,
    scene) or 5 (puzzle) random actions drawn from a freshly created, unseeded
    ``action_space`` before it records the goal observation, so that
    observation differs between runs with the same seed. This subclass draws
    those actions from a generator derived from the reset seed instead; the
    dynamics, goals, success and rewards are untouched.
    """
    if class_path not in _SEEDED_CLASSES:
        import gymnasium

        base = _import_class(class_path)

        class Seeded(base):
            _settle_rng: np.random.Generator | None = None

            def reset(self, *args, seed=None, **kwargs):
                if seed is not None:
                    self._settle_rng = np.random.default_rng([_SETTLE_STREAM, seed])
                return super().reset(*args, seed=seed, **kwargs)

            @property
            def action_space(self):
                if self._settle_rng is None:
                    self._settle_rng = np.random.default_rng()
                return gymnasium.spaces.Box(
                    low=-1.0, high=1.0, shape=(5,), dtype=np.float32, seed=self._settle_rng
                )

        Seeded.__name__ = Seeded.__qualname__ = f"Seeded{base.__name__}"
        _SEEDED_CLASSES[class_path] = Seeded
    return _SEEDED_CLASSES[class_path]


def _make_raw(env_id: str, dataset_name: str):
    """OGBench's own env, exactly as ``ogbench.make_env_and_datasets`` builds it."""
    import ogbench

    return ogbench.make_env_and_datasets(dataset_name, env_only=True)


#: ``{task name: zero-arg callable}`` returning OGBench's unmodified gymnasium env
#: (for benchmarks of the wrapper overhead).
RAW_FACTORIES: dict[str, Callable[[], Any]] = {
    name: partial(_make_raw, s.env_id, s.dataset_name) for name, s in _SPECS.items()
}


def _goal_wrapper_class():
    import gymnasium

    class OGBenchGoalWrapper(gymnasium.Wrapper):
        """Dict observations (observation / achieved / desired / goal observation).

        ``task_id`` fixes the evaluation goal (1..5); ``None`` draws one
        uniformly per episode from a generator seeded by ``reset(seed=...)``
        (OGBench itself would draw it from numpy's global generator). A
        ``reset(options={"task_id": k})`` overrides it for one episode.
        """

        def __init__(self, env, spec: _Spec, task_id: int | None = None):
            super().__init__(env)
            self._spec = spec
            self.task_id = task_id
            self._task_rng = np.random.default_rng()
            self._desired = np.zeros(spec.goal_dim, np.float32)
            self._goal_ob = np.zeros(spec.obs_dim, np.float32)
            self._current_task = 0
            obs_box = gymnasium.spaces.Box(-np.inf, np.inf, (spec.obs_dim,), np.float32)
            goal_box = gymnasium.spaces.Box(-np.inf, np.inf, (spec.goal_dim,), np.float32)
            self.observation_space = gymnasium.spaces.Dict(
                {
                    "observation": obs_box,
                    "achieved_goal": goal_box,
                    "desired_goal": goal_box,
                    "goal_observation": obs_box,
                }
            )

        def _obs(self, ob, info) -> dict[str, np.ndarray]:
            return {
                "observation": np.asarray(ob, np.float32),
                "achieved_goal": self._spec.achieved(info).astype(np.float32),
                "desired_goal": self._desired.copy(),
                "goal_observation": self._goal_ob.copy(),
            }

        def reset(self, *, seed=None, options=None):
            if seed is not None:
                self._task_rng = np.random.default_rng([_TASK_STREAM, seed])
            options = dict(options or {})
            task_id = options.pop("task_id", self.task_id)
            if task_id is None:
                task_id = int(self._task_rng.integers(1, NUM_EVAL_TASKS + 1))
            _check_task_id(task_id)
            options["task_id"] = int(task_id)
            ob, info = self.env.reset(seed=seed, options=options)
            self._current_task = int(task_id)
            self._desired = self._spec.desired(self.env.unwrapped).astype(np.float32)
            self._goal_ob = np.asarray(info["goal"], np.float32)
            info = dict(info, task_id=self._current_task, is_success=False)
            return self._obs(ob, info), info

        def step(self, action):
            ob, reward, terminated, truncated, info = self.env.step(action)
            info = dict(info, task_id=self._current_task, is_success=bool(info["success"]))
            return self._obs(ob, info), float(reward), terminated, truncated, info

    return OGBenchGoalWrapper


class _InfoReader(BaseInfoDictReader):
    """Writes ``is_success`` ([1] bool) and ``task_id`` ([1] int64) from ``info``."""

    def __init__(self) -> None:
        self._spec = Composite(
            {
                "is_success": Unbounded(shape=(1,), dtype=torch.bool),
                "task_id": Unbounded(shape=(1,), dtype=torch.int64),
            },
            shape=(),
        )

    def __call__(self, info_dict: dict[str, Any], tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set("is_success", torch.tensor([bool(info_dict.get("is_success", False))]))
        tensordict.set("task_id", torch.tensor([int(info_dict.get("task_id", 0))]))
        return tensordict

    @property
    def info_spec(self) -> Composite:
        return self._spec


def _check_task_id(task_id) -> None:
    if task_id is not None and (
        isinstance(task_id, bool)
        or not isinstance(task_id, (int, np.integer))
        or not 1 <= task_id <= NUM_EVAL_TASKS
    ):
        raise ValueError(f"task_id must be None or an integer in 1..5, got {task_id!r}.")


def make_goal_gym_env(name: str, *, task_id: int | None = None, **kwargs):
    """The gymnasium env behind task ``name``: OGBench's env (seeded goal
    settling, OGBench's time limit) under the goal-dict wrapper.

    ``kwargs`` go to OGBench's env constructor (e.g. ``terminate_at_goal``).
    """
    import gymnasium
    import ogbench  # noqa: F401  (registers the gymnasium ids)

    spec = _SPECS[name]
    _check_task_id(task_id)
    env_spec = replace(gymnasium.spec(spec.env_id), entry_point=_seeded_class(spec.class_path))
    env = gymnasium.make(env_spec, **kwargs)
    return _goal_wrapper_class()(env, spec, task_id=task_id)


def _make(name: str, *, seed=None, device="cpu", task_id=None, **kwargs):
    from torchrl.envs import GymWrapper

    env = GymWrapper(make_goal_gym_env(name, task_id=task_id, **kwargs), device=device)
    env.set_info_dict_reader(_InfoReader())
    if seed is not None:
        env.set_seed(seed)
    return env


_NOTES = {
    "OGBench-cube-single": (
        "Goal = cube position (m); success ||cube - target|| <= 0.04 (cube_env.py "
        "_compute_successes). Not a task of the GoFAR paper."
    ),
    "OGBench-scene": (
        "Goal = [cube xyz, button 0, button 1, drawer pos, window pos]; success needs all "
        "five sub-goals (scene_env.py _compute_successes). Not a task of the GoFAR paper."
    ),
    "OGBench-puzzle-3x3": (
        "Goal = the 9 button states (Lights Out); success when all equal the target "
        "(puzzle_env.py _compute_successes). Not a task of the GoFAR paper."
    ),
}

_FNS = {
    "OGBench-cube-single": (_cube_success, _cube_distance),
    "OGBench-scene": (_scene_success, _scene_distance),
    "OGBench-puzzle-3x3": (_puzzle_success, _puzzle_distance),
}

for _name, _spec in _SPECS.items():
    _success, _distance = _FNS[_name]
    register_task(
        GoalTask(
            name=_name,
            make=partial(_make, _name),
            obs_dim=_spec.obs_dim,
            goal_dim=_spec.goal_dim,
            action_dim=5,
            max_steps=_spec.max_steps,
            reward_fn=_reward_from(_success),
            success_fn=_success,
            distance_fn=_distance,
            return_offset=0.0,
            source=f"ogbench 1.2.2, gymnasium id {_spec.env_id} ({_spec.dataset_name})",
            notes=_NOTES[_name],
            tags=("ogbench", "manipulation"),
        )
    )
del _name, _spec, _success, _distance
