"""The scripted FetchSlide expert: success, action contract, statelessness, slide law."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_gofar.data.experts.fetch_slide import (
    DT,
    PUCK_RADIUS,
    FetchSlideExpert,
    _box_distance,
    release_velocity,
    stop_displacement,
)
from torchrl_gofar.envs.gym_robotics import RAW_FACTORIES
from torchrl_gofar.evaluation import evaluate


def _raw_rollout(act, seed: int, steps: int = 50):
    """One raw FetchSlide episode: observations ``[steps + 1, 25]``, goal, final success."""
    env = RAW_FACTORIES["FetchSlide"]()
    try:
        obs, _ = env.reset(seed=seed)
        goal = torch.from_numpy(obs["desired_goal"]).float()
        trajectory, success = [obs["observation"]], False
        for _ in range(steps):
            action = act(torch.from_numpy(trajectory[-1]).float()[None], goal[None])[0]
            obs, _, _, _, info = env.step(action.numpy())
            trajectory.append(obs["observation"])
            success = bool(info["is_success"])
    finally:
        env.close()
    return torch.from_numpy(np.stack(trajectory)).float(), goal, success


@pytest.fixture(scope="module")
def states():
    """Observations and goals of two expert episodes (approach, strike, hold, slide)."""
    expert = FetchSlideExpert()
    obs, goals = [], []
    for seed in (3, 4):
        traj, goal, _ = _raw_rollout(expert.act, seed)
        obs.append(traj)
        goals.append(goal.expand(len(traj), 3))
    return torch.cat(obs), torch.cat(goals)


def test_success_well_above_random():
    # 200 episodes (seed 0, 2 envs): success 0.865, final distance 0.029 m; random
    # actions 0.005 and 0.49 m (module docstring). These first 6 episodes give 5 of 6
    # (0.022 m). The bound allows two more misses: P(<= 2 of 6 | p = 0.865) = 0.004.
    result = evaluate(FetchSlideExpert(), "FetchSlide", episodes=6, seed=0, num_envs=2)
    summary = result.summary()
    assert summary["success_rate"] >= 3 / 6
    assert summary["final_distance"] < 0.1
    # random actions on raw episodes of the same kind never slide the puck onto the goal
    gen = torch.Generator().manual_seed(0)

    def random_act(obs, goal):
        return torch.rand(obs.shape[0], 4, generator=gen) * 2 - 1

    random_success = [_raw_rollout(random_act, seed)[2] for seed in range(4)]
    assert sum(random_success) == 0


def test_actions_batched_and_bounded(states):
    obs, goals = states
    expert = FetchSlideExpert()
    action = expert.act(obs, goals)
    assert action.shape == (len(obs), 4) and action.dtype == obs.dtype
    assert torch.isfinite(action).all() and action.abs().max() <= 1
    assert (action[:, 3] == 0).all()  # the gripper is blocked in FetchSlide
    # rows are independent: acting on one row alone gives its row of the batch
    for i in (0, 17, 60):
        torch.testing.assert_close(expert.act(obs[i : i + 1], goals[i : i + 1])[0], action[i])
    # extra batch dimensions and the tensordict interface
    td = TensorDict(
        {"observation": obs.reshape(2, -1, 25), "desired_goal": goals.reshape(2, -1, 3)},
        batch_size=[2, len(obs) // 2],
    )
    out = FetchSlideExpert()(td)["action"]
    assert out.shape == (2, len(obs) // 2, 4)
    torch.testing.assert_close(out.reshape(-1, 4), action)
    # the strike phase is exercised: some action is a fast planar move at table height
    assert (action[:, :2].norm(dim=-1) > 0.5).any()


def test_stateless(states):
    obs, goals = states
    reference = FetchSlideExpert().act(obs, goals)
    expert = FetchSlideExpert()
    perm = torch.randperm(len(obs), generator=torch.Generator().manual_seed(0))
    for i in perm[:40].tolist():  # an arbitrary call history, one observation at a time
        expert.act(obs[i : i + 1], goals[i : i + 1])
    torch.testing.assert_close(expert.act(obs, goals), reference)
    torch.testing.assert_close(expert.act(obs[perm], goals[perm]), reference[perm])


def _simulate_pyramidal_slide(v: np.ndarray, decel: float, dt: float = 2e-4) -> np.ndarray:
    """Euler-integrate pucks ``[N, 2]`` under a 4-edge pyramidal friction cone.

    Each step the friction acts along the cone edge that dissipates most (the axis of
    the larger speed component); near the diagonal it chatters between the two edges.
    """
    v, x = v.astype(np.float64).copy(), np.zeros_like(v, dtype=np.float64)
    rows = np.arange(len(v))
    while np.abs(v).max() > 1e-3:
        k = np.abs(v).argmax(-1)
        dv = np.zeros_like(v)
        dv[rows, k] = -np.sign(v[rows, k]) * np.minimum(decel * dt, np.abs(v[rows, k]))
        x += v * dt
        v += dv
    return x


def test_stop_displacement_matches_simulated_friction():
    v = np.array([[0.9, 0.0], [0.8, 0.3], [0.5, -0.5], [0.7, -0.2], [0.2, 0.6]])
    simulated = _simulate_pyramidal_slide(v, decel=0.98)
    predicted = stop_displacement(torch.tensor(v), decel=0.98).numpy()
    np.testing.assert_allclose(predicted, simulated, atol=2e-3)


def test_strike_direction_and_start_pose():
    gen = torch.Generator().manual_seed(0)
    disp = torch.rand(256, 2, generator=gen, dtype=torch.float64) * torch.tensor([0.8, 0.8])
    disp[:, 1] -= 0.4
    v = release_velocity(disp, decel=0.98)
    torch.testing.assert_close(stop_displacement(v, decel=0.98), disp)
    # the release velocity always points from the puck towards the goal, and exactly
    # along the goal direction on the axes and the diagonals
    assert ((v * disp).sum(-1) > 0).all()
    for d in ([0.5, 0.0], [0.3, 0.3], [0.2, -0.2], [0.0, 0.4]):
        dd = torch.tensor(d, dtype=torch.float64)
        n = release_velocity(dd)
        torch.testing.assert_close(n / n.norm(), dd / dd.norm())
    # planned on real-looking observations: the finger box starts ``gap`` short of the rim
    expert = FetchSlideExpert()
    obs = torch.zeros(len(disp), 25, dtype=torch.float64)
    obs[:, 3:6] = torch.tensor([1.0, 0.75, 0.42], dtype=torch.float64)
    goal = torch.cat([obs[:, 3:5] + disp, obs[:, 5:6]], -1)
    plan = expert.plan(obs, goal)
    torch.testing.assert_close(plan["direction"], v / v.norm(dim=-1, keepdim=True))
    rim = _box_distance(obs[:, 3:5] - plan["start"]).squeeze(-1)
    torch.testing.assert_close(rim, torch.full_like(rim, PUCK_RADIUS + expert.gap))
    # faster release speeds need larger commands
    order = plan["speed"].squeeze(-1).argsort()
    assert (plan["command"].squeeze(-1)[order].diff() >= 0).all()


def test_observed_puck_velocity_is_relative_to_the_gripper():
    # the expert reads the puck's own velocity as (object_velp + grip_velp) / dt
    env = RAW_FACTORIES["FetchSlide"]()
    try:
        obs, _ = env.reset(seed=0)
        for _ in range(3):
            obs, *_ = env.step(np.array([1.0, 0.0, 0.0, 0.0]))
        o = obs["observation"]
        np.testing.assert_allclose(o[14:16] + o[20:22], 0.0, atol=1e-6)  # puck at rest
        assert np.linalg.norm(o[20:22]) / DT > 0.3  # while the gripper moves
    finally:
        env.close()
