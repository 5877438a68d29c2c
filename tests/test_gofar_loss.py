"""GoFARLoss against hand-computed formulas, TorchRL conventions and a learning check."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import (
    NormalParamExtractor,
    ProbabilisticTensorDictModule,
    ProbabilisticTensorDictSequential,
    TensorDictModule,
)
from torch import nn
from torchrl.objectives import SoftUpdate

from torchrl_gofar.divergences import get_divergence
from torchrl_gofar.objectives import GoFARLoss

OBS, GOAL, ACT = 4, 2, 3
DEFAULT = "chi2_paper"  # GoFARLoss's default divergence
GAMMA = 0.9


class GoalCat(nn.Module):
    """Concatenate observation and goal, then apply ``net``."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, obs, goal):
        return self.net(torch.cat([obs, goal], -1))


def make_value(seed: int = 0) -> TensorDictModule:
    torch.manual_seed(seed)
    return TensorDictModule(
        GoalCat(nn.Linear(OBS + GOAL, 1)), ["observation", "desired_goal"], ["state_value"]
    )


def make_actor(seed: int = 1) -> TensorDictModule:
    torch.manual_seed(seed)
    return TensorDictModule(
        GoalCat(nn.Linear(OBS + GOAL, ACT)), ["observation", "desired_goal"], ["action"]
    )


def make_prob_actor(seed: int = 1) -> ProbabilisticTensorDictSequential:
    torch.manual_seed(seed)
    net = TensorDictModule(
        GoalCat(nn.Sequential(nn.Linear(OBS + GOAL, 2 * ACT), NormalParamExtractor())),
        ["observation", "desired_goal"],
        ["loc", "scale"],
    )
    head = ProbabilisticTensorDictModule(
        in_keys=["loc", "scale"], out_keys=["action"], distribution_class=torch.distributions.Normal
    )
    return ProbabilisticTensorDictSequential(net, head)


def make_batch(*shape: int, seed: int = 0, n_initial: int | None = None) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    init_shape = (*shape, n_initial) if n_initial is not None else shape

    def r(*s):
        return torch.randn(*s, generator=g)

    goal = r(*shape, GOAL)
    return TensorDict(
        {
            "observation": r(*shape, OBS),
            "desired_goal": goal,
            "action": torch.rand(*shape, ACT, generator=g) * 2 - 1,
            "next": {
                "observation": r(*shape, OBS),
                "desired_goal": goal,
                "reward": r(*shape, 1),
                "done": torch.rand(*shape, 1, generator=g) < 0.3,
                "terminated": torch.rand(*shape, 1, generator=g) < 0.3,
            },
            "initial": TensorDict(
                {"observation": r(*init_shape, OBS), "desired_goal": r(*init_shape, GOAL)},
                list(init_shape),
            ),
        },
        list(shape),
    )


def linear(module: TensorDictModule, obs, goal):
    """Evaluate a linear GoalCat module by hand (independent of the loss)."""
    lin = module.module.net
    return torch.cat([obs, goal], -1) @ lin.weight.T + lin.bias


def hand_losses(value, actor, td, divergence, gamma=GAMMA):
    v = linear(value, td["observation"], td["desired_goal"])
    v_next = linear(value, td["next", "observation"], td["next", "desired_goal"])
    v0 = linear(value, td["initial", "observation"], td["initial", "desired_goal"])
    not_term = (~td["next", "terminated"]).float()
    y = td["next", "reward"] + gamma * not_term * v_next - v
    div = get_divergence(divergence)
    if divergence == "kl":
        dual = torch.logsumexp(y.flatten(), 0) - torch.log(torch.tensor(float(y.numel())))
        w = torch.exp(y - dual)
    else:
        dual = div.f_star(y).mean()
        w = div.f_star_prime(y)
    loss_value = (1 - gamma) * v0.mean() + dual
    pred = linear(actor, td["observation"], td["desired_goal"])
    loss_actor = (w.detach().squeeze(-1) * ((pred - td["action"]) ** 2).sum(-1)).mean()
    return loss_value, loss_actor, w


#: Algorithm 2's settings, which the hand formulas above write out (the constructor's
#: defaults are the public code's: dual_scale 2, mean over action dims, target V)
ALGORITHM_2 = {"delay_value": False, "dual_scale": 1.0, "action_reduction": "sum"}


def make_loss(**kwargs) -> GoFARLoss:
    loss = GoFARLoss(make_actor(), make_value(), **{**ALGORITHM_2, **kwargs})
    loss.make_value_estimator(gamma=GAMMA)
    return loss


@pytest.mark.parametrize("divergence", ["chi2", "chi2_paper", "kl", "squared_hellinger"])
def test_loss_equals_hand_formula(divergence):
    loss = make_loss(divergence=divergence)
    td = make_batch(16)
    out = loss(td.clone())
    lv, la, w = hand_losses(loss.value_network, loss.actor_network, td, divergence)
    torch.testing.assert_close(out["loss_value"], lv)
    torch.testing.assert_close(out["loss_actor"], la)
    torch.testing.assert_close(out["weight_mean"], w.mean())
    torch.testing.assert_close(out["weight_zero_fraction"], (w == 0).float().mean())
    v = linear(loss.value_network, td["observation"], td["desired_goal"])
    torch.testing.assert_close(out["value_mean"], v.mean())


def test_terminated_masks_next_value():
    loss = make_loss()
    td = make_batch(32)
    td["next", "terminated"] = torch.ones_like(td["next", "terminated"])
    td2 = td.clone()
    td2["next", "observation"] = td2["next", "observation"] * 100  # must not matter
    torch.testing.assert_close(loss(td)["loss_value"], loss(td2)["loss_value"])


def test_terminated_falls_back_to_done():
    loss = make_loss()
    td = make_batch(8)
    del td["next", "terminated"]
    hand = td.clone()
    hand["next", "terminated"] = hand["next", "done"]
    lv, _, _ = hand_losses(loss.value_network, loss.actor_network, hand, DEFAULT)
    torch.testing.assert_close(loss(td)["loss_value"], lv)


def test_initial_batch_may_hold_several_states_per_transition():
    loss = make_loss()
    td = make_batch(16, n_initial=5)
    assert td["initial"].batch_size == (16, 5)
    out = loss(td.clone())
    lv, _, _ = hand_losses(loss.value_network, loss.actor_network, td, DEFAULT)
    torch.testing.assert_close(out["loss_value"], lv)


@pytest.mark.parametrize("shape", [(7,), (3, 5), (2, 3, 4)])
def test_any_batch_shape(shape):
    loss = make_loss()
    td = make_batch(*shape)
    out = loss(td.clone())
    lv, la, _ = hand_losses(loss.value_network, loss.actor_network, td, DEFAULT)
    torch.testing.assert_close(out["loss_value"], lv)
    torch.testing.assert_close(out["loss_actor"], la)


def _grads(loss_module, scalar):
    loss_module.zero_grad()
    scalar.backward(retain_graph=True)
    return {
        name: p.grad
        for name, p in loss_module.named_parameters()
        if p.grad is not None and p.grad.abs().sum() > 0
    }


def test_gradients_reach_only_intended_parameters():
    loss = make_loss()
    out = loss(make_batch(16))
    value_grads = _grads(loss, out["loss_value"])
    assert value_grads and all(n.startswith("value_network_params") for n in value_grads)
    actor_grads = _grads(loss, out["loss_actor"])
    assert actor_grads and all(n.startswith("actor_network_params") for n in actor_grads)


def test_value_gradient_flows_through_next_state_unless_delayed():
    td = make_batch(16)
    # full dual gradient: autograd of the hand formula w.r.t. the value weights
    loss = make_loss()
    (g_loss,) = torch.autograd.grad(
        loss(td.clone())["loss_value"], loss.value_network.module.net.weight
    )
    w = loss.value_network.module.net.weight
    lv, _, _ = hand_losses(loss.value_network, loss.actor_network, td, DEFAULT)
    (g_hand,) = torch.autograd.grad(lv, w)
    torch.testing.assert_close(g_loss, g_hand)

    # delayed: V(s') from detached target params -> gradient only through V(s), V(s0)
    loss_d = make_loss(delay_value=True)
    assert hasattr(loss_d, "target_value_network_params")
    w_d = loss_d.value_network.module.net.weight
    (g_delayed,) = torch.autograd.grad(loss_d(td.clone())["loss_value"], w_d)
    lin = loss_d.value_network.module.net
    tw, tb = lin.weight.detach().clone(), lin.bias.detach().clone()
    v = linear(loss_d.value_network, td["observation"], td["desired_goal"])
    v_next = torch.cat([td["next", "observation"], td["next", "desired_goal"]], -1) @ tw.T + tb
    v0 = linear(loss_d.value_network, td["initial", "observation"], td["initial", "desired_goal"])
    y = td["next", "reward"] + GAMMA * (~td["next", "terminated"]).float() * v_next - v
    lv_d = (1 - GAMMA) * v0.mean() + get_divergence(DEFAULT).f_star(y).mean()
    (g_hand_d,) = torch.autograd.grad(lv_d, w_d)
    torch.testing.assert_close(g_delayed, g_hand_d)
    assert not torch.allclose(g_delayed, g_hand)


def test_soft_update_moves_only_the_target():
    loss = make_loss(delay_value=True)
    updater = SoftUpdate(loss, tau=0.5)
    target_before = loss.target_value_network_params.clone()
    opt = torch.optim.SGD(loss.parameters(), lr=0.5)
    out = loss(make_batch(16))
    (out["loss_value"] + out["loss_actor"]).backward()
    opt.step()
    # the optimizer never touches the target
    for key, val in loss.target_value_network_params.items(True, True):
        torch.testing.assert_close(val, target_before[key])
    online = loss.value_network_params.clone()
    updater.step()
    for key, val in loss.target_value_network_params.items(True, True):
        torch.testing.assert_close(val, 0.5 * target_before[key] + 0.5 * online[key])


def test_make_value_estimator_sets_gamma():
    loss = GoFARLoss(make_actor(), make_value(), **ALGORITHM_2)
    td = make_batch(8)
    out_default = loss(td.clone())
    lv, _, _ = hand_losses(loss.value_network, loss.actor_network, td, DEFAULT, gamma=0.98)
    torch.testing.assert_close(out_default["loss_value"], lv)  # paper default 0.98
    loss.make_value_estimator(gamma=0.5)
    lv5, _, _ = hand_losses(loss.value_network, loss.actor_network, td, DEFAULT, gamma=0.5)
    torch.testing.assert_close(loss(td.clone())["loss_value"], lv5)
    from torchrl.objectives.utils import ValueEstimators

    with pytest.raises(NotImplementedError):
        loss.make_value_estimator(ValueEstimators.GAE)


def test_set_keys_and_missing_key_error():
    loss = make_loss()
    td = make_batch(8)
    td.rename_key_(("next", "reward"), ("next", "disc_reward"))
    td.rename_key_("initial", "s0")
    with pytest.raises(KeyError, match="disc_reward|reward"):
        loss(td.clone())
    loss.set_keys(reward="disc_reward", initial="s0")
    assert ("next", "disc_reward") in loss.in_keys
    assert ("s0", "observation") in loss.in_keys
    out = loss(td.clone())
    assert torch.isfinite(out["loss_value"])
    bad = make_batch(8).exclude("initial")
    with pytest.raises(KeyError, match="initial"):
        make_loss()(bad)


def test_probabilistic_actor_weighted_nll():
    actor = make_prob_actor()
    loss = GoFARLoss(actor, make_value(), **ALGORITHM_2)
    loss.make_value_estimator(gamma=GAMMA)
    assert loss.actor_loss_type == "nll"
    td = make_batch(16)
    out = loss(td.clone())
    _, _, w = hand_losses(loss.value_network, make_actor(), td, DEFAULT)
    with torch.no_grad():
        params = actor.module[0](td.select("observation", "desired_goal").clone())
    dist = torch.distributions.Normal(params["loc"], params["scale"])
    expected = -(w.squeeze(-1) * dist.log_prob(td["action"]).sum(-1)).mean()
    torch.testing.assert_close(out["loss_actor"], expected)
    with pytest.raises(ValueError, match="probabilistic"):
        GoFARLoss(make_actor(), make_value(), actor_loss="nll")


def test_max_weight_clips():
    loss = make_loss(max_weight=0.5)
    td = make_batch(64)
    td["next", "reward"] = td["next", "reward"] + 5.0  # large residuals -> weights > 0.5
    out = loss(td)
    assert out["weight_mean"] <= 0.5 + 1e-6
    with pytest.raises(ValueError):
        make_loss(max_weight=0.0)


def test_state_dict_round_trip():
    loss = make_loss(delay_value=True)
    other = GoFARLoss(
        make_actor(seed=5), make_value(seed=6), **{**ALGORITHM_2, "delay_value": True}
    )
    other.make_value_estimator(gamma=GAMMA)
    other.load_state_dict(loss.state_dict())
    td = make_batch(8)
    torch.testing.assert_close(loss(td.clone())["loss_value"], other(td.clone())["loss_value"])
    assert any(k.startswith("target_value_network_params") for k in loss.state_dict())


def test_input_is_not_modified():
    loss = make_loss()
    td = make_batch(8)
    ref = td.clone()
    loss(td)
    assert set(td.keys(True, True)) == set(ref.keys(True, True))
    assert (td == ref).all()


def test_gofar_learns_goal_directed_actions_on_a_1d_point_mass():
    """Offline data from uniformly random actions; GoFAR should steer towards the goal.

    State x in [-1, 1], goal g, action a in [-1, 1], x' = clip(x + 0.25 a).
    Reward R = 1[|x - g| < 0.1] (GoFAR (binary)). Behaviour cloning on this
    data would output ~0 actions; the f-advantage weights must favour
    actions that move towards g.
    """
    torch.manual_seed(0)
    n = 20000
    x = torch.rand(n, 1) * 2 - 1
    g = torch.rand(n, 1) * 2 - 1
    a = torch.rand(n, 1) * 2 - 1
    x_next = (x + 0.25 * a).clamp(-1, 1)
    reward = ((x - g).abs() < 0.1).float()
    x0 = torch.rand(n, 1) * 2 - 1

    def mlp(out, tanh=False):
        layers = [nn.Linear(2, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU(), nn.Linear(64, out)]
        return GoalCat(nn.Sequential(*layers, *([nn.Tanh()] if tanh else [])))

    actor = TensorDictModule(mlp(1, tanh=True), ["observation", "desired_goal"], ["action"])
    value = TensorDictModule(mlp(1), ["observation", "desired_goal"], ["state_value"])
    loss = GoFARLoss(actor, value, delay_value=True)
    loss.make_value_estimator(gamma=0.9)
    updater = SoftUpdate(loss, tau=0.05)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
    false = torch.zeros(256, 1, dtype=torch.bool)
    for _ in range(600):
        i = torch.randint(n, (256,))
        batch = TensorDict(
            {
                "observation": x[i],
                "desired_goal": g[i],
                "action": a[i],
                "next": {
                    "observation": x_next[i],
                    "desired_goal": g[i],
                    "reward": reward[i],
                    "done": false,
                    "terminated": false,
                },
                "initial": {"observation": x0[i], "desired_goal": g[i]},
            },
            [256],
        )
        out = loss(batch)
        opt.zero_grad()
        (out["loss_value"] + out["loss_actor"]).backward()
        opt.step()
        updater.step()
    # held-out states and goals at least 0.2 apart
    xs = torch.rand(2000, 1) * 2 - 1
    gs = torch.rand(2000, 1) * 2 - 1
    keep = ((xs - gs).abs() > 0.2).squeeze(-1)
    with torch.no_grad():
        act = actor(TensorDict({"observation": xs, "desired_goal": gs}, [2000]))["action"]
    right_direction = (torch.sign(act) == torch.sign(gs - xs))[keep].float().mean()
    assert right_direction > 0.9, f"only {right_direction:.2%} of actions point to the goal"
    assert act[keep].abs().mean() > 0.3  # not the ~0 of behaviour cloning


def test_dual_scale_and_action_reduction_against_hand_formula():
    """The public code's form: (1-gamma) E[V0] + E[(y+1)^2], mean over action dims."""
    loss = make_loss(dual_scale=2.0, action_reduction="mean")
    td = make_batch(16)
    out = loss(td.clone())
    v = linear(loss.value_network, td["observation"], td["desired_goal"])
    v_next = linear(loss.value_network, td["next", "observation"], td["next", "desired_goal"])
    v0 = linear(loss.value_network, td["initial", "observation"], td["initial", "desired_goal"])
    y = td["next", "reward"] + GAMMA * (~td["next", "terminated"]).float() * v_next - v
    torch.testing.assert_close(out["loss_value"], (1 - GAMMA) * v0.mean() + ((y + 1) ** 2).mean())
    pred = linear(loss.actor_network, td["observation"], td["desired_goal"])
    w = (y + 1).clamp(min=0)
    torch.testing.assert_close(out["loss_actor"], (w * (pred - td["action"]) ** 2).mean())


def test_training_diagnostics_outputs():
    loss = make_loss()
    td = make_batch(64, seed=3)
    out = loss(td.clone())
    v = linear(loss.value_network, td["observation"], td["desired_goal"])
    v_next = linear(loss.value_network, td["next", "observation"], td["next", "desired_goal"])
    y = td["next", "reward"] + GAMMA * (~td["next", "terminated"]).float() * v_next - v
    r_mean = td["next", "reward"].mean()
    torch.testing.assert_close(out["reward_mean"], r_mean)
    torch.testing.assert_close(out["value_fixed_point"], (1 + r_mean) / (1 - GAMMA))
    # numpy's linear-interpolation percentiles, an independent implementation
    import numpy as np

    q = np.percentile(y.detach().numpy().ravel(), [10, 50, 90])
    for key, expected in zip(("residual_q10", "residual_q50", "residual_q90"), q, strict=True):
        assert abs(float(out[key]) - expected) < 1e-5, key
    assert set(loss.out_keys) <= set(out.keys())
    # the quantile levels are not saved: old checkpoints still load
    assert not any("quantile" in k for k in loss.state_dict())


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"dual_scale": 0.0}, "dual_scale"),
        ({"dual_scale": float("nan")}, "dual_scale"),
        ({"action_reduction": "max"}, "action_reduction"),
    ],
)
def test_bad_options_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GoFARLoss(make_actor(), make_value(), **kwargs)


@pytest.mark.parametrize("divergence", ["chi2_paper", "squared_hellinger"])
def test_reduction_none_sum_mean_agree(divergence):
    td = make_batch(12, seed=3)
    per = make_loss(divergence=divergence, reduction="none")(td.clone())
    total = make_loss(divergence=divergence, reduction="sum")(td.clone())
    mean = make_loss(divergence=divergence)(td.clone())
    assert per["loss_value"].shape == (12,) and per["loss_actor"].shape == (12,)
    for key in ("loss_value", "loss_actor"):
        torch.testing.assert_close(per[key].sum(), total[key])
        torch.testing.assert_close(per[key].mean(), mean[key])


def test_reduction_none_is_refused_for_a_normalised_dual():
    with pytest.raises(ValueError, match="reduction='none'"):
        make_loss(divergence="kl", reduction="none")


@pytest.mark.parametrize("divergence", ["chi2_paper", "kl"])
def test_the_loss_mask_drops_transitions(divergence):
    td = make_batch(10, seed=4)
    keep = torch.tensor([True, False] * 5)
    masked = td.clone()
    masked["collector", "mask"] = keep
    # garbage in the dropped transitions must not matter (select, not multiply)
    masked["next", "reward"][~keep] = float("nan")
    loss = make_loss(divergence=divergence)
    out = loss(masked)
    subset = make_loss(divergence=divergence)(td[keep].clone())
    for key in ("loss_value", "loss_actor"):
        torch.testing.assert_close(out[key], subset[key])
    (out["loss_value"] + out["loss_actor"]).backward()
    assert all(torch.isfinite(p.grad).all() for p in loss.parameters() if p.grad is not None)
