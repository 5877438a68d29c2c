"""gymnasium-robotics tasks: key contract, goal functions vs the simulator, seeding."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_gofar.envs import available_tasks, check_goal_env, get_task, make_env
from torchrl_gofar.envs.gym_robotics import RAW_FACTORIES, SPECS

TASKS = list(SPECS)
THRESHOLDS = {name: spec[4] for name, spec in SPECS.items()}


@pytest.fixture(scope="module")
def sims():
    """One raw gymnasium env per task (reset once), for the simulator's own rules."""
    envs = {}
    for name in TASKS:
        env = RAW_FACTORIES[name]()
        env.reset(seed=0)
        envs[name] = env
    yield envs
    for env in envs.values():
        env.close()


def _sim_reward(sim, ag: np.ndarray, g: np.ndarray) -> np.ndarray:
    return np.asarray(sim.unwrapped.compute_reward(ag, g, None), dtype=np.float32)


def _sim_success(sim, ag: np.ndarray, g: np.ndarray) -> np.ndarray:
    return np.asarray(sim.unwrapped._is_success(ag, g)).astype(bool)


def _check_fns(task, sim, ag: np.ndarray, g: np.ndarray) -> None:
    reward = task.reward_fn(torch.from_numpy(ag), torch.from_numpy(g))
    success = task.success_fn(torch.from_numpy(ag), torch.from_numpy(g))
    assert reward.dtype == torch.float32 and success.dtype == torch.bool
    np.testing.assert_array_equal(reward.numpy(), _sim_reward(sim, ag, g))
    np.testing.assert_array_equal(success.numpy(), _sim_success(sim, ag, g))
    distance = task.distance_fn(torch.from_numpy(ag), torch.from_numpy(g)).numpy()
    np.testing.assert_allclose(distance, np.linalg.norm(ag - g, axis=-1), rtol=1e-12)


# --------------------------------------------------------------------------- metadata


@pytest.mark.parametrize("name", TASKS)
def test_task_metadata_matches_simulator(name, sims):
    task = get_task(name)
    env_id, obs_dim, goal_dim, action_dim, threshold, _ = SPECS[name]
    sim = sims[name]
    assert name in available_tasks()
    assert (task.obs_dim, task.goal_dim, task.action_dim) == (obs_dim, goal_dim, action_dim)
    space = sim.observation_space
    assert space["observation"].shape == (obs_dim,)
    assert space["achieved_goal"].shape == space["desired_goal"].shape == (goal_dim,)
    assert sim.action_space.shape == (action_dim,)
    # actions are bounded in [-1, 1] (and the simulator clips to that box).
    assert np.all(sim.action_space.low == -1.0) and np.all(sim.action_space.high == 1.0)
    # the thresholds we use are the simulator's own, with sparse rewards.
    assert sim.unwrapped.distance_threshold == threshold
    assert sim.unwrapped.reward_type == "sparse"
    assert sim.spec.id == env_id and sim.spec.max_episode_steps == task.max_steps == 50
    assert task.return_offset == 1.0
    assert env_id in task.source and "gymnasium-robotics" in task.source
    assert task.notes


# --------------------------------------------------------------------------- contract


@pytest.mark.parametrize("name", TASKS)
@pytest.mark.parametrize("num_envs", [1, 2])
def test_contract(name, num_envs):
    task = get_task(name)
    env = make_env(name, num_envs=num_envs, seed=0)
    try:
        td = check_goal_env(env, task, steps=4)
        low, high = env.action_spec.space.low, env.action_spec.space.high
        assert torch.all(low == -1) and torch.all(high == 1)
        assert not td.get(("next", "terminated")).any()
    finally:
        env.close()


def test_truncation_and_env_kwargs():
    env = make_env("FetchReach", seed=0)
    td = env.rollout(55, break_when_any_done=False)
    truncated = td.get(("next", "truncated")).squeeze(-1)
    assert truncated.nonzero().flatten().tolist() == [49]
    assert torch.equal(td.get(("next", "done")), td.get(("next", "truncated")))
    assert not td.get(("next", "terminated")).any()
    # kwargs reach gymnasium.make
    short = make_env("FetchReach", seed=0, max_episode_steps=5)
    td = short.rollout(12, break_when_any_done=False)
    assert td.get(("next", "truncated")).squeeze(-1).nonzero().flatten().tolist() == [4, 9]
    env.close()
    short.close()


@pytest.mark.parametrize("name", TASKS)
def test_values_are_the_simulators_cast_to_float32(name):
    raw = RAW_FACTORIES[name]()
    env = get_task(name).make()
    obs, _ = raw.reset(seed=21)
    td = env.reset(seed=21)
    action = np.linspace(-1, 1, raw.action_space.shape[0], dtype=np.float32)
    next_obs, reward, terminated, truncated, info = raw.step(action)
    td.set("action", torch.from_numpy(action))
    nxt = env.step(td).get("next")
    for key in ("observation", "achieved_goal", "desired_goal"):
        np.testing.assert_array_equal(td.get(key).numpy(), obs[key].astype(np.float32))
        np.testing.assert_array_equal(nxt.get(key).numpy(), next_obs[key].astype(np.float32))
    assert nxt.get("reward").item() == reward
    assert nxt.get("is_success").item() == bool(info["is_success"])
    assert nxt.get("terminated").item() == terminated and nxt.get("truncated").item() == truncated
    raw.close()
    env.close()


# --------------------------------------------------------------------------- goal functions


@pytest.mark.parametrize("name", TASKS)
def test_goal_fns_match_simulator_on_random_batches(name, sims):
    task = get_task(name)
    thr = THRESHOLDS[name]
    rng = np.random.default_rng(123)
    n, dim = 4096, task.goal_dim
    g = rng.uniform(0.2, 1.6, size=(n, dim))
    direction = rng.normal(size=(n, dim))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    radius = rng.uniform(0.0, 3.0 * thr, size=(n, 1))  # both sides of the threshold
    ag = g + radius * direction
    _check_fns(task, sims[name], ag, g)
    sim_reward = _sim_reward(sims[name], ag, g)
    assert (sim_reward == 0).any() and (sim_reward == -1).any()
    # also on single (unbatched) goals, as the simulator's step() sees them
    for i in range(8):
        _check_fns(task, sims[name], ag[i], g[i])


@pytest.mark.parametrize("name", TASKS)
def test_goal_fns_at_threshold(name, sims):
    """d == thr exactly: reward 0 but no success; one ulp either side flips one of them."""
    task = get_task(name)
    thr = THRESHOLDS[name]
    sim = sims[name]
    rng = np.random.default_rng(7)
    dim = task.goal_dim
    below, above = np.nextafter(thr, 0.0), np.nextafter(thr, 1.0)
    rows = {"exact": [], "below": [], "above": []}
    for axis in range(dim):
        for sign in (1.0, -1.0):
            for kind, r in (("exact", thr), ("below", below), ("above", above)):
                for base in (0.0, -sign * r / 2):  # g_axis = 0, or +-r/2 on either side
                    g = rng.uniform(0.2, 1.6, size=dim)
                    g[axis] = base
                    ag = g.copy()
                    ag[axis] = base + sign * r
                    rows[kind].append((ag, g))
    for kind, pairs in rows.items():
        ag = np.stack([p[0] for p in pairs])
        g = np.stack([p[1] for p in pairs])
        d = np.linalg.norm(ag - g, axis=-1)
        expected_d = {"exact": thr, "below": below, "above": above}[kind]
        assert np.all(d == expected_d), kind  # the construction is exact in float64
        _check_fns(task, sim, ag, g)
        reward = task.reward_fn(torch.from_numpy(ag), torch.from_numpy(g))
        success = task.success_fn(torch.from_numpy(ag), torch.from_numpy(g))
        if kind == "exact":  # the asymmetry: no penalty, yet not a success
            assert torch.all(reward == 0) and not success.any()
        elif kind == "below":
            assert torch.all(reward == 0) and success.all()
        else:
            assert torch.all(reward == -1) and not success.any()
        for i in range(0, len(ag), 7):  # unbatched, as in step()
            _check_fns(task, sim, ag[i], g[i])


def _exact_threshold_pairs(dim: int, thr: float, n: int, seed: int):
    """Pairs in random directions whose float64 numpy distance is exactly ``thr``."""
    rng = np.random.default_rng(seed)
    g = rng.uniform(0.2, 1.6, size=(n, dim))
    u = rng.normal(size=(n, dim))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    ag = g + thr * u
    for _ in range(200):
        d = np.linalg.norm(ag - g, axis=-1)
        off = d != thr
        if not off.any():
            break
        rows = np.nonzero(off)[0]
        cols = rng.integers(dim, size=rows.size)
        away = ag[rows, cols] > g[rows, cols]  # nudging this coordinate away grows d
        grow = d[rows] < thr
        target = np.where(away == grow, np.inf, -np.inf)
        ag[rows, cols] = np.nextafter(ag[rows, cols], target)
    keep = np.linalg.norm(ag - g, axis=-1) == thr
    return ag[keep], g[keep]


@pytest.mark.parametrize("name", ["FetchReach", "HandReach"])
def test_goal_fns_at_threshold_general_direction(name, sims):
    task = get_task(name)
    ag, g = _exact_threshold_pairs(task.goal_dim, THRESHOLDS[name], 2000, seed=1)
    assert len(ag) > 500
    _check_fns(task, sims[name], ag, g)


# --------------------------------------------------------------------------- rollouts


def _reach_policy(td):
    """A P-controller for FetchReach so that both reward values occur."""
    delta = td.get("desired_goal") - td.get("achieved_goal")
    action = torch.zeros(*delta.shape[:-1], 4)
    action[..., :3] = (10.0 * delta).clamp(-1, 1)
    td.set("action", action)
    return td


@pytest.mark.parametrize("name", TASKS)
def test_rollout_reward_and_success_match_fns(name):
    task = get_task(name)
    thr = THRESHOLDS[name]
    env = make_env(name, num_envs=2, seed=5)
    policy = _reach_policy if name == "FetchReach" else None
    td = env.rollout(60, policy, break_when_any_done=False)  # crosses an episode end
    env.close()
    ag = td.get(("next", "achieved_goal"))
    g = td.get("desired_goal")
    # the goal stays fixed within an episode and "next" carries it on
    assert torch.equal(td.get(("next", "desired_goal"))[:, :49], g[:, :49])
    reward = td.get(("next", "reward")).squeeze(-1)
    success = td.get(("next", "is_success")).squeeze(-1)
    d64 = torch.linalg.vector_norm(ag.double() - g.double(), dim=-1)
    clear = (d64 - thr).abs() > 1e-6  # float32 goals: skip the razor's edge
    assert clear.float().mean() > 0.99
    torch.testing.assert_close(reward[clear], task.reward_fn(ag, g)[clear], rtol=0, atol=0)
    assert torch.equal(success[clear], task.success_fn(ag, g)[clear])
    assert not (success & (reward != 0)).any()  # success implies no penalty
    if name == "FetchReach":
        assert success.any() and (~success).any()


# --------------------------------------------------------------------------- seeding


def _replay(env, actions):
    steps = iter(actions)

    def policy(td):
        td.set("action", next(steps).clone())
        return td

    return env.rollout(len(actions), policy, break_when_any_done=False)


@pytest.mark.parametrize("name", TASKS)
def test_seeding(name):
    task = get_task(name)
    gen = torch.Generator().manual_seed(0)
    actions = torch.rand(8, task.action_dim, generator=gen) * 2 - 1
    first = _replay(make_env(name, seed=11), actions)
    again = _replay(task.make(seed=11), actions)  # the builder's own seed argument
    assert (first == again).all()
    other = make_env(name, seed=12).reset()
    assert not torch.equal(other.get("desired_goal"), first.get("desired_goal")[0])


def test_batched_seeding_gives_copies_distinct_seeds():
    # TorchRL's batched set_seed seeds copy 0 with `seed` and copy i+1 with
    # seed_generator(seed of copy i) (not seed + i, as registry.make_env's
    # docstring says).
    from torchrl._utils import seed_generator

    batched = make_env("FetchPush", num_envs=2, seed=3).reset()
    copy0 = make_env("FetchPush", seed=3).reset()
    copy1 = make_env("FetchPush", seed=seed_generator(3)).reset()
    assert torch.equal(batched.get("desired_goal")[0], copy0.get("desired_goal"))
    assert torch.equal(batched.get("desired_goal")[1], copy1.get("desired_goal"))
    assert not torch.equal(batched.get("desired_goal")[0], batched.get("desired_goal")[1])


# --------------------------------------------------------------------------- registry


def test_unknown_task_lists_valid_ones():
    with pytest.raises(ValueError, match="Valid tasks") as info:
        make_env("FetchReacher")
    for name in TASKS:
        assert name in str(info.value)
    with pytest.raises(ValueError, match="Did you mean 'FetchReach'"):
        get_task("fetchreach")


def test_raw_factories():
    for name, factory in RAW_FACTORIES.items():
        if name in SPECS:
            env = factory()
            assert env.spec.id == SPECS[name][0]
            env.close()
