"""evaluate(): the paper's metrics, on hand-built rollouts and on FetchReach."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_gofar.data import FetchReachExpert, RandomPolicy
from torchrl_gofar.envs import get_task, make_env
from torchrl_gofar.evaluation import _episode_metrics, evaluate


def test_metrics_match_hand_computation_with_early_done():
    task = get_task("FetchReach")
    gamma = 0.5
    # 2 episodes x 4 steps; the second is done after step 1 (its later steps are
    # an auto-reset episode that must not count)
    reward = torch.tensor([[-1.0, -1.0, 0.0, 0.0], [-1.0, 0.0, -1.0, -1.0]])
    done = torch.tensor([[0, 0, 0, 1], [0, 1, 0, 0]], dtype=torch.bool)
    success = reward == 0
    ag = torch.zeros(2, 4, 3)
    g = torch.zeros(2, 4, 3)
    g[0, 3] = torch.tensor([0.03, 0.0, 0.04])  # final distance 0.05
    g[1, 1] = torch.tensor([0.0, 0.01, 0.0])
    td = TensorDict(
        {
            "next": {
                "reward": reward[..., None],
                "done": done[..., None],
                "is_success": success[..., None],
                "achieved_goal": ag,
                "desired_goal": g,
            }
        },
        [2, 4],
    )
    ret, dist, succ, length = _episode_metrics(td, task, gamma)
    # sum_t gamma^t (r_t + 1) over each episode's own steps
    torch.testing.assert_close(ret, torch.tensor([0.25 + 0.125, 0.5], dtype=torch.float64))
    torch.testing.assert_close(dist, torch.tensor([0.05, 0.01], dtype=torch.float64))
    assert succ.tolist() == [True, True]
    assert length.tolist() == [4, 2]


def test_scripted_reach_succeeds_and_random_rarely_does():
    expert = evaluate(FetchReachExpert(), "FetchReach", episodes=10, seed=0)
    s = expert.summary()
    assert s["success_rate"] >= 0.9
    assert s["final_distance"] < 0.05
    assert s["discounted_return"] > 20  # at the goal for most of the 50 steps
    rand = evaluate(RandomPolicy(4), "FetchReach", episodes=10, seed=0).summary()
    assert rand["success_rate"] <= 0.3
    assert rand["final_distance"] > 2 * s["final_distance"]
    assert expert.episodes == 10 and expert.episode_length.eq(50).all()


def test_evaluation_is_deterministic_for_a_seed():
    policy = RandomPolicy(4, generator=torch.Generator().manual_seed(0))
    a = evaluate(policy, "FetchReach", episodes=3, seed=11, num_envs=2)
    policy.generator.manual_seed(0)
    b = evaluate(policy, "FetchReach", episodes=3, seed=11, num_envs=2)
    torch.testing.assert_close(a.final_distance, b.final_distance)
    torch.testing.assert_close(a.discounted_return, b.discounted_return)
    policy.generator.manual_seed(0)
    c = evaluate(policy, "FetchReach", episodes=3, seed=12, num_envs=2)
    assert not torch.allclose(a.final_distance, c.final_distance)


def test_evaluate_leaves_torch_thread_count_alone():
    """TorchRL's batched envs raise the thread count on close; evaluate() undoes it."""
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        evaluate(RandomPolicy(4), "FetchReach", episodes=2, seed=0, num_envs=2)
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_evaluate_on_a_prebuilt_env_and_errors():
    env = make_env("FetchReach", num_envs=2, seed=0)
    result = evaluate(FetchReachExpert(), env, episodes=2, seed=0)
    assert result.task == "FetchReach" and result.episodes == 2
    env.close()
    with pytest.raises(ValueError, match="episodes"):
        evaluate(FetchReachExpert(), "FetchReach", episodes=0)
    with pytest.raises(ValueError, match="Unknown task"):
        evaluate(FetchReachExpert(), "FetchReech", episodes=1)


@pytest.mark.parametrize("name", sorted(__import__("torchrl_gofar.envs").envs.available_tasks()))
def test_evaluate_runs_on_every_task(name):
    task = get_task(name)
    result = evaluate(RandomPolicy(task.action_dim), name, episodes=2, max_steps=5, num_envs=1)
    s = result.summary()
    assert result.episodes == 2
    for key in ("discounted_return", "final_distance", "success_rate"):
        assert s[key] == s[key]  # finite, not NaN
    assert 0.0 <= s["success_rate"] <= 1.0


def test_a_nan_policy_is_refused_or_warned_about():
    def nan_policy(td):
        td.set("action", torch.full((*td.batch_size, 4), float("nan")))
        return td

    with pytest.raises(ValueError, match="non-finite"):
        evaluate(nan_policy, "FetchReach", episodes=1, num_envs=1, max_steps=3)
    with pytest.warns(RuntimeWarning, match="non-finite"):
        evaluate(
            nan_policy, "FetchReach", episodes=1, num_envs=1, max_steps=3, nonfinite_actions="warn"
        )
