"""OGBench tasks: key contract, evaluation goals, goal functions vs OGBench's own check."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

pytest.importorskip(
    "ogbench",
    reason="ogbench is not installed (pip install ogbench==1.2.2): OGBench tasks untested",
)

import mujoco  # noqa: E402  (ogbench depends on it)

from torchrl_gofar.envs import check_goal_env, get_task, make_env  # noqa: E402
from torchrl_gofar.envs.ogbench_tasks import (  # noqa: E402
    CUBE_TOLERANCE,
    EVAL_TASKS,
    OGBENCH_TASKS,
    RAW_FACTORIES,
    achieved_goal_from_observation,
    make_goal_gym_env,
)

CUBE, SCENE, PUZZLE = "OGBench-cube-single", "OGBench-scene", "OGBench-puzzle-3x3"
EXPECTED = {  # obs_dim, goal_dim, horizon (OGBench's max_episode_steps)
    CUBE: (28, 3, 200),
    SCENE: (40, 7, 750),
    PUZZLE: (55, 9, 500),
}

pytestmark = pytest.mark.filterwarnings("ignore")


@pytest.fixture(scope="module")
def gym_envs():
    """One goal-dict gymnasium env per task, shared by the tests of this file."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        envs = {name: make_goal_gym_env(name) for name in OGBENCH_TASKS}
    yield envs
    for env in envs.values():
        env.close()


def _f64(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float64))


def _task_goal(name: str, info: dict) -> np.ndarray:
    """The goal of OGBench's own task table entry."""
    if name == CUBE:
        return info["goal_xyzs"][0]
    if name == PUZZLE:
        return info["goal_button_states"]
    goal = info["goal"]
    return np.concatenate(
        [goal["block_xyzs"][0], goal["button_states"], [goal["drawer_pos"], goal["window_pos"]]]
    )


def test_registered_specs():
    assert set(OGBENCH_TASKS) == set(EXPECTED)
    for name, (obs_dim, goal_dim, horizon) in EXPECTED.items():
        task = get_task(name)
        assert (task.obs_dim, task.goal_dim, task.action_dim) == (obs_dim, goal_dim, 5)
        assert task.max_steps == horizon
        assert task.return_offset == 0.0
        raw = RAW_FACTORIES[name]()
        assert raw.spec.max_episode_steps == horizon
        assert raw.observation_space.shape == (obs_dim,)
        assert raw.action_space.shape == (5,)
        raw.close()


@pytest.mark.parametrize("name", OGBENCH_TASKS)
def test_contract(name):
    task = get_task(name)
    env = make_env(name, seed=0)
    td = check_goal_env(env, task, steps=5)
    assert td["goal_observation"].shape == (5, task.obs_dim)
    assert td["task_id"].dtype == torch.int64
    assert ((td["task_id"] >= 1) & (td["task_id"] <= 5)).all()
    env.close()


def test_contract_batched():
    task = get_task(CUBE)
    env = make_env(CUBE, num_envs=2, seed=0)
    check_goal_env(env, task, steps=3)
    env.close()


@pytest.mark.parametrize("name", OGBENCH_TASKS)
def test_eval_goals(name, gym_envs):
    env = gym_envs[name]
    unwrapped = env.unwrapped
    names = tuple(t["task_name"] for t in unwrapped.task_infos)
    assert names == EVAL_TASKS[name]
    for task_id in range(1, 6):
        obs, info = env.reset(seed=task_id, options={"task_id": task_id})
        assert info["task_id"] == task_id == unwrapped.cur_task_id
        goal = _task_goal(name, unwrapped.task_infos[task_id - 1])
        np.testing.assert_array_equal(obs["desired_goal"], np.asarray(goal, np.float32))
        # OGBench's goal observation shows the same goal (the cube settles by ~40 um
        # during OGBench's settling steps; button states are exact).
        np.testing.assert_array_equal(obs["goal_observation"], info["goal"].astype(np.float32))
        from_goal_ob = achieved_goal_from_observation(
            name, torch.from_numpy(obs["goal_observation"])
        )
        np.testing.assert_allclose(from_goal_ob.numpy(), goal, atol=1e-3, rtol=0)
        # the achieved goal is the raw state OGBench's success check reads.
        np.testing.assert_allclose(
            achieved_goal_from_observation(name, torch.from_numpy(obs["observation"])).numpy(),
            obs["achieved_goal"],
            atol=1e-6,
            rtol=0,
        )


@pytest.mark.parametrize("task_id", [1, 4])
def test_make_env_task_id(task_id):
    env = make_env(PUZZLE, task_id=task_id, seed=1)
    td = env.reset()
    assert td["task_id"].item() == task_id
    goal = env._env.unwrapped.task_infos[task_id - 1]["goal_button_states"]
    assert torch.equal(td["desired_goal"], torch.tensor(goal, dtype=torch.float32))
    # one episode may override the fixed task through reset options
    td = env.reset(options={"task_id": 2})
    assert td["task_id"].item() == 2
    env.close()


@pytest.mark.parametrize("bad", [0, 6, 2.0, True])
def test_bad_task_id(bad):
    with pytest.raises(ValueError, match="task_id"):
        make_goal_gym_env(CUBE, task_id=bad)


def test_random_task_draws(gym_envs):
    env = gym_envs[CUBE]

    def draws(seed):
        out = [env.reset(seed=seed)[1]["task_id"]]
        out += [env.reset()[1]["task_id"] for _ in range(19)]
        return out

    first = draws(7)
    assert first == draws(7)
    assert set(first) <= {1, 2, 3, 4, 5} and len(set(first)) >= 3


# --- success_fn against OGBench's own _compute_successes ------------------------------


def _ogbench_success(unwrapped) -> bool:
    parts = unwrapped._compute_successes()
    if isinstance(parts, tuple):  # scene: cubes, buttons, drawer, window
        cubes, buttons, drawer, window = parts
        return bool(all(cubes) and all(buttons) and drawer and window)
    return bool(all(parts))


def _set_state(name, unwrapped, goal_like: np.ndarray) -> None:
    """Put the simulator's object state at ``goal_like`` (a goal-space vector)."""
    data = unwrapped._data
    if name in (CUBE, SCENE):
        data.joint("object_joint_0").qpos[:3] = goal_like[:3]
    if name == PUZZLE:
        unwrapped._cur_button_states = np.asarray(goal_like).round().astype(int)
    if name == SCENE:
        unwrapped._cur_button_states = np.asarray(goal_like[3:5]).round().astype(int)
        data.joint("drawer_slide").qpos[0] = goal_like[5]
        data.joint("window_slide").qpos[0] = goal_like[6]
    mujoco.mj_forward(unwrapped._model, data)


def _perturbations(name, goal: np.ndarray, rng) -> list[np.ndarray]:
    out = []
    eps = (0.0, 1e-9, -1e-9, 1e-6, -1e-6, 1e-3, -1e-3)
    if name in (CUBE, SCENE):
        for axis in range(3):
            for sign in (1.0, -1.0):
                for e in eps:
                    s = goal.copy()
                    s[axis] += sign * (CUBE_TOLERANCE + e)
                    out.append(s)
        for _ in range(10):
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            for r in (0.0399, 0.04 - 1e-7, 0.04 + 1e-7, 0.0401):
                s = goal.copy()
                s[:3] += r * direction
                out.append(s)
    if name == SCENE:
        for idx in (5, 6):
            for sign in (1.0, -1.0):
                for e in eps:
                    s = goal.copy()
                    s[idx] += sign * (0.04 + e)
                    out.append(s)
    button_slice = {PUZZLE: range(9), SCENE: range(3, 5)}.get(name, ())
    for idx in button_slice:
        s = goal.copy()
        s[idx] = 1.0 - s[idx]
        out.append(s)
    return out


@pytest.mark.parametrize("name", OGBENCH_TASKS)
def test_success_fn_matches_ogbench(name, gym_envs):
    env, task = gym_envs[name], get_task(name)
    unwrapped = env.unwrapped
    rng = np.random.default_rng(0)
    n_true = n_false = 0
    for task_id in range(1, 6):
        obs, info = env.reset(seed=10 + task_id, options={"task_id": task_id})
        goal = _task_goal(name, unwrapped.task_infos[task_id - 1]).astype(np.float64)
        # the initial state (float32 env tensors, as relabeling sees them)
        ag0, g = torch.from_numpy(obs["achieved_goal"]), torch.from_numpy(obs["desired_goal"])
        assert bool(task.success_fn(ag0, g)) is _ogbench_success(unwrapped) is False
        assert task.reward_fn(ag0, g).item() == 0.0
        # the goal state itself and states around the tolerances, in float64
        states = [goal, *_perturbations(name, goal, rng)]
        for state in states:
            _set_state(name, unwrapped, state)
            achieved = env._spec.achieved(unwrapped.compute_ob_info())
            ours = bool(task.success_fn(_f64(achieved), _f64(goal)))
            theirs = _ogbench_success(unwrapped)
            assert ours is theirs, (task_id, state, achieved)
            assert task.reward_fn(_f64(achieved), _f64(goal)).item() == float(theirs)
            n_true += theirs
            n_false += not theirs
        _set_state(name, unwrapped, goal)
        assert _ogbench_success(unwrapped)
    assert n_true >= 5 and n_false > 5  # both sides of the tolerance were exercised


def test_goal_fns_vectorised():
    for name in OGBENCH_TASKS:
        task = get_task(name)
        ag = torch.rand(4, 6, task.goal_dim)
        g = torch.rand(4, 6, task.goal_dim)
        assert task.success_fn(ag, g).shape == (4, 6)
        assert task.success_fn(ag, g).dtype == torch.bool
        assert task.reward_fn(ag, g).dtype == torch.float32
        assert task.distance_fn(ag, g).shape == (4, 6)
        assert (task.distance_fn(g, g) == 0).all()
        assert task.success_fn(g, g).all()


# --- rollouts ----------------------------------------------------------------------


def _check_rollout_rewards(task, td):
    ag, g = td["next", "achieved_goal"], td["next", "desired_goal"]
    assert torch.equal(td["next", "reward"].squeeze(-1), task.reward_fn(ag, g))
    assert torch.equal(td["next", "is_success"].squeeze(-1), task.success_fn(ag, g))


@pytest.mark.parametrize("name", OGBENCH_TASKS)
def test_rollout_rewards_and_success(name):
    task = get_task(name)
    env = make_env(name, seed=3)
    td = env.rollout(40, break_when_any_done=False)
    _check_rollout_rewards(task, td)
    from_obs = achieved_goal_from_observation(name, td["next", "observation"])
    torch.testing.assert_close(from_obs, td["next", "achieved_goal"], atol=1e-6, rtol=0)
    # teleport the objects onto the goal: the next step succeeds and terminates
    # the episode, with reward 1 (OGBench's success_timing="post").
    state = env.reset()
    unwrapped = env._env.unwrapped
    _set_state(name, unwrapped, state["desired_goal"].double().numpy())
    action = torch.zeros(5)
    action[2] = 1.0  # move up, away from the objects
    out = env.step(state.set("action", action))["next"]
    assert out["is_success"].item() and out["terminated"].item()
    assert out["reward"].item() == 1.0
    ag, g = out["achieved_goal"], out["desired_goal"]
    assert task.success_fn(ag, g).item() and task.reward_fn(ag, g).item() == 1.0
    env.close()


@pytest.mark.parametrize("name", OGBENCH_TASKS)
def test_seed_reproduces_episode(name):
    # a whole episode (to truncation) for the cube, the first 150 steps otherwise
    # (scene and puzzle episodes are 750 / 500 steps: too slow for this suite).
    task = get_task(name)
    steps = task.max_steps if name == CUBE else 150
    actions = torch.rand(steps, 5, generator=torch.Generator().manual_seed(0)) * 2 - 1

    def run(seed):
        env = make_env(name, seed=seed)
        step = iter(actions)

        def policy(tensordict):
            return tensordict.set("action", next(step))

        td = env.rollout(steps, policy=policy)
        env.close()
        return td

    a, b = run(5), run(5)
    assert a.shape[0] == steps  # random actions do not reach the goal here
    if name == CUBE:
        assert a["next", "truncated"][-1].item() and not a["next", "truncated"][:-1].any()
    for key in a.keys(True, True):
        assert torch.equal(a[key], b[key]), key
    other = make_env(name, seed=6)
    assert not torch.equal(a["observation"][0], other.reset()["observation"])
    other.close()
