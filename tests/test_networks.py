"""The shared goal-conditioned network factory: shapes, normalisation, bounds."""

from __future__ import annotations

import doctest

import pytest
import torch
from tensordict import TensorDict
from torchrl.modules import ProbabilisticActor

import torchrl_gofar.networks as networks
from torchrl_gofar.networks import (
    InputNormalizer,
    goal_mlp,
    make_actor,
    make_qvalue,
    make_value,
    normalizers_from_dataset,
)

torch.set_num_threads(1)
OBS, GOAL, ACT, B = 5, 3, 2, 7


def _td(scale=1.0):
    return TensorDict(
        {
            "observation": scale * torch.randn(B, OBS),
            "desired_goal": scale * torch.randn(B, GOAL),
            "action": torch.rand(B, ACT) * 2 - 1,
        },
        [B],
    )


def test_docstring_examples():
    result = doctest.testmod(networks, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


def test_input_normalizer_formula_clip_and_eps():
    x = torch.tensor([[0.0, 1.0, 3.0], [2.0, 1.0, -3.0], [4.0, 1.0, 0.0]])
    norm = InputNormalizer.from_data(x, clip=5.0, eps=0.01)
    mean = x.mean(0)
    std = x.std(0, unbiased=False).clamp_min(0.01)
    torch.testing.assert_close(norm.mean, mean)
    torch.testing.assert_close(norm.std, std)
    y = torch.tensor([[1.0, 1.5, 100.0]])
    expected = ((y - mean) / std).clamp(-5, 5)
    torch.testing.assert_close(norm(y), expected)
    assert norm(y)[0, 1] == 5.0 and norm(-y)[0, 2] == -5.0  # clipped both ways
    # explicit statistics; std floored at eps
    norm2 = InputNormalizer(2, mean=torch.tensor([1.0, 0.0]), std=torch.tensor([2.0, 0.0]), clip=3)
    torch.testing.assert_close(norm2(torch.tensor([[3.0, 0.02]])), torch.tensor([[1.0, 2.0]]))
    assert norm2.std[1] == 0.01
    with pytest.raises(ValueError):
        InputNormalizer(2, mean=torch.zeros(3))


def test_running_update_matches_from_data_and_round_trips():
    x = torch.randn(50, 4) * 3 + 1
    running = InputNormalizer(4)
    for chunk in x.split(7):
        running.update(chunk)
    full = InputNormalizer.from_data(x)
    torch.testing.assert_close(running.mean, full.mean)
    torch.testing.assert_close(running.std, full.std)
    loaded = InputNormalizer(4)
    loaded.load_state_dict(full.state_dict())
    torch.testing.assert_close(loaded(x), full(x))


def test_normalizers_from_dataset():
    n = 6
    data = TensorDict(
        {
            "observation": torch.arange(n * OBS, dtype=torch.float32).reshape(n, OBS),
            "achieved_goal": torch.zeros(n, GOAL),
            "desired_goal": torch.full((n, GOAL), 4.0),
            "next": {"achieved_goal": torch.full((n, GOAL), 2.0)},
        },
        [n],
    )

    class _Dataset:
        pass

    ds = _Dataset()
    ds.data = data
    obs_norm, goal_norm = normalizers_from_dataset(ds)
    torch.testing.assert_close(obs_norm.mean, data["observation"].mean(0))
    goals = torch.cat([data["achieved_goal"], data["next", "achieved_goal"], data["desired_goal"]])
    torch.testing.assert_close(goal_norm.mean, goals.mean(0))
    torch.testing.assert_close(goal_norm.std, goals.std(0, unbiased=False))


def test_goal_mlp_defaults_and_out_activation():
    mlp = goal_mlp(8, 2)
    linears = [m for m in mlp.modules() if isinstance(m, torch.nn.Linear)]
    assert [lin.out_features for lin in linears] == [256, 256, 256, 2]  # 3x256 (public code)
    assert any(isinstance(m, torch.nn.ReLU) for m in mlp.modules())
    bounded = goal_mlp(8, 2, hidden=(4,), out_activation=torch.nn.Tanh)
    assert bounded(100 * torch.randn(3, 8)).abs().max() <= 1


def test_deterministic_actor_tanh_bound_and_normalisers():
    obs_norm = InputNormalizer.from_data(torch.randn(100, OBS) * 10)
    goal_norm = InputNormalizer.from_data(torch.randn(100, GOAL))
    actor = make_actor(
        OBS,
        GOAL,
        ACT,
        hidden=(16,),
        max_action=2.0,
        obs_normalizer=obs_norm,
        goal_normalizer=goal_norm,
    )
    assert actor.in_keys == ["observation", "desired_goal"] and actor.out_keys == ["action"]
    td = actor(_td(scale=1000.0))
    assert td["action"].shape == (B, ACT)
    assert td["action"].abs().max() <= 2.0
    # the normalisers are applied inside: same output as the bare MLP on normalised inputs
    net = actor.module
    x = _td()
    expected = 2.0 * torch.tanh(net.mlp(obs_norm(x["observation"]), goal_norm(x["desired_goal"])))
    torch.testing.assert_close(actor(x)["action"], expected)
    # normaliser statistics are buffers of the network (they travel with state_dict)
    assert "obs_normalizer.mean" in net.state_dict()


def test_probabilistic_actor():
    actor = make_actor(
        OBS, GOAL, ACT, hidden=(16,), probabilistic=True, max_action=0.5, return_log_prob=True
    )
    assert isinstance(actor, ProbabilisticActor)
    td = actor(_td())
    assert td["action"].shape == (B, ACT) and td["action"].abs().max() <= 0.5
    assert td["action_log_prob"].shape == (B,)
    assert set(td.keys()) >= {"loc", "scale"}
    assert actor.get_dist(_td()).log_prob(torch.zeros(B, ACT)).shape == (B,)


def test_qvalue_and_value_shapes_and_keys():
    q = make_qvalue(OBS, GOAL, ACT, hidden=(16, 16), max_action=2.0)
    assert q.in_keys == ["observation", "desired_goal", "action"]
    assert q(_td())["state_action_value"].shape == (B, 1)
    # the action is scaled by 1 / max_action (public code)
    x = _td()
    expected = q.module.mlp(x["observation"], x["desired_goal"], x["action"] / 2.0)
    torch.testing.assert_close(q(x)["state_action_value"], expected)
    v = make_value(OBS, GOAL, hidden=(16,), obs_key="obs", out_key="v")
    td = TensorDict({"obs": torch.randn(B, OBS), "desired_goal": torch.randn(B, GOAL)}, [B])
    assert v(td)["v"].shape == (B, 1)


def test_online_her_uses_the_factory():
    from torchrl_gofar.online import checkpoint, learner

    for module in (checkpoint, learner):
        assert module.make_goal_actor_critic is networks.make_goal_actor_critic
        assert module.GoalNormalizer is networks.GoalNormalizer
    actor, critic = networks.make_goal_actor_critic(OBS, GOAL, ACT, hidden=(8, 8))
    # checkpoint layout of the online DDPG+HER actor is unchanged
    assert sorted(actor.module.state_dict()) == [
        "mlp.0.bias",
        "mlp.0.weight",
        "mlp.2.bias",
        "mlp.2.weight",
        "mlp.4.bias",
        "mlp.4.weight",
    ]
    assert critic.in_keys == ["observation_norm", "desired_goal_norm", "action"]


def test_normalized_inputs_wraps_a_torchrl_mlp_for_any_loss():
    """A TorchRL MLP behind per-input normalisers equals normalising by hand, in a loss too."""
    from tensordict import TensorDict
    from tensordict.nn import TensorDictModule
    from torchrl.modules import MLP

    from torchrl_gofar.networks import InputNormalizer, NormalizedInputs
    from torchrl_gofar.objectives import GCSLLoss

    torch.manual_seed(0)
    obs, goal = torch.randn(16, 4) * 3 + 1, torch.randn(16, 2)
    norm = InputNormalizer.from_data(obs)
    mlp = MLP(in_features=6, out_features=2, num_cells=[8])
    net = NormalizedInputs(mlp, (norm, None))
    torch.testing.assert_close(net(obs, goal), mlp(torch.cat([norm(obs), goal], -1)))
    assert any(k.startswith("normalizers.0.") for k in net.state_dict())
    with pytest.raises(ValueError, match="one per input"):
        net(obs)
    actor = TensorDictModule(net, ["observation", "desired_goal"], ["action"])
    batch = TensorDict(
        {"observation": obs, "desired_goal": goal, "action": torch.rand(16, 2)}, [16]
    )
    GCSLLoss(actor)(batch)["loss_actor"].backward()
    assert mlp[0].weight.grad is not None and norm.mean.grad is None
