"""The scripted HandReach expert: success, action contract, pickling, and its math.

The kinematic checks compare the expert's private maps with independent
computations on a separate MuJoCo model (``mj_forward`` lengths, finite
differences, ``mj_geomDistance``) and with the real env (an actuator command
moves the fingertips the way the planner predicts).
"""

from __future__ import annotations

import pickle

import mujoco
import numpy as np
import pytest
import torch

from torchrl_gofar.data.experts.base import RandomPolicy
from torchrl_gofar.data.experts.hand_reach import (
    FINGERTIP_SITES,
    HandReachExpert,
    hand_reach_xml_path,
)
from torchrl_gofar.envs.gym_robotics import RAW_FACTORIES
from torchrl_gofar.evaluation import evaluate


@pytest.fixture(scope="module")
def expert():
    return HandReachExpert()


@pytest.fixture(scope="module")
def sim():
    env = RAW_FACTORIES["HandReach"]()
    env.reset(seed=0)
    yield env
    env.close()


@pytest.fixture(scope="module")
def model():
    """An independent copy of the hand model (the expert's own one is modified)."""
    return mujoco.MjModel.from_xml_path(hand_reach_xml_path())


def _random_qpos(model, rng) -> np.ndarray:
    lo, hi = model.jnt_range[:, 0], model.jnt_range[:, 1]
    return rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo))


def _tips(model, data, qpos) -> np.ndarray:
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    return np.concatenate([data.site(name).xpos for name in FINGERTIP_SITES])


# --------------------------------------------------------------------------- success


def test_expert_succeeds_and_beats_random(expert):
    # 200 episodes (seed 0, 2 envs) measure 0.94; 0.6 on 8 leaves room for binomial noise
    result = evaluate(expert, "HandReach", episodes=8, seed=0, num_envs=2).summary()
    random = evaluate(
        RandomPolicy(20, generator=torch.Generator().manual_seed(0)),
        "HandReach",
        episodes=2,
        seed=0,
        num_envs=2,
    ).summary()
    assert result["success_rate"] >= 0.6
    assert random["success_rate"] == 0.0  # 0 of 200 episodes succeed
    assert result["success_rate"] >= random["success_rate"] + 0.5
    assert result["final_distance"] < 0.2 * random["final_distance"]


# --------------------------------------------------------------------------- contract


def test_batched_actions_in_range(expert, sim, model):
    rng = np.random.default_rng(0)
    obs, _ = sim.reset(seed=1)
    rows, goals = [obs["observation"]], [obs["desired_goal"]]
    data = mujoco.MjData(model)
    for _ in range(4):  # random poses, goals from other random poses
        q, q_goal = _random_qpos(model, rng), _random_qpos(model, rng)
        rows.append(np.concatenate([q, np.zeros(24), _tips(model, data, q)]))
        goals.append(_tips(model, data, q_goal))
    observation = torch.as_tensor(np.stack(rows), dtype=torch.float32)
    goal = torch.as_tensor(np.stack(goals), dtype=torch.float32)
    action = expert.act(observation, goal)
    assert action.shape == (5, 20) and action.dtype == torch.float32
    assert torch.isfinite(action).all() and action.abs().max() <= 1.0
    # rows are independent of the batch, and leading dims are kept
    torch.testing.assert_close(expert.act(observation[2:3], goal[2:3]), action[2:3])
    nested = expert.act(observation[:4].reshape(2, 2, 63), goal[:4].reshape(2, 2, 15))
    torch.testing.assert_close(nested.reshape(4, 20), action[:4])
    assert expert.act(observation[:0], goal[:0]).shape == (0, 20)


def test_pickle_round_trip_gives_same_action(expert, sim):
    obs, _ = sim.reset(seed=2)
    observation = torch.as_tensor(obs["observation"]).unsqueeze(0)
    goal = torch.as_tensor(obs["desired_goal"]).unsqueeze(0)
    before = expert.act(observation, goal)  # builds the private model
    clone = pickle.loads(pickle.dumps(expert))
    assert clone._hand is None and expert._hand is not None
    torch.testing.assert_close(clone.act(observation, goal), before, rtol=0, atol=1e-6)
    assert repr(clone) == repr(expert)


def test_wrong_sizes_raise(expert):
    with pytest.raises(ValueError, match="63"):
        expert.act(torch.zeros(2, 62), torch.zeros(2, 15))
    with pytest.raises(ValueError, match="15"):
        expert.act(torch.zeros(2, 63), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="batch shapes"):
        expert.act(torch.zeros(2, 63), torch.zeros(3, 15))
    with pytest.raises(ValueError, match="iterations"):
        HandReachExpert(iterations=0)


# --------------------------------------------------------------------------- math


def test_coupling_map_against_mujoco_lengths(expert, model):
    """``dq = S dz`` changes the actuator lengths by dz and keeps the DIP couplings."""
    hand = expert.hand
    data = mujoco.MjData(model)
    coupling = [model.tendon(f"robot0:T_{f}J1c").id for f in ("FF", "MF", "RF", "LF")]
    rng = np.random.default_rng(1)
    q = _random_qpos(model, rng)
    dz = rng.normal(scale=0.05, size=20)
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    lengths, tendons = data.actuator_length.copy(), data.ten_length[coupling].copy()
    data.qpos[:] = q + hand.S @ dz
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.actuator_length - lengths, dz, atol=1e-12)
    np.testing.assert_allclose(data.ten_length[coupling], tendons, atol=1e-12)
    # a DIP joint follows its PIP by the tendon coefficients' ratio, 0.00805 / 0.00705
    ff_pip = list(model.actuator_trnid[:, 0]).index(model.joint("robot0:FFJ1").id)
    assert hand.S[model.joint("robot0:FFJ0").id, ff_pip] == pytest.approx(0.00805 / 0.00705)


def test_fingertip_jacobian_finite_difference(expert, model):
    hand = expert.hand
    data = mujoco.MjData(model)
    q = _random_qpos(model, np.random.default_rng(2))
    hand.set_qpos(q)
    tips, jac = hand.fingertips()
    np.testing.assert_allclose(tips, _tips(model, data, q), atol=1e-12)
    eps = 1e-6
    for k in (0, 4, 11, 19):  # wrist, a coupled PIP, little-finger CMC, thumb IP
        step = eps * hand.S[:, k]
        numeric = (_tips(model, data, q + step) - _tips(model, data, q - step)) / (2 * eps)
        np.testing.assert_allclose(jac @ hand.S[:, k], numeric, atol=1e-7)


def test_gravity_offset_matches_qfrc_bias(expert, model):
    hand = expert.hand
    data = mujoco.MjData(model)
    q = _random_qpos(model, np.random.default_rng(3))
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    hand.set_qpos(q)
    np.testing.assert_allclose(hand.gravity(), data.qfrc_bias, atol=1e-12)


def test_plan_reaches_goal_and_keeps_clearance(expert, sim, model):
    data = mujoco.MjData(model)
    # a reachable goal: the fingertips of a nearby pose with the same DIP offsets
    # (contact rows off: the two poses may have touching fingers)
    free_expert = HandReachExpert(contact_weight=0.0)
    hand = free_expert.hand
    rng = np.random.default_rng(4)
    q_start = _random_qpos(model, rng)
    q_goal = np.clip(q_start + hand.S @ rng.uniform(-0.2, 0.2, 20), hand.q_lo, hand.q_hi)
    goal = _tips(model, data, q_goal)
    assert np.linalg.norm(_tips(model, data, q_start) - goal) > 0.01
    q = free_expert.plan(q_start, goal)[1]
    q = free_expert.plan(q, goal)[1]  # a second call continues from the first plan
    assert np.linalg.norm(_tips(model, data, q) - goal) < 1e-5
    # a thumb-meets-finger goal of the env: the plan keeps the tips' geoms apart
    obs, _ = sim.reset(seed=1)  # thumb meets the middle finger
    _, q = expert.plan(obs["observation"][:24].astype(float), obs["desired_goal"].astype(float))
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    fromto = np.zeros(6)
    thumb = model.geom("robot0:C_thdistal").id
    gap = mujoco.mj_geomDistance(model, data, model.geom("robot0:C_mfdistal").id, thumb, 1, fromto)
    assert gap > expert.clearance - 5e-4
    assert np.linalg.norm(_tips(model, data, q) - obs["desired_goal"]) < 0.01


def test_actuator_commands_move_fingertips_as_predicted(expert, sim):
    """In the real env, nudging one servo target moves the tips along ``J S e_k``."""
    obs, _ = sim.reset(seed=0)
    q0 = obs["observation"][:24].astype(float)
    hold = expert.action_for(q0, obs["achieved_goal"].astype(float))  # stay put
    hand = expert.hand
    np.testing.assert_allclose(hand.ctrl_center, sim.unwrapped.model.actuator_ctrlrange.mean(1))
    hand.set_qpos(q0)
    predicted = hand.fingertips()[1] @ hand.S

    def run(action_late: np.ndarray) -> np.ndarray:
        sim.reset(seed=0)
        for t in range(30):
            obs = sim.step(hold if t < 10 else action_late)[0]
        return obs["achieved_goal"].astype(float)

    base = run(hold)
    dz = 0.03
    for k in (0, 4, 6, 15, 19):
        nudged = hold.copy()
        nudged[k] += dz / hand.ctrl_half[k]
        moved = run(np.clip(nudged, -1, 1)) - base
        expected = predicted[:, k] * dz
        cosine = moved @ expected / (np.linalg.norm(moved) * np.linalg.norm(expected))
        assert cosine > 0.95, (k, cosine)
        assert 0.7 < np.linalg.norm(moved) / np.linalg.norm(expected) < 1.3, k
