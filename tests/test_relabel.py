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


@pytest.mark.parametrize(
    "mix", [{"current": 0.2, "future": 0.8}, {"current": 0.2, "geometric": 0.5, "random": 0.3}]
)
def test_runs_under_torch_compile_without_graph_breaks(mix):
    data, start, lengths = make_dataset()
    relabel = make_relabel(data, start, lengths, strategy=mix)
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


# --------------------------------------------------------------------------- geometric (OGBench)

GEOMETRIC = STRATEGIES.index("geometric")


def _truncated_geometric_pmf(discount: float, horizon: int) -> torch.Tensor:
    """P(offset = m), m = 1..horizon, for min(k, horizon) with k ~ Geometric(1 - discount)."""
    m = torch.arange(1, horizon + 1, dtype=torch.float64)
    pmf = (1 - discount) * discount ** (m - 1)
    pmf[-1] = discount ** (horizon - 1)  # P(k >= horizon): the clipped tail
    return pmf


def test_geometric_is_appended_so_older_indices_stay():
    assert STRATEGIES[:5] == ("current", "future", "final", "episode", "random")
    assert GEOMETRIC == 5


@pytest.mark.parametrize("discount", [0.5, 0.9, 0.99])
def test_geometric_offsets_follow_the_truncated_geometric_law(discount):
    lengths = [60, 7, 1]
    start = torch.tensor([0, 60, 67])
    n_rows = sum(lengths)
    relabel = HindsightRelabel(
        next_achieved_goal=torch.arange(float(n_rows))[:, None],
        episode_start=start,
        episode_length=torch.tensor(lengths),
        initial_observation=torch.zeros(3, 1),
        initial_achieved_goal=torch.zeros(3, 1),
        reward_fn=reward_fn,
        success_fn=success_fn,
        strategy="geometric",
        geometric_discount=discount,
        generator=torch.Generator().manual_seed(1),
    )
    n = 200_000
    # (episode, step) -> horizon T - t: long, clipped hard, and a one-step episode
    for e, t in ((0, 0), (0, 52), (1, 3), (2, 0)):
        horizon = lengths[e] - t
        _, source, offset = relabel.draw(torch.full((n,), e), torch.full((n,), t))
        assert (source == GEOMETRIC).all()
        assert offset.min() >= 1 and offset.max() <= horizon
        freq = torch.bincount(offset, minlength=horizon + 1)[1:].double() / n
        pmf = _truncated_geometric_pmf(discount, horizon)
        tol = 5 * (pmf * (1 - pmf) / n).sqrt() + 1e-4
        assert ((freq - pmf).abs() <= tol).all(), (e, t, (freq - pmf).abs().max())


def test_geometric_goals_are_the_achieved_goals_at_the_offset():
    data, start, lengths = make_dataset()
    batch = data.repeat(60)
    relabel = make_relabel(
        data,
        start,
        lengths,
        strategy={"current": 0.2, "geometric": 0.5, "random": 0.3},
        geometric_discount=0.6,
    )
    out = relabel(batch.clone())
    _common_checks(out)
    next_ag = data["next", "achieved_goal"]
    seen_clip = 0
    for i in range(out.shape[0]):  # brute force, one sample at a time
        e, t = int(out["episode"][i]), int(out["step"][i])
        source, offset = int(out["goal_source"][i]), int(out["goal_offset"][i])
        if source != GEOMETRIC:
            assert offset == -1
            continue
        T_e = int(lengths[e])
        assert 1 <= offset <= T_e - t
        seen_clip += offset == T_e - t
        expected = next_ag[int(start[e]) + t + offset - 1]  # ag_{t + offset}
        assert torch.equal(out["desired_goal"][i], expected)
    assert seen_clip > 0
    freq = torch.bincount(out["goal_source"], minlength=len(STRATEGIES)).double() / out.shape[0]
    assert abs(freq[GEOMETRIC] - 0.5) < 5 * (0.25 / out.shape[0]) ** 0.5


def test_geometric_offsets_clip_at_the_episode_end():
    out, lengths = relabeled(strategy="geometric", geometric_discount=0.999)
    _common_checks(out)
    ep, achieved_at = _goal_parts(out)
    T = lengths[out["episode"]]
    assert torch.equal(ep, out["episode"])
    assert torch.equal(out["goal_offset"], achieved_at - out["step"])
    assert (out["goal_offset"] <= T - out["step"]).all()
    # with gamma = 0.999 almost every offset passes the end: nearly all goals are the final one
    assert (achieved_at == T).double().mean() > 0.98
    last = out["step"] == T - 1
    assert (out["goal_offset"][last] == 1).all()


@pytest.mark.parametrize("discount", [0.0, 1.0, -0.5, 1.5, float("nan")])
def test_bad_geometric_discount_is_refused(discount):
    data, start, lengths = make_dataset()
    with pytest.raises(ValueError, match="geometric_discount"):
        make_relabel(data, start, lengths, strategy="geometric", geometric_discount=discount)


# draws of HindsightRelabel before "geometric" existed (seed 3, every row of make_dataset once)
_GOLDEN_MIX = {"current": 0.1, "future": 0.3, "final": 0.2, "episode": 0.2, "random": 0.2}
_GOLDEN = {
    "row": [3, 1, 4, 3, 4, 5, 8, 10, 12, 2, 12, 11, 12, 15, 14, 15, 17, 0, 5, 10],
    "source": [0, 1, 1, 0, 2, 0, 3, 3, 2, 4, 2, 3, 1, 2, 0, 2, 1, 4, 4, 4],
    "offset": [-1, 1, 3, -1, 1, -1, 3, 4, 5, -1, 3, 1, 1, 3, -1, 1, 2, -1, -1, -1],
}


def test_sources_other_than_geometric_draw_what_they_drew_before():
    data, start, lengths = make_dataset()
    relabel = make_relabel(data, start, lengths, strategy=_GOLDEN_MIX, geometric_discount=0.3)
    relabel.generator.manual_seed(3)
    row, source, offset = relabel.draw(data["episode"], data["step"])
    assert row.tolist() == _GOLDEN["row"]
    assert source.tolist() == _GOLDEN["source"]
    assert offset.tolist() == _GOLDEN["offset"]
    # exactly two uniforms of the batch's shape were consumed
    ref = torch.Generator().manual_seed(3)
    torch.rand(data.shape, generator=ref), torch.rand(data.shape, generator=ref)
    assert torch.equal(relabel.generator.get_state(), ref.get_state())
    # an explicit zero for "geometric" is the same mixture, with the same draws
    batch = data.repeat(30)
    plain = make_relabel(data, start, lengths, strategy=_GOLDEN_MIX)(batch.clone())
    zero = make_relabel(data, start, lengths, strategy={**_GOLDEN_MIX, "geometric": 0.0})
    assert (zero(batch.clone()) == plain).all()


def test_geometric_draws_its_uniform_after_the_others():
    data, start, lengths = make_dataset()
    relabel = make_relabel(data, start, lengths, strategy={"future": 0.5, "geometric": 0.5})
    _, source, offset = relabel.draw(data["episode"], data["step"])
    ref = torch.Generator().manual_seed(0)
    u_source, u_pos, u_geo = (torch.rand(data.shape, generator=ref) for _ in range(3))
    assert torch.equal(source, torch.where(u_source < 0.5, 1, GEOMETRIC))
    t, T = data["step"], lengths[data["episode"]]
    k = torch.floor(torch.log1p(-u_geo) / torch.log(torch.tensor(0.99))).long() + 1
    geo = source == GEOMETRIC
    assert torch.equal(offset[geo], torch.minimum(k, T - t)[geo])
    future = torch.minimum(t + (u_pos * (T - t)).long(), T - 1) + 1 - t
    assert torch.equal(offset[~geo], future[~geo])
    assert torch.equal(relabel.generator.get_state(), ref.get_state())


# --------------------------------------------------------------------------- buffers, replay buffers


def test_index_tensors_are_non_persistent_buffers():
    data, start, lengths = make_dataset()
    relabel = make_relabel(data, start, lengths, strategy="future")
    names = {
        "next_achieved_goal",
        "episode_start",
        "episode_length",
        "initial_observation",
        "initial_achieved_goal",
        "_cum_probs",
    }
    assert names <= dict(relabel.named_buffers()).keys()
    assert not names & relabel.state_dict().keys()  # the dataset is not copied into checkpoints
    moved = relabel.to("meta")
    assert all(b.device.type == "meta" for _, b in moved.named_buffers())
    relabel.set_index(start, lengths, data["observation"][start], data["achieved_goal"][start])
    assert relabel.episode_start.device.type == "meta"  # set_index keeps the buffers' device


def test_from_replay_buffer_relabels_on_the_storage():
    from toy_tasks import toy_task

    task = toy_task("_RelabelToy", obs=3, goal=2, act=1, steps=7)
    data, start, lengths = make_dataset()
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=256)
    rb.extend(data)
    relabel = HindsightRelabel.from_replay_buffer(
        rb, task, strategy={"geometric": 0.6, "random": 0.4}, geometric_discount=0.8
    )
    storage_column = rb.storage._storage.get(("next", "achieved_goal"))
    assert relabel.next_achieved_goal.data_ptr() == storage_column.data_ptr()  # no copy
    assert relabel.next_achieved_goal.device == storage_column.device
    assert torch.equal(relabel.episode_start, start) and torch.equal(
        relabel.episode_length, lengths
    )
    assert relabel._num_rows == data.shape[0]  # the filled rows, not the capacity
    rb.append_transform(relabel)
    batch = rb.sample()
    ep, achieved_at = _goal_parts(batch)
    geo = batch["goal_source"] == GEOMETRIC
    assert torch.equal(ep[geo], batch["episode"][geo])
    assert torch.equal(achieved_at[geo] - batch["step"][geo], batch["goal_offset"][geo])
    assert (ep[~geo] < len(LENGTHS)).all()  # random goals come from filled rows only
    # the storage itself works too; a layout that is not whole ordered episodes is refused
    assert torch.equal(
        HindsightRelabel.from_replay_buffer(rb.storage, task).episode_length, lengths
    )
    shuffled = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    shuffled.extend(data[torch.randperm(data.shape[0], generator=torch.Generator().manual_seed(0))])
    with pytest.raises(ValueError, match="whole episodes"):
        HindsightRelabel.from_replay_buffer(shuffled, task)
    with pytest.raises(ValueError, match="empty"):
        HindsightRelabel.from_replay_buffer(
            TensorDictReplayBuffer(storage=LazyTensorStorage(4)), task
        )
