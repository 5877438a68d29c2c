"""DDPG+HER (offline), IQL and CQL builders on a relabeled goal-conditioned batch."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor, TanhNormal
from torchrl.objectives import CQLLoss, DDPGLoss, IQLLoss, SoftUpdate

from torchrl_gofar.data.relabel import HindsightRelabel
from torchrl_gofar.objectives import (
    DDPG_HER_RELABEL_RATIO,
    make_cql_loss,
    make_ddpg_her_loss,
    make_iql_loss,
)
from torchrl_gofar.objectives.ddpg_her import ClampedTD0Estimator, HERDDPGLoss

OBS, GOAL, ACT = 3, 2, 2


class Cat(nn.Module):
    def __init__(self, n_in: int, n_out: int, tanh: bool = False):
        super().__init__()
        self.lin = nn.Sequential(nn.Linear(n_in, 16), nn.ReLU(), nn.Linear(16, n_out))
        self.tanh = tanh

    def forward(self, *xs):
        out = self.lin(torch.cat(xs, -1))
        return out.tanh() if self.tanh else out


class ParamCat(Cat):
    """``Cat`` followed by ``NormalParamExtractor`` (loc, scale)."""

    def __init__(self, n_in: int, n_out: int):
        super().__init__(n_in, n_out)
        self.extract = NormalParamExtractor()

    def forward(self, *xs):
        return self.extract(super().forward(*xs))


def relabeled_batch(n: int = 16, seed: int = 0) -> TensorDict:
    """A batch of a 4-episode x 5-step dataset, relabeled with future goals (ratio 0.5)."""
    g = torch.Generator().manual_seed(seed)
    episodes, steps = 4, 5
    rows = episodes * steps
    next_ag = torch.randn(rows, GOAL, generator=g)
    relabel = HindsightRelabel(
        next_achieved_goal=next_ag,
        episode_start=torch.arange(episodes) * steps,
        episode_length=torch.full((episodes,), steps),
        initial_observation=torch.randn(episodes, OBS, generator=g),
        initial_achieved_goal=torch.randn(episodes, GOAL, generator=g),
        reward_fn=lambda ag, goal: -((ag - goal).norm(dim=-1) > 0.5).float(),
        success_fn=lambda ag, goal: (ag - goal).norm(dim=-1) <= 0.5,
        strategy="future",
        relabel_ratio=DDPG_HER_RELABEL_RATIO,
        generator=torch.Generator().manual_seed(seed),
    )
    row = torch.randint(0, rows, (n,), generator=g)
    batch = TensorDict(
        {
            "episode": row // steps,
            "step": row % steps,
            "observation": torch.randn(n, OBS, generator=g),
            "desired_goal": torch.randn(n, GOAL, generator=g),
            "action": torch.rand(n, ACT, generator=g) * 2 - 1,
            "next": {
                "observation": torch.randn(n, OBS, generator=g),
                "achieved_goal": next_ag[row],
                "reward": torch.zeros(n, 1),
                "done": torch.zeros(n, 1, dtype=torch.bool),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        [n],
    )
    return relabel(batch)


def det_actor():
    return TensorDictModule(
        Cat(OBS + GOAL, ACT, tanh=True), ["observation", "desired_goal"], ["action"]
    )


def prob_actor():
    module = TensorDictModule(
        ParamCat(OBS + GOAL, 2 * ACT),
        ["observation", "desired_goal"],
        ["loc", "scale"],
    )
    return ProbabilisticActor(
        module, in_keys=["loc", "scale"], distribution_class=TanhNormal, return_log_prob=False
    )


def qvalue():
    return TensorDictModule(
        Cat(OBS + GOAL + ACT, 1), ["observation", "desired_goal", "action"], ["state_action_value"]
    )


def value():
    return TensorDictModule(Cat(OBS + GOAL, 1), ["observation", "desired_goal"], ["state_value"])


def grads(loss, value_):
    loss.zero_grad(set_to_none=True)
    value_.backward(retain_graph=True)
    return {n for n, p in loss.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0}


def test_relabeled_batch_has_goal_keys():
    batch = relabeled_batch()
    assert ("next", "desired_goal") in batch.keys(True)
    assert set(batch["goal_source"].tolist()) <= {0, 1}
    torch.testing.assert_close(batch["desired_goal"], batch["next", "desired_goal"])


# --------------------------------------------------------------------------- DDPG + HER


def test_ddpg_her_is_torchrl_ddpg_with_clamped_target():
    torch.manual_seed(0)
    loss = make_ddpg_her_loss(det_actor(), qvalue(), gamma=0.98)
    assert isinstance(loss, HERDDPGLoss) and isinstance(loss, DDPGLoss)
    est = loss.value_estimator
    assert isinstance(est, ClampedTD0Estimator)
    assert (est.clamp_min, est.clamp_max) == pytest.approx((-50.0, 0.0))
    assert float(est.gamma) == pytest.approx(0.98)
    assert make_ddpg_her_loss(det_actor(), qvalue(), gamma=0.9).target_clamp == pytest.approx(
        (-10.0, 0.0)
    )
    assert make_ddpg_her_loss(det_actor(), qvalue(), target_clamp=None).target_clamp is None
    with pytest.raises(ValueError):
        make_ddpg_her_loss(det_actor(), qvalue(), target_clamp="nope")


def test_ddpg_her_runs_on_relabeled_batch_gradients_and_targets():
    torch.manual_seed(0)
    loss = make_ddpg_her_loss(det_actor(), qvalue())
    batch = relabeled_batch()
    out = loss(batch)
    assert {"loss_actor", "loss_value", "loss_action_l2"} <= set(out.keys())
    critic = grads(loss, out["loss_value"])
    assert critic and all(n.startswith("value_network_params") for n in critic)
    actor = grads(loss, out["loss_actor"] + out["loss_action_l2"])
    assert actor and all(n.startswith("actor_network_params") for n in actor)
    # targets are untouched by the optimiser, moved by SoftUpdate
    updater = SoftUpdate(loss, tau=0.5)
    before = loss.target_value_network_params.clone()
    optim = torch.optim.Adam(loss.parameters(), lr=0.1)
    loss.zero_grad()
    out = loss(batch)
    (out["loss_value"] + out["loss_actor"]).backward()
    optim.step()
    assert (loss.target_value_network_params == before).all()
    updater.step()
    assert not (loss.target_value_network_params == before).all()
    # positive rewards: the clamped TD target never exceeds 0
    batch["next", "reward"] = torch.full_like(batch["next", "reward"], 10.0)
    with torch.no_grad():
        out = loss(batch)
    assert out["target_value_max"] <= 0
    plain = make_ddpg_her_loss(det_actor(), qvalue(), target_clamp=None)
    with torch.no_grad():
        assert plain(batch)["target_value_max"] > 5


# --------------------------------------------------------------------------- IQL / CQL


def _check_groups(loss, total, groups):
    names = grads(loss, total)
    for group in groups:
        assert any(n.startswith(group) for n in names), f"no gradient reaches {group}"
    assert not any(n.startswith("target_") for n in names)


def test_iql_on_relabeled_goal_batch():
    torch.manual_seed(0)
    loss = make_iql_loss(prob_actor(), qvalue(), value())
    assert isinstance(loss, IQLLoss)
    assert float(loss.value_estimator.gamma) == pytest.approx(0.98)
    assert float(loss.expectile) == pytest.approx(0.7)
    out = loss(relabeled_batch())
    losses = [k for k in out.keys() if k.startswith("loss_")]
    assert set(losses) == {"loss_actor", "loss_qvalue", "loss_value"}
    total = sum(out[k] for k in losses)
    assert torch.isfinite(total)
    _check_groups(
        loss, total, ["actor_network_params", "qvalue_network_params", "value_network_params"]
    )
    # goal-conditioned: the value depends on the goal
    batch = relabeled_batch()
    moved = batch.clone()
    moved["next", "desired_goal"] = moved["next", "desired_goal"] + 3.0
    moved["desired_goal"] = moved["desired_goal"] + 3.0
    with torch.no_grad():
        assert not torch.allclose(loss(batch)["loss_value"], loss(moved)["loss_value"])


def test_cql_on_relabeled_goal_batch():
    torch.manual_seed(0)
    loss = make_cql_loss(prob_actor(), qvalue(), target_entropy=-float(ACT), num_random=4)
    assert isinstance(loss, CQLLoss)
    assert float(loss.value_estimator.gamma) == pytest.approx(0.98)
    out = loss(relabeled_batch())
    losses = [k for k in out.keys() if k.startswith("loss_")]
    assert {"loss_actor", "loss_qvalue", "loss_cql", "loss_alpha"} <= set(losses)
    total = sum(out[k] for k in losses)
    assert torch.isfinite(total)
    _check_groups(loss, total, ["actor_network_params", "qvalue_network_params"])


def test_builders_reject_deterministic_actor():
    with pytest.raises(TypeError, match="probabilistic"):
        make_iql_loss(det_actor(), qvalue(), value())
    with pytest.raises(TypeError, match="probabilistic"):
        make_cql_loss(det_actor(), qvalue())


def test_iql_missing_next_keys_raise():
    loss = make_iql_loss(prob_actor(), qvalue(), value())
    batch = relabeled_batch()
    del batch["next", "desired_goal"]
    with pytest.raises(KeyError):
        loss(batch)


def test_ddpg_her_reduction_and_complete_out_keys():
    import copy

    td = relabeled_batch(8)
    actor, critic = det_actor(), qvalue()
    per = make_ddpg_her_loss(copy.deepcopy(actor), copy.deepcopy(critic), reduction="none")(
        td.clone()
    )
    mean = make_ddpg_her_loss(copy.deepcopy(actor), copy.deepcopy(critic))(td.clone())
    for key in ("loss_actor", "loss_value", "loss_action_l2"):
        assert per[key].shape == (8,), key
        torch.testing.assert_close(per[key].mean(), mean[key])
    loss = make_ddpg_her_loss(copy.deepcopy(actor), copy.deepcopy(critic))
    assert "loss_action_l2" in loss.out_keys
    assert set(loss.out_keys) <= set(loss(td.clone()).keys())
