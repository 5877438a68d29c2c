"""HindsightRelabel on a hand-built dataset whose goals reveal where they came from."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_gofar.data.relabel import STRATEGIES, HindsightRelabel

LENGTHS = [5, 1, 7, 3, 4]
REPEAT = 400  # samples per dataset row


def reward_fn(ag, g):
    return -(torch.linalg.vector_norm(ag - g, dim=-1) > 0.5).float()


def success_fn(ag, g):
    return torch.linalg.vector_norm(ag - g, dim=-1) < 0.5


def make_dataset():
    """Rows of each episode in order; next achieved goal of (e, t) is [e, t + 1]."""
    episode = torch.cat([torch.full((n,), e) for e, n in enumerate(LENGTHS)])
    step = torch.cat([torch.arange(n) for n in LENGTHS])
    lengths = torch.tensor(LENGTHS)
    start = torch.cumsum(lengths, 0) - lengths
    n = episode.numel()
    ag_next = torch.stack([episode, step + 1], -1).float()
    ag = torch.stack([episode, step], -1).float()
    data = TensorDict(
        {
            "episode": episode,
            "step": step,
            "observation": torch.stack([episode, step, -step], -1).float(),
            "achieved_goal": ag,
            "desired_goal": torch.full((n, 2), 99.0),
            "action": torch.zeros(n, 1),
            "next": {
                "achieved_goal": ag_next,
                "desired_goal": torch.full((n, 2), 99.0),
                "observation": torch.zeros(n, 3),
                "reward": -torch.ones(n, 1),
                "done": (step == lengths[episode] - 1)[:, None],
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
                "truncated": (step == lengths[episode] - 1)[:, None],
                "is_success": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        [n],
    )
    return data, start, lengths


def make_relabel(data, start, lengths, **kwargs):
    return HindsightRelabel(
        next_achieved_goal=data["next", "achieved_goal"],
        episode_start=start,
        episode_length=lengths,
        initial_observation=data["observation"][start],
        initial_achieved_goal=data["achieved_goal"][start],
        reward_fn=reward_fn,
        success_fn=success_fn,
        generator=torch.Generator().manual_seed(0),
        **kwargs,
    )


def relabeled(**kwargs):
    data, start, lengths = make_dataset()
    batch = data.repeat(REPEAT)  # every row REPEAT times
    out = make_relabel(data, start, lengths, **kwargs)(batch.clone())
    return out, lengths


def _goal_parts(out):
    goal = out["desired_goal"]
    return goal[:, 0].long(), goal[:, 1].long()  # (episode, step achieved at)


def _common_checks(out):
    torch.testing.assert_close(out["next", "desired_goal"], out["desired_goal"])
    torch.testing.assert_close(
        out["next", "reward"].squeeze(-1),
        reward_fn(out["next", "achieved_goal"], out["desired_goal"]),
    )
    assert torch.equal(
        out["next", "is_success"].squeeze(-1),
        success_fn(out["next", "achieved_goal"], out["desired_goal"]),
    )
    # the initial state is the episode's first, with the new goal
    assert torch.equal(out["initial", "observation"][:, 0].long(), out["episode"])
    assert (out["initial", "observation"][:, 1] == 0).all()
    assert torch.equal(out["initial", "achieved_goal"][:, 1], torch.zeros(out.shape[0]))
    torch.testing.assert_close(out["initial", "desired_goal"], out["desired_goal"])


def test_future_goals_come_from_the_rest_of_the_episode():
    out, lengths = relabeled(strategy="future")
    _common_checks(out)
    ep, achieved_at = _goal_parts(out)
    t, T = out["step"], lengths[out["episode"]]
    assert torch.equal(ep, out["episode"]), "a goal crossed an episode boundary"
    assert ((achieved_at >= t + 1) & (achieved_at <= T)).all()
    assert torch.equal(out["goal_offset"], achieved_at - t)
    assert (out["goal_source"] == STRATEGIES.index("future")).all()
    # every admissible future step is drawn, roughly uniformly
    for e, n in enumerate(LENGTHS):
        sel = (out["episode"] == e) & (t == 0)
        counts = torch.bincount(achieved_at[sel], minlength=n + 1)[1:]
        assert (counts > 0).all()
        expected = REPEAT / n
        assert ((counts - expected).abs() < 5 * expected**0.5 + 1).all(), counts


def test_final_goal_is_the_last_achieved_goal():
    out, lengths = relabeled(strategy="final")
    _common_checks(out)
    ep, achieved_at = _goal_parts(out)
    T = lengths[out["episode"]]
    assert torch.equal(ep, out["episode"])
    assert torch.equal(achieved_at, T)
    assert torch.equal(out["goal_offset"], T - out["step"])


def test_episode_goals_cover_the_whole_episode():
    out, lengths = relabeled(strategy="episode")
    _common_checks(out)
    ep, achieved_at = _goal_parts(out)
    T = lengths[out["episode"]]
    assert torch.equal(ep, out["episode"])
    assert ((achieved_at >= 1) & (achieved_at <= T)).all()
    assert torch.equal(out["goal_offset"], achieved_at - out["step"])
    last = out["step"] == T - 1
    assert (out["goal_offset"][last] <= 0).any()  # past goals are possible


def test_random_goals_are_uniform_over_the_dataset():
    out, _ = relabeled(strategy="random")
    _common_checks(out)
    ep, achieved_at = _goal_parts(out)
    starts = torch.cumsum(torch.tensor(LENGTHS), 0) - torch.tensor(LENGTHS)
    row = starts[ep] + achieved_at - 1
    counts = torch.bincount(row, minlength=sum(LENGTHS)).double()
    expected = out.shape[0] / sum(LENGTHS)
    assert ((counts - expected).abs() < 5 * expected**0.5).all()
    assert (out["goal_offset"] == -1).all()


@pytest.mark.parametrize("ratio", [0.0, 0.3, 1.0])
def test_relabel_ratio(ratio):
    out, _ = relabeled(strategy="future", relabel_ratio=ratio)
    _common_checks(out)
    kept = out["goal_source"] == STRATEGIES.index("current")
    n = kept.numel()
    frac = 1 - kept.double().mean()
    assert abs(frac - ratio) <= 5 * (ratio * (1 - ratio) / n) ** 0.5 + 1e-12
    assert (out["desired_goal"][kept] == 99.0).all()
    assert (out["goal_offset"][kept] == -1).all()


def test_mixture_of_sources():
    mix = {"current": 0.2, "future": 0.5, "random": 0.3}
    out, _ = relabeled(strategy=mix)
    _common_checks(out)
    freq = torch.bincount(out["goal_source"], minlength=len(STRATEGIES)).double() / out.shape[0]
    n = out.shape[0]
    for name, p in mix.items():
        assert abs(freq[STRATEGIES.index(name)] - p) < 5 * (p * (1 - p) / n) ** 0.5
    assert freq[STRATEGIES.index("final")] == 0 and freq[STRATEGIES.index("episode")] == 0


def test_terminate_on_success_and_rewards():
    out, _ = relabeled(strategy="future", terminate_on_success=True)
    success = out["next", "is_success"]
    assert torch.equal(out["next", "terminated"], success)
    assert torch.equal(out["next", "done"], success | out["next", "truncated"])
    # goals achieved at the very next state give reward 0 and success
    nxt = out["goal_offset"] == 1
    assert (out["next", "reward"][nxt] == 0).all() and success[nxt].all()


def test_as_a_replay_buffer_transform():
    data, start, lengths = make_dataset()
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(data.shape[0]), batch_size=64)
    rb.extend(data)
    rb.append_transform(make_relabel(data, start, lengths, strategy="future"))
    batch = rb.sample()
    ep, achieved_at = _goal_parts(batch)
    assert torch.equal(ep, batch["episode"])
    assert ((achieved_at > batch["step"]) & (achieved_at <= lengths[batch["episode"]])).all()
    assert "index" in batch.keys()


def test_bad_configurations_are_refused():
    data, start, lengths = make_dataset()
    with pytest.raises(ValueError, match="strategy"):
        make_relabel(data, start, lengths, strategy="past")
    with pytest.raises(ValueError, match="relabel_ratio"):
        make_relabel(data, start, lengths, relabel_ratio=1.5)
    with pytest.raises(ValueError, match="sum to 1"):
        make_relabel(data, start, lengths, strategy={"future": 0.5, "random": 0.2})
    with pytest.raises(ValueError, match="not both"):
        make_relabel(data, start, lengths, strategy={"future": 1.0}, relabel_ratio=0.5)
    relabel = make_relabel(data, start, lengths)
    with pytest.raises(KeyError, match="episode"):
        relabel(data.exclude("episode"))


def test_runs_under_torch_compile_without_graph_breaks():
    data, start, lengths = make_dataset()
    relabel = make_relabel(data, start, lengths, strategy={"current": 0.2, "future": 0.8})
    relabel.generator = None  # generators are not traceable

    def sample_goals(episode, step, goal, next_ag):
        td = TensorDict(
            {
                "episode": episode,
                "step": step,
                "desired_goal": goal,
                "next": {"achieved_goal": next_ag},
            },
            batch_size=episode.shape,
        )
        out = relabel(td)
        return out["desired_goal"], out["goal_offset"], out["next", "reward"]

    compiled = torch.compile(sample_goals, fullgraph=True, backend="eager")
    batch = data.repeat(20)
    goal, offset, reward = compiled(
        batch["episode"], batch["step"], batch["desired_goal"], batch["next", "achieved_goal"]
    )
    relabeled_rows = offset >= 0
    assert torch.equal(goal[relabeled_rows, 0].long(), batch["episode"][relabeled_rows])
    assert torch.equal(
        goal[relabeled_rows, 1].long() - batch["step"][relabeled_rows], offset[relabeled_rows]
    )
    torch.testing.assert_close(reward.squeeze(-1), reward_fn(batch["next", "achieved_goal"], goal))
