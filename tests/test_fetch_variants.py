"""Fetch variants: goals around the object, scaled actions, object friction."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_gofar.envs import get_task, make_env
from torchrl_gofar.envs.fetch_variants import fetch_variant, variant_name


def test_goals_come_from_the_ring_around_the_object_and_the_simulator_uses_them():
    task = fetch_variant("FetchPush", goal_radius=(0.05, 0.1))
    env = make_env(task.name, seed=0)
    base = env._env.unwrapped
    lo = base.initial_gripper_xpos[:2] - base.target_range
    hi = base.initial_gripper_xpos[:2] + base.target_range
    for _ in range(20):
        td = env.reset()
        goal, obj = td["desired_goal"], td["achieved_goal"]
        d = float(torch.linalg.norm(goal[:2] - obj[:2]))
        assert 0.05 - 1e-6 <= d <= 0.1 + 1e-6
        assert goal[2] == pytest.approx(base.height_offset, abs=1e-5)
        assert np.all(goal[:2].numpy() >= lo - 1e-6) and np.all(goal[:2].numpy() <= hi + 1e-6)
        np.testing.assert_allclose(base.goal, goal.numpy(), atol=1e-6)  # the simulator's goal
    # a goal on the object: the simulator's own reward / success see the new goal
    env = make_env(fetch_variant("FetchPush", goal_radius=(0.0, 0.005)).name, seed=1)
    td = env.reset()
    td["action"] = torch.zeros(4)
    out = env.step(td)["next"]
    assert bool(out["is_success"]) and float(out["reward"]) == 0.0


def test_scaled_actions_move_the_gripper_less():
    def gripper_move(name):
        env = make_env(name, seed=3)
        td = env.reset()
        x0 = float(td["observation"][0])
        for _ in range(4):  # the mocap lags the command on the first step
            td["action"] = torch.tensor([0.5, 0.0, 0.0, 0.0])
            td = env.step(td)["next"]
        return float(td["observation"][0]) - x0

    full = gripper_move("FetchPush")
    half = gripper_move(fetch_variant("FetchPush", action_scale=0.5).name)
    assert full > 0.01
    assert half == pytest.approx(0.5 * full, rel=0.15)


def test_object_friction_is_scaled():
    import mujoco

    env = make_env(fetch_variant("FetchPush", object_friction=3.0).name)
    plain = make_env("FetchPush")
    geom = mujoco.mj_name2id(plain._env.unwrapped.model, mujoco.mjtObj.mjOBJ_GEOM, "object0")
    np.testing.assert_allclose(
        env._env.unwrapped.model.geom_friction[geom],
        3.0 * plain._env.unwrapped.model.geom_friction[geom],
    )


def test_variant_names_round_trip_and_bad_options_are_clear():
    name = variant_name("FetchPush", goal_radius=0.1, action_scale=0.5)
    assert name == "FetchPush[action_scale=0.5,goal_radius=0-0.1]"
    task = get_task(name)  # registered on first use, e.g. in a worker process
    assert task.name == name and task.obs_dim == get_task("FetchPush").obs_dim
    with pytest.raises(ValueError, match="expected options"):
        get_task("FetchPush[speed=2]")
    with pytest.raises(ValueError, match="applies to"):
        fetch_variant("FetchReach", goal_radius=0.1)
    with pytest.raises(ValueError, match="r_min < r_max"):
        fetch_variant("FetchPush", goal_radius=(0.2, 0.1))
    with pytest.raises(ValueError, match="positive"):
        fetch_variant("FetchPush", action_scale=0)
