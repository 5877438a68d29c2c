"""D'ClawTurn re-creation: model, contract, task distribution, physics, signals, seeding."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_gofar.envs import check_goal_env, get_task, make_env
from torchrl_gofar.envs import dclaw as D

TASK = get_task("DClawTurn")


@pytest.fixture(scope="module")
def raw_env():
    env = D.DClawTurnEnv()
    yield env
    env.close()


def test_mjcf_loads_with_9_claw_joints_and_a_valve_hinge():
    model = mujoco.MjModel.from_xml_path(str(D.ASSET_PATH))
    assert model.njnt == 10 and model.nq == 10 and model.nu == 9
    hinge = mujoco.mjtJoint.mjJNT_HINGE
    claw = [model.joint(name) for name in D.CLAW_JOINTS]
    assert all(int(j.type[0]) == hinge for j in claw)
    # one position actuator per claw joint, in the action order, over the joint range
    actuated = [int(model.actuator_trnid[i, 0]) for i in range(model.nu)]
    assert actuated == [j.id for j in claw]
    np.testing.assert_allclose(model.actuator_ctrlrange, D.JOINT_RANGES, atol=1e-6)
    np.testing.assert_allclose(model.jnt_range[actuated], D.JOINT_RANGES, atol=1e-6)
    assert np.all(model.actuator_gainprm[:, 0] > 0)  # position servos (kp)
    valve = model.joint(D.VALVE_JOINT)
    assert int(valve.type[0]) == hinge
    np.testing.assert_allclose(valve.axis, [0, 0, 1])
    assert float(valve.damping[0]) > 0
    assert valve.id not in actuated
    # only primitives: no meshes, no textures beyond the builtin checker
    assert model.nmesh == 0


def test_policy_kinematics_match_the_model():
    model = mujoco.MjModel.from_xml_path(str(D.ASSET_PATH))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    q = rng.uniform(D.JOINT_RANGES[:, 0], D.JOINT_RANGES[:, 1], size=(4, 9))
    for row in q:
        data.qpos[:9] = row
        mujoco.mj_forward(model, data)
        u, t, z = D._claw_fk(torch.as_tensor(row).reshape(3, 3))
        for i, phi in enumerate(D.FINGER_ANGLES):
            x = u[i] * math.cos(phi) - t[i] * math.sin(phi)
            y = u[i] * math.sin(phi) + t[i] * math.cos(phi)
            np.testing.assert_allclose([x, y, z[i]], data.site_xpos[i], atol=1e-6)
    # the inverse kinematics inverts the forward kinematics
    rho = torch.tensor([0.055, 0.09, 0.07], dtype=torch.float64)
    psi = torch.tensor([-1.2, 0.4, 1.4], dtype=torch.float64)
    z = torch.tensor([0.06, 0.085, 0.07], dtype=torch.float64)
    u, t, zz = D._claw_fk(D._claw_ik(rho, psi, z))
    torch.testing.assert_close(torch.hypot(u, t), rho)
    torch.testing.assert_close(torch.atan2(t, u), psi)
    torch.testing.assert_close(zz, z)


@pytest.mark.parametrize("num_envs", [1, 2])
def test_make_env_honours_the_contract(num_envs):
    env = make_env("DClawTurn", num_envs=num_envs, seed=0)
    try:
        td = check_goal_env(env, TASK)
    finally:
        env.close()
    assert TASK.obs_dim == 21 and TASK.goal_dim == 2 and TASK.action_dim == 9
    assert TASK.max_steps == 80 and TASK.return_offset == 1.0
    # goals are unit (cos, sin) pairs; reward is {-1, 0}
    norms = torch.linalg.vector_norm(td["next", "achieved_goal"], dim=-1)
    torch.testing.assert_close(norms, torch.ones_like(norms))
    assert set(td["next", "reward"].unique().tolist()) <= {-1.0, 0.0}


def test_reset_distribution(raw_env):
    init, target = [], []
    for seed in range(300):
        obs, info = raw_env.reset(seed=seed)
        init.append(info["valve_angle"])
        target.append(info["target_angle"])
        theta = math.atan2(obs["achieved_goal"][1], obs["achieved_goal"][0])
        assert abs(theta - info["valve_angle"]) < 1e-6
        goal = math.atan2(obs["desired_goal"][1], obs["desired_goal"][0])
        assert abs(goal - info["target_angle"]) < 1e-6
        np.testing.assert_allclose(obs["observation"][:9], D.RESET_POSE, atol=1e-6)
    init, target = np.array(init), np.array(target)
    assert init.min() >= -math.pi / 3 and init.max() <= math.pi / 3
    assert target.min() >= -2 * math.pi / 3 and target.max() <= 2 * math.pi / 3
    # spread over the whole ranges (uniform: 300 draws come within 0.1 of the ends)
    assert init.min() < -math.pi / 3 + 0.1 and init.max() > math.pi / 3 - 0.1
    assert target.min() < -2 * math.pi / 3 + 0.1 and target.max() > 2 * math.pi / 3 - 0.1


def _finger0_action(env, rho, psi, z):
    q = D._claw_ik(torch.tensor(rho), torch.tensor(psi), torch.tensor(z)).numpy()
    ctrl = D.RESET_POSE.copy()
    ctrl[:3] = q
    return env.ctrl_to_action(ctrl)


def test_valve_turns_when_pushed_and_stays_put_alone(raw_env):
    theta0 = D.FINGER_ANGLES[0]  # a prong right under finger 0
    raw_env.reset(seed=0, options={"valve_angle": theta0, "target_angle": 0.0})
    # over (beyond the prong ends), then down behind the prong: no contact yet
    for rho, psi, z in [(0.09, -0.5, 0.085), (0.055, -0.5, 0.06)]:
        for _ in range(3):
            raw_env.step(_finger0_action(raw_env, rho, psi, z))
    assert abs(raw_env.valve_angle - theta0) < 1e-3
    # swing finger 0 through the prong: the valve turns the same way
    for _ in range(5):
        raw_env.step(_finger0_action(raw_env, 0.055, 0.9, 0.06))
    assert raw_env.valve_angle - theta0 > 0.5

    # with the claw holding its reset pose, nothing touches the valve: it stays put
    obs, info = raw_env.reset(seed=1)
    hold = obs["observation"][12:21].copy()  # previous action = the reset pose
    for _ in range(80):
        obs, *_ = raw_env.step(hold)
    assert raw_env.valve_angle == info["valve_angle"]
    assert obs["observation"][11] == 0.0  # valve velocity


def test_scripted_policy_reaches_the_goal():
    env = make_env("DClawTurn", num_envs=2, seed=0)
    try:
        td = env.rollout(80, policy=D.DClawScriptedPolicy(), break_when_any_done=False)
    finally:
        env.close()
    success = td["next", "is_success"].squeeze(-1)
    assert success[:, -1].all()  # both seeds end at the goal
    final = TASK.distance_fn(td["next", "achieved_goal"][:, -1], td["next", "desired_goal"][:, -1])
    assert (final <= 0.1).all()
    # the rollout's signals are the task's functions of the next achieved goal and the goal
    ag, g = td["next", "achieved_goal"], td["desired_goal"]
    assert torch.equal(td["next", "reward"].squeeze(-1), TASK.reward_fn(ag, g))
    assert torch.equal(success, TASK.success_fn(ag, g))
    assert torch.equal(td["next", "desired_goal"], g)
    # tensor in, tensor out
    obs = td["observation"][:, :3]
    action = D.dclaw_scripted_policy(obs, td["desired_goal"][:, :3])
    assert action.shape == (2, 3, 9) and action.dtype == torch.float32
    assert action.abs().max() <= 1.0
    torch.testing.assert_close(action, td["action"][:, :3])


def _around_threshold(center: float, sign: int):
    """Goals whose float64 angle error sweeps 129 ulps around 0.1."""
    steps = torch.arange(-64, 65, dtype=torch.float64) * 2.0**-56  # ulp(0.1) = 2**-56
    theta = center + sign * (0.1 + steps)
    achieved = torch.stack([theta.cos(), theta.sin()], -1)
    desired = torch.tensor([math.cos(center), math.sin(center)], dtype=torch.float64)
    return achieved, desired.expand_as(achieved)


@pytest.mark.parametrize(("center", "sign"), [(0.0, 1), (0.0, -1), (0.3, 1)])
def test_success_fires_exactly_at_the_threshold(center, sign):
    achieved, desired = _around_threshold(center, sign)
    d = TASK.distance_fn(achieved, desired)
    assert d.dtype == torch.float64
    exact = d == 0.1
    assert exact.any()  # some error computes to exactly 0.1 ...
    success = TASK.success_fn(achieved, desired)
    assert success[exact].all()  # ... and that is a success (inclusive)
    assert torch.equal(success, d <= 0.1)
    assert (~success[d > 0.1]).all() and (d > 0.1).any()
    reward = TASK.reward_fn(achieved, desired)
    assert reward.dtype == torch.float32
    assert torch.equal(reward, success.float() - 1.0)


def test_goal_fns_do_not_depend_on_the_batch_shape():
    # the env evaluates one pair per step, relabeling evaluates whole batches
    gen = torch.Generator().manual_seed(0)
    target = torch.rand(2000, generator=gen, dtype=torch.float64) * 4 - 2
    noise = (torch.rand(2000, generator=gen, dtype=torch.float64) - 0.5) * 1e-6
    theta = target + torch.where(torch.arange(2000) % 2 == 0, 0.1, -0.1) + noise
    ag = torch.stack([theta.cos(), theta.sin()], -1).float()
    g = torch.stack([target.cos(), target.sin()], -1).float()
    batched = TASK.distance_fn(ag, g)
    assert batched.dtype == torch.float32
    single = torch.stack([TASK.distance_fn(a, b) for a, b in zip(ag, g, strict=True)])
    assert torch.equal(batched, single)
    success = TASK.success_fn(ag, g)
    assert 0.3 < success.float().mean() < 0.7  # the pairs straddle the threshold
    assert torch.equal(
        success, torch.stack([TASK.success_fn(a, b) for a, b in zip(ag, g, strict=True)])
    )


def test_env_success_matches_success_fn_near_the_threshold(raw_env):
    target = 0.3
    hold = None
    for offset in [0.1 - 1e-5, 0.1 - 1e-6, 0.1, 0.1 + 1e-6, 0.1 + 1e-5, -0.1 - 1e-6, -0.1 + 1e-6]:
        obs, info = raw_env.reset(
            seed=0, options={"valve_angle": target + offset, "target_angle": target}
        )
        hold = obs["observation"][12:21].copy()
        obs, reward, terminated, truncated, info = raw_env.step(hold)  # nothing moves
        ag = torch.from_numpy(obs["achieved_goal"])
        g = torch.from_numpy(obs["desired_goal"])
        assert info["is_success"] == bool(TASK.success_fn(ag, g))
        assert reward == float(TASK.reward_fn(ag, g))
        assert info["angle_error"] == float(TASK.distance_fn(ag, g))
        if abs(abs(offset) - 0.1) >= 1e-6:  # clear of float32 rounding of cos/sin
            assert info["is_success"] == (abs(offset) <= 0.1)
        assert not terminated and not truncated


def test_seeding_reproduces_an_episode_and_truncates_at_80():
    rollouts = []
    for _ in range(2):
        env = make_env("DClawTurn", seed=123)
        torch.manual_seed(0)
        rollouts.append(env.rollout(200, break_when_any_done=True))  # random actions
        env.close()
    a, b = rollouts
    assert a.batch_size == (80,)
    assert (a == b).all()
    assert not a["next", "terminated"].any()
    assert a["next", "truncated"][-1].item() and not a["next", "truncated"][:-1].any()
    assert torch.equal(a["next", "done"], a["next", "truncated"])
    # a different seed gives a different episode
    env = make_env("DClawTurn", seed=124)
    td = env.reset()
    env.close()
    assert not torch.equal(td["desired_goal"], a[0]["desired_goal"])


def test_scripted_policy_on_a_tensordict_batch_and_noise():
    env = D.DClawTurnEnv()
    obs, _ = env.reset(seed=5)
    td = TensorDict(
        {
            "observation": torch.from_numpy(obs["observation"]).expand(4, 21),
            "desired_goal": torch.from_numpy(obs["desired_goal"]).expand(4, 2),
        },
        batch_size=[4],
    )
    out = D.dclaw_scripted_policy(td.clone())
    assert out["action"].shape == (4, 9)
    assert (out["action"] == out["action"][0]).all()
    gen = torch.Generator().manual_seed(0)
    noisy = D.dclaw_scripted_policy(td.clone(), noise_std=0.3, generator=gen)["action"]
    assert noisy.abs().max() <= 1.0 and not torch.equal(noisy, out["action"])
    with pytest.raises(ValueError, match="desired_goal"):
        D.dclaw_scripted_policy(td["observation"])


def test_raw_factory_and_gym_id():
    import gymnasium

    env = D.RAW_FACTORIES["DClawTurn"]()
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs) and "is_success" in info
    env.close()
    env = gymnasium.make(D.GYM_ID)
    obs, _ = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert reward in (-1.0, 0.0) and not terminated
    env.close()
