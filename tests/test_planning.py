"""Goal planning (appendix G.4): the goal-space view, the planner and the hierarchical policy."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from torchrl_gofar.data import EpisodicDataset
from torchrl_gofar.data.goal_space import goal_space_view
from torchrl_gofar.envs import get_task, make_env
from torchrl_gofar.evaluation import evaluate
from torchrl_gofar.planning import GoalPlanner, HierarchicalPolicy, plan_quality, train_planner

STEP = 0.05  # PointMass's largest move per step


def point_mass_data(episodes: int = 300, seed: int = 0, steps: int = 50) -> EpisodicDataset:
    """Episodes heading for a new random waypoint every 15 steps, with action noise."""
    gen = torch.Generator().manual_seed(seed)
    pos = torch.rand(episodes, 2, generator=gen) * 2 - 1
    goal = torch.rand(episodes, 2, generator=gen) * 2 - 1
    obs, nxt, act = [], [], []
    for t in range(steps):  # time steps of all episodes at once
        if t % 15 == 0:
            way = torch.rand(episodes, 2, generator=gen) * 2 - 1
        a = ((way - pos) / STEP).clamp(-1, 1) + 0.3 * torch.randn(episodes, 2, generator=gen)
        a = a.clamp(-1, 1)
        new = (pos + STEP * a).clamp(-1, 1)
        obs.append(pos)
        nxt.append(new)
        act.append(a)
        pos = new

    def flat(xs):
        return torch.stack(xs, 1).reshape(-1, 2)

    o, n = flat(obs), flat(nxt)
    return EpisodicDataset.from_transitions(
        observation=o,
        next_observation=n,
        achieved_goal=o,
        next_achieved_goal=n,
        desired_goal=goal.repeat_interleave(steps, 0),
        action=flat(act),
        episode_length=[steps] * episodes,
        task="PointMass",
    )


class ReachNearby(TensorDictModuleBase):
    """A low level that only reaches nearby goals: full speed within ``reach``, else still."""

    in_keys = ["observation", "desired_goal"]
    out_keys = ["action"]

    def __init__(self, reach: float = 0.3) -> None:
        super().__init__()
        self.reach = reach
        self.seen: list[torch.Tensor] = []

    def forward(self, td):
        self.seen.append(td["desired_goal"].clone())
        diff = td["desired_goal"] - td["observation"]
        near = diff.norm(dim=-1, keepdim=True) < self.reach
        td["action"] = torch.where(near, (diff / STEP).clamp(-1, 1), torch.zeros_like(diff))
        return td


class CountingPlanner(GoalPlanner):
    """Subgoal i = goal + i * (0.01, 0): known values; counts plan() calls."""

    def __init__(self, k: int = 3) -> None:
        super().__init__(torch.nn.Identity(), torch.ones(2), k)
        self.calls = 0

    def next_subgoal(self, goal, final_goal, max_step=None):
        return goal + torch.tensor([0.01, 0.0])

    def plan(self, start, final_goal, num_subgoals, max_step=None):
        self.calls += 1
        return super().plan(start, final_goal, num_subgoals, max_step)


@pytest.fixture(scope="module")
def data():
    return point_mass_data()


@pytest.fixture(scope="module")
def trained(data):
    planner, history = train_planner(
        data,
        k=5,
        updates=400,
        batch_size=256,
        params={"hidden": [64, 64]},
        eval_every=400,
        progress=False,
        seed=0,
    )
    return planner, history


# ---------------------------------------------------------------- goal-space view


def _two_episodes():
    lengths = [7, 4]
    n = sum(lengths)
    ag = torch.arange(n + 2, dtype=torch.float32)[:, None].repeat(1, 2) * 0.01
    # episode 0: goals 0..7 (rows 0-6), episode 1: goals 8..12 (rows 7-10)
    rows0, rows1 = torch.arange(0, 7), torch.arange(8, 12)
    now = torch.cat([ag[rows0], ag[rows1]])
    nxt = torch.cat([ag[rows0 + 1], ag[rows1 + 1]])
    return EpisodicDataset.from_transitions(
        observation=now,
        next_observation=nxt,
        achieved_goal=now,
        next_achieved_goal=nxt,
        desired_goal=torch.full((n, 2), 0.5),
        action=torch.zeros(n, 2),
        episode_length=lengths,
        task="PointMass",
    )


def test_goal_space_view_targets_are_k_steps_ahead_clamped_at_the_episode_end():
    source = _two_episodes()
    view = goal_space_view(source, k=3, scale=1.0)
    d = view.dataset
    assert d.task.name == "PointMass@goals"
    assert (d.obs_dim, d.goal_dim, d.action_dim) == (2, 2, 2)
    assert d.num_transitions == source.num_transitions
    assert torch.equal(d.episode_start, source.episode_start)
    assert torch.equal(d.data["step"], source.data["step"])
    # episode 0: g_t = 0.01 t, L = 7; episode 1: g_t = 0.01 (8 + t), L = 4
    expect0 = [min(t + 3, 7) for t in range(7)]
    expect1 = [8 + min(t + 3, 4) for t in range(4)]
    target = torch.tensor(expect0 + expect1, dtype=torch.float32) * 0.01
    torch.testing.assert_close(d.data["next", "achieved_goal"][:, 0], target)
    torch.testing.assert_close(d.data["next", "observation"], d.data["next", "achieved_goal"])
    torch.testing.assert_close(d.data["observation"], source.data["achieved_goal"])
    torch.testing.assert_close(
        view.subgoal(d.data["observation"], d.data["action"]), target[:, None].expand(-1, 2)
    )
    reward = get_task("PointMass").reward_fn(
        d.data["next", "achieved_goal"], d.data["desired_goal"]
    )
    torch.testing.assert_close(d.data["next", "reward"].squeeze(-1), reward)
    assert torch.equal(d.data["next", "truncated"], source.data["next", "truncated"])


def test_goal_space_view_default_scale_and_clipping():
    source = _two_episodes()
    view = goal_space_view(source, k=3)
    # largest offset is 3 steps of 0.01 (the 99.9% quantile of |delta| per dim)
    torch.testing.assert_close(view.scale, torch.full((2,), 0.03), atol=1e-4, rtol=0)
    assert view.dataset.data["action"].abs().max() <= 1.0
    small = goal_space_view(source, k=3, scale=0.01)  # offsets beyond 1 unit are clipped
    assert torch.equal(small.dataset.data["action"].abs().max(), torch.tensor(1.0))
    torch.testing.assert_close(
        small.dataset.data["next", "achieved_goal"] - small.dataset.data["achieved_goal"],
        torch.full((11, 2), 0.01),
    )
    with pytest.raises(ValueError, match="k must be"):
        goal_space_view(source, k=0)
    with pytest.raises(ValueError, match="scale"):
        goal_space_view(source, k=2, scale=-1.0)


# ---------------------------------------------------------------- planner


def test_planner_training_moves_subgoals_towards_the_final_goal(data, trained):
    planner, history = trained
    untrained = GoalPlanner.build(goal_dim=2, k=5, scale=planner.scale, hidden=[64, 64])
    torch.manual_seed(1)
    start = torch.rand(512, 2) * 2 - 1
    final = torch.rand(512, 2) * 2 - 1
    before = plan_quality(untrained, start, final, num_subgoals=10)
    after = plan_quality(planner, start, final, num_subgoals=10)
    # measured: 0.76 -> ~1.1 untrained, -> ~0.01 after 400 updates
    assert after["last_distance"] < 0.25 * after["start_distance"]
    assert after["last_distance"] < 0.5 * before["last_distance"]
    # each step moves at most scale * sqrt(2) and goes the right way
    assert after["first_distance"] < after["start_distance"]
    assert history["update"] == [0, 400]
    assert history["last_distance"][-1] < history["last_distance"][0]


def test_max_step_caps_the_distance_between_subgoals(trained):
    planner, _ = trained
    start, final = torch.full((64, 2), -0.9), torch.full((64, 2), 0.9)
    free = planner.plan(start, final, 6)
    capped = planner.plan(start, final, 6, max_step=0.05)
    steps = torch.linalg.norm(torch.diff(torch.cat([start[:, None], capped], 1), dim=1), dim=-1)
    assert steps.max() <= 0.05 + 1e-5
    first_free = torch.linalg.norm(free[:, 0] - start, dim=-1)
    assert first_free.min() > 0.05  # the cap changed something
    # the capped step points the same way as the free one
    cos = torch.nn.functional.cosine_similarity(free[:, 0] - start, capped[:, 0] - start, dim=-1)
    assert cos.min() > 0.999
    with pytest.raises(ValueError, match="max_step"):
        planner.plan(start, final, 2, max_step=0.0)


def test_planner_save_and_load_round_trip(trained, tmp_path):
    planner, _ = trained
    path = planner.save(tmp_path / "planner.pt")
    loaded = GoalPlanner.load(path)
    start, final = torch.zeros(3, 2), torch.ones(3, 2)
    torch.testing.assert_close(loaded.plan(start, final, 4), planner.plan(start, final, 4))
    assert loaded.k == 5 and loaded.config["algorithm"] == "gofar_binary"
    (tmp_path / "bad.pt").write_bytes(b"not a planner")
    with pytest.raises(ValueError, match="not a GoalPlanner file"):
        GoalPlanner.load(tmp_path / "bad.pt")


# ---------------------------------------------------------------- hierarchical policy


def test_hierarchical_policy_holds_each_subgoal_for_its_steps_then_the_final_goal():
    planner, low = CountingPlanner(k=3), ReachNearby(reach=0.0)  # low never moves
    policy = HierarchicalPolicy(planner, low, num_subgoals=3)
    env = make_env("PointMass", seed=0)
    td = env.rollout(12, policy, break_when_any_done=False)
    start = td["achieved_goal"][0]
    final = td["desired_goal"][0]
    assert planner.calls == 1  # never re-planned (G.4)
    for t, goal in enumerate(low.seen):
        i = t // 3
        want = start + torch.tensor([0.01, 0.0]) * (i + 1) if i < 3 else final
        torch.testing.assert_close(goal, want)
        torch.testing.assert_close(td["subgoal"][t], want)
    assert td["hierarchy", "step"].flatten().tolist() == list(range(1, 13))


def test_hierarchical_policy_replans_when_asked_and_on_a_new_episode():
    planner = CountingPlanner(k=2)
    policy = HierarchicalPolicy(planner, ReachNearby(reach=0.0), num_subgoals=2, replan_every=4)
    env = make_env("PointMass", seed=0)
    td = env.rollout(10, policy, break_when_any_done=False)
    assert planner.calls == 3  # at steps 0, 4 and 8
    assert td["hierarchy", "step"].flatten().tolist() == [1, 2, 3, 4, 1, 2, 3, 4, 1, 2]
    # a batch whose goal changed (an auto-reset) gets a fresh plan, the rest keeps theirs
    planner.calls = 0
    policy = HierarchicalPolicy(planner, ReachNearby(reach=0.0), num_subgoals=2)
    batch = TensorDict(
        {
            "observation": torch.zeros(2, 2),
            "achieved_goal": torch.zeros(2, 2),
            "desired_goal": torch.ones(2, 2),
        },
        [2],
    )
    batch = policy(batch)
    batch["desired_goal"] = torch.tensor([[1.0, 1.0], [-1.0, 1.0]])
    batch["achieved_goal"] = torch.full((2, 2), 0.5)
    batch = policy(batch)
    assert planner.calls == 2
    assert batch["hierarchy", "step"].flatten().tolist() == [2, 1]
    torch.testing.assert_close(batch["hierarchy", "subgoals"][1, 0], torch.tensor([0.51, 0.5]))
    torch.testing.assert_close(batch["hierarchy", "subgoals"][0, 0], torch.tensor([0.01, 0.0]))


def test_reached_mode_moves_on_once_the_subgoal_is_achieved_or_held_too_long():
    planner = CountingPlanner()
    policy = HierarchicalPolicy(
        planner,
        ReachNearby(reach=0.0),
        num_subgoals=3,
        advance="reached",
        reach_threshold=0.005,
        max_hold=4,
    )
    td = TensorDict(
        {
            "observation": torch.zeros(2, 2),
            "achieved_goal": torch.zeros(2, 2),
            "desired_goal": torch.ones(2, 2),
        },
        [2],
    )
    td = policy(td)  # plan: subgoals (0.01, 0), (0.02, 0), (0.03, 0)
    torch.testing.assert_close(td["subgoal"], torch.tensor([[0.01, 0.0]] * 2))
    td["achieved_goal"] = torch.tensor([[0.01, 0.0], [0.0, 0.0]])  # env 0 reached g_1
    td = policy(td)
    assert td["hierarchy", "index"].flatten().tolist() == [1, 0]
    for _ in range(3):  # env 1 never gets there: after max_hold steps it moves on anyway
        td = policy(td)
    assert td["hierarchy", "index"].flatten().tolist() == [1, 1]
    assert planner.calls == 1


def test_hierarchical_policy_checks_its_arguments():
    with pytest.raises(ValueError, match="num_subgoals"):
        HierarchicalPolicy(CountingPlanner(), ReachNearby(), num_subgoals=0)
    with pytest.raises(ValueError, match="replan_every"):
        HierarchicalPolicy(CountingPlanner(), ReachNearby(), num_subgoals=2, replan_every=0)
    with pytest.raises(ValueError, match="advance"):
        HierarchicalPolicy(CountingPlanner(), ReachNearby(), num_subgoals=2, advance="soon")
    with pytest.raises(ValueError, match="max_step"):
        HierarchicalPolicy(CountingPlanner(), ReachNearby(), num_subgoals=2, max_step=-1.0)


def test_the_planner_lets_a_short_sighted_controller_reach_far_goals(trained):
    """Learning check: far goals (0.6-1.2 away), a low level that reaches 0.3."""
    planner, _ = trained
    far = {"goal_radius": (0.6, 1.2)}
    alone = evaluate(ReachNearby(), "PointMass", episodes=40, seed=0, num_envs=4, **far)
    both = evaluate(
        HierarchicalPolicy(planner, ReachNearby(), num_subgoals=8),
        "PointMass",
        episodes=40,
        seed=0,
        num_envs=4,
        **far,
    )
    # measured: 0.03 alone, 0.45 with the planner (distances 0.82 vs 0.48)
    assert both.summary()["success_rate"] >= alone.summary()["success_rate"] + 0.25
    assert both.summary()["final_distance"] < alone.summary()["final_distance"] - 0.15
