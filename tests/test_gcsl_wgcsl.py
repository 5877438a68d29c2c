"""GCSL and WGCSL losses: TorchRL conventions, hand-computed values, a chain MDP, variants."""

from __future__ import annotations

import doctest
import importlib

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.objectives import SoftUpdate

from torchrl_gofar.networks import make_actor, make_qvalue
from torchrl_gofar.objectives import (
    GCSLLoss,
    GoFARLoss,
    WGCSLLoss,
    gofar_variant,
    make_gofar_variant_loss,
)

torch.set_num_threads(1)
OBS, GOAL, ACT, B = 3, 2, 2, 6
GAMMA = 0.9


class _Linear(nn.Module):
    """``W [inputs...] + b`` with fixed, known weights."""

    def __init__(self, in_dim, out_dim, seed):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.lin = nn.Linear(in_dim, out_dim)
        with torch.no_grad():
            self.lin.weight.copy_(torch.randn(out_dim, in_dim, generator=g) * 0.3)
            self.lin.bias.copy_(torch.randn(out_dim, generator=g) * 0.3)

    def forward(self, *xs):
        return self.lin(torch.cat(xs, -1))


def _linear_actor():
    return TensorDictModule(
        _Linear(OBS + GOAL, ACT, 0), ["observation", "desired_goal"], ["action"]
    )


def _linear_q():
    return TensorDictModule(
        _Linear(OBS + GOAL + ACT, 1, 1),
        ["observation", "desired_goal", "action"],
        ["state_action_value"],
    )


def _batch(seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(B, OBS, generator=g),
            "desired_goal": torch.randn(B, GOAL, generator=g),
            "action": torch.rand(B, ACT, generator=g) * 2 - 1,
            "goal_offset": torch.tensor([-1, 0, 1, 2, 5, 3]),
            "next": {
                "observation": torch.randn(B, OBS, generator=g),
                "desired_goal": torch.randn(B, GOAL, generator=g),
                "reward": torch.tensor([[-1.0], [0.0], [-1.0], [-1.0], [0.0], [-1.0]]),
                "done": torch.zeros(B, 1, dtype=torch.bool),
                "terminated": torch.tensor([[False], [True], [False], [False], [False], [False]]),
            },
        },
        [B],
    )


def _lin(params, *xs):
    weight, bias = params["module", "lin", "weight"], params["module", "lin", "bias"]
    return torch.cat(xs, -1) @ weight.T + bias


@pytest.mark.parametrize(
    "name",
    [
        "torchrl_gofar.objectives.gcsl",
        "torchrl_gofar.objectives.wgcsl",
        "torchrl_gofar.objectives.variants",
    ],
)
def test_docstring_examples(name):
    result = doctest.testmod(
        importlib.import_module(name), optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
    )
    assert result.attempted > 0 and result.failed == 0


# --------------------------------------------------------------------------- GCSL


def test_gcsl_mse_equals_hand_formula():
    loss = GCSLLoss(_linear_actor())
    data = _batch()
    out = loss(data)
    assert list(out.keys()) == ["loss_actor"]
    pred = _lin(loss.actor_network_params, data["observation"], data["desired_goal"])
    expected = (pred - data["action"]).pow(2).sum(-1).mean()
    torch.testing.assert_close(out["loss_actor"], expected)


def test_gcsl_equals_torchrls_bc_loss_times_the_action_dim():
    """GCSL on relabelled goals is TorchRL's BCLoss (l2) summed over action dims.

    We keep GCSLLoss for what BCLoss does not give here: the public code's
    per-sample sum over action dims (BCLoss averages them), the goal keys, the
    TorchRL loss mask and a probabilistic actor's tanh-normal NLL under the
    same ``loss_actor`` name; the numbers are BCLoss's, checked here.
    """
    from torchrl.objectives import BCLoss

    data = _batch()
    gcsl = GCSLLoss(_linear_actor())(data.clone())["loss_actor"]
    bc = BCLoss(_linear_actor(), loss_function="l2")(data.clone())["loss_bc"]
    torch.testing.assert_close(gcsl, bc * ACT)
    per_sample = GCSLLoss(_linear_actor(), reduction="none")(data.clone())["loss_actor"]
    bc_none = BCLoss(_linear_actor(), loss_function="l2", reduction="none")(data.clone())
    torch.testing.assert_close(per_sample, bc_none["loss_bc"].reshape(B, ACT).sum(-1))


def test_gcsl_nll_equals_tanh_normal_log_prob():
    actor = make_actor(OBS, GOAL, ACT, hidden=(8,), probabilistic=True)
    loss = GCSLLoss(actor)
    assert loss.actor_loss_type == "nll"
    data = _batch()
    data["action"] = data["action"] * 0.9
    out = loss(data)
    params = actor(data.select("observation", "desired_goal"))
    loc, scale, a = params["loc"], params["scale"], data["action"]
    u = torch.atanh(a)
    log_prob = torch.distributions.Normal(loc, scale).log_prob(u) - torch.log1p(-a.pow(2))
    torch.testing.assert_close(out["loss_actor"], -log_prob.sum(-1).mean(), rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="probabilistic"):
        GCSLLoss(_linear_actor(), actor_loss="nll")


def test_gcsl_keys_set_keys_and_state_dict():
    loss = GCSLLoss(_linear_actor())
    assert set(loss.in_keys) == {"action", "observation", "desired_goal"}
    with pytest.raises(KeyError, match="lacks"):
        loss(_batch().exclude("action"))
    loss.set_keys(action="act")
    assert "act" in loss.in_keys
    data = _batch()
    data["act"] = data["action"]
    loss(data)["loss_actor"].backward()
    assert all(p.grad is not None for p in loss.actor_network_params.values(True, True))
    other = GCSLLoss(_linear_actor())
    with torch.no_grad():
        for p in other.parameters():
            p.add_(1.0)
    other.load_state_dict(GCSLLoss(_linear_actor()).state_dict())
    torch.testing.assert_close(
        other(_batch())["loss_actor"], GCSLLoss(_linear_actor())(_batch())["loss_actor"]
    )


# --------------------------------------------------------------------------- WGCSL


def _wgcsl(**kwargs):
    loss = WGCSLLoss(_linear_actor(), _linear_q(), **kwargs)
    loss.make_value_estimator(gamma=GAMMA)
    # make the target networks differ from the online ones, so the test sees which is used
    with torch.no_grad():
        for p in loss.target_qvalue_network_params.values(True, True):
            p.mul_(0.5).add_(0.1)
        for p in loss.target_actor_network_params.values(True, True):
            p.mul_(-1.0)
    return loss


@pytest.mark.parametrize("advantage", ["policy", "data"])
@pytest.mark.parametrize("max_weight", [10.0, 0.5])
def test_wgcsl_equals_hand_formula(advantage, max_weight):
    loss = _wgcsl(advantage=advantage, max_weight=max_weight)
    data = _batch()
    out = loss(data)
    s, g, a = data["observation"], data["desired_goal"], data["action"]
    s2, g2 = data["next", "observation"], data["next", "desired_goal"]
    pa, pq = loss.actor_network_params, loss.qvalue_network_params
    ta, tq = loss.target_actor_network_params, loss.target_qvalue_network_params
    not_term = 1.0 - data["next", "terminated"].float()
    with torch.no_grad():
        y = data["next", "reward"] + GAMMA * not_term * _lin(tq, s2, g2, _lin(ta, s2, g2))
        y = y.clamp(-1 / (1 - GAMMA), 0.0)
        q_data = _lin(pq, s, g, a)
        baseline = _lin(pq, s, g, _lin(pa, s, g)) if advantage == "policy" else q_data
        adv = (y - baseline).squeeze(-1)
        offset = torch.tensor([0, 0, 1, 2, 5, 3], dtype=torch.float32)  # -1 -> weight 1
        w = GAMMA**offset * adv.exp().clamp(0, max_weight)
    torch.testing.assert_close(out["loss_qvalue"], (q_data - y).pow(2).mean())
    expected_actor = (w * (_lin(pa, s, g) - a).pow(2).sum(-1)).mean()
    torch.testing.assert_close(out["loss_actor"], expected_actor)
    torch.testing.assert_close(out["weight_mean"], w.mean())
    torch.testing.assert_close(out["advantage_mean"], adv.mean())
    if max_weight == 0.5:
        assert (adv.exp() > 0.5).any() and (adv.exp() < 0.5).any()  # clip exercised


def test_wgcsl_target_bounds_options():
    data = _batch()
    data["next", "reward"] = torch.full((B, 1), 5.0)  # out of the {-1, 0} range
    clamped = _wgcsl()
    assert clamped.bounds() == pytest.approx((-10.0, 0.0))
    assert (clamped.td_target(data) <= 0).all()
    free = _wgcsl(target_bounds=None)
    assert (free.td_target(data) > 0).any()
    custom = _wgcsl(target_bounds=(-1.0, 0.5))
    assert custom.td_target(data).max() <= 0.5
    no_offset = _wgcsl(use_offset_weight=False)
    assert "goal_offset" not in no_offset.in_keys
    no_offset(data.exclude("goal_offset"))
    with pytest.raises(ValueError):
        WGCSLLoss(_linear_actor(), _linear_q(), advantage="bogus")


def test_wgcsl_gradients_reach_only_intended_params_and_targets_untouched():
    loss = _wgcsl()
    targets_before = [
        p.clone()
        for td in (loss.target_actor_network_params, loss.target_qvalue_network_params)
        for p in td.values(True, True)
    ]
    out = loss(_batch())
    actor_params = list(loss.actor_network_params.values(True, True))
    q_params = list(loss.qvalue_network_params.values(True, True))
    out["loss_qvalue"].backward(retain_graph=True)
    assert all(p.grad is None for p in actor_params)
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in q_params)
    loss.zero_grad()
    for p in q_params:
        p.grad = None
    out["loss_actor"].backward()
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in q_params)
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in actor_params)
    # an optimizer over loss.parameters() holds no target params and leaves them alone
    opt = torch.optim.Adam(loss.parameters(), lr=0.1)
    out = loss(_batch())
    (out["loss_qvalue"] + out["loss_actor"]).backward()
    opt.step()
    targets_after = [
        p
        for td in (loss.target_actor_network_params, loss.target_qvalue_network_params)
        for p in td.values(True, True)
    ]
    assert all(torch.equal(a, b) for a, b in zip(targets_before, targets_after, strict=True))
    # SoftUpdate moves them towards the online params
    SoftUpdate(loss, tau=0.5).step()
    assert not all(torch.equal(a, b) for a, b in zip(targets_before, targets_after, strict=True))


def test_wgcsl_keys_set_keys_and_state_dict():
    loss = _wgcsl()
    expected = {
        "action",
        "observation",
        "desired_goal",
        "goal_offset",
        ("next", "reward"),
        ("next", "done"),
        ("next", "terminated"),
        ("next", "observation"),
        ("next", "desired_goal"),
    }
    assert set(loss.in_keys) == expected
    with pytest.raises(KeyError, match="goal_offset"):
        loss(_batch().exclude("goal_offset"))
    loss.set_keys(reward="r", goal_offset="k")
    data = _batch()
    data["next", "r"] = data["next", "reward"]
    data["k"] = data["goal_offset"]
    reference = _wgcsl()(_batch())
    renamed = loss(data.exclude(("next", "reward"), "goal_offset"))
    torch.testing.assert_close(renamed["loss_qvalue"], reference["loss_qvalue"])
    # state_dict round trip, target params included
    fresh = WGCSLLoss(_linear_actor(), _linear_q())
    fresh.make_value_estimator(gamma=GAMMA)
    fresh.load_state_dict(_wgcsl().state_dict())
    torch.testing.assert_close(fresh(_batch())["loss_actor"], reference["loss_actor"])
    # terminated is optional (falls back to done)
    _wgcsl()(_batch().exclude(("next", "terminated")))


def test_wgcsl_probabilistic_actor_nll():
    actor = make_actor(OBS, GOAL, ACT, hidden=(8,), probabilistic=True)
    loss = WGCSLLoss(actor, make_qvalue(OBS, GOAL, ACT, hidden=(8,)))
    out = loss(_batch())
    assert loss.actor_loss_type == "nll" and torch.isfinite(out["loss_actor"])
    (out["loss_actor"] + out["loss_qvalue"]).backward()


# --------------------------------------------------------------------------- chain MDP

N_STATES, GOAL_STATE, T = 6, 5, 10


def _chain_step(state, action):
    move = torch.where(action[..., 0] < 0, -1, 1)
    return (state + move).clamp(0, N_STATES - 1)


def _chain_data(n_episodes=150, goals_per_step=4, seed=0):
    """Uniform-policy episodes on a 1-D chain, relabeled with "future" next-state goals."""
    g = torch.Generator().manual_seed(seed)
    start = torch.randint(0, N_STATES, (n_episodes,), generator=g)
    states = [start]
    actions = []
    for _ in range(T):
        a = torch.rand(n_episodes, 1, generator=g) * 2 - 1
        actions.append(a)
        states.append(_chain_step(states[-1], a))
    states = torch.stack(states, 1)  # [E, T+1]
    actions = torch.stack(actions, 1)  # [E, T, 1]
    t = torch.arange(T).expand(n_episodes, T)
    rows = []
    for _ in range(goals_per_step):
        # goal = achieved goal of next state j+1, j uniform in {t..T-1}; offset = j + 1 - t
        j = t + (torch.rand(n_episodes, T, generator=g) * (T - t)).long()
        goal_state = states.gather(1, j + 1)
        rows.append((t, j + 1 - t, goal_state))
    eye = torch.eye(N_STATES)
    obs, nxt, act, goal, offset = [], [], [], [], []
    for _t, off, gs in rows:
        obs.append(states[:, :-1].reshape(-1))
        nxt.append(states[:, 1:].reshape(-1))
        act.append(actions.reshape(-1, 1))
        goal.append(gs.reshape(-1))
        offset.append(off.reshape(-1))
    s, s2, gl = torch.cat(obs), torch.cat(nxt), torch.cat(goal)
    n = s.shape[0]
    reward = torch.where(s2 == gl, 0.0, -1.0)[:, None]
    return TensorDict(
        {
            "observation": eye[s],
            "desired_goal": eye[gl],
            "action": torch.cat(act),
            "goal_offset": torch.cat(offset),
            "next": {
                "observation": eye[s2],
                "desired_goal": eye[gl],
                "reward": reward,
                "done": torch.zeros(n, 1, dtype=torch.bool),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        [n],
    )


def _reaches_goal(actor):
    eye = torch.eye(N_STATES)
    reached = []
    with torch.no_grad():
        for start in range(N_STATES - 1):
            state = torch.tensor([start])
            for _ in range(2 * N_STATES):
                td = TensorDict({"observation": eye[state], "desired_goal": eye[[GOAL_STATE]]}, [1])
                state = _chain_step(state, actor(td)["action"])
                if state.item() == GOAL_STATE:
                    break
            reached.append(state.item() == GOAL_STATE)
    return reached


def _train(loss, data, steps, lr=1e-3, seed=0, updater=None):
    torch.manual_seed(seed)
    opt = torch.optim.Adam(loss.parameters(), lr=lr)
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        idx = torch.randint(0, data.shape[0], (256,), generator=g)
        out = loss(data[idx])
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        opt.zero_grad()
        total.backward()
        opt.step()
        if updater is not None:
            updater.step()
    return out


def test_wgcsl_chain_mdp_reaches_goal_from_every_state():
    data = _chain_data()
    torch.manual_seed(0)
    actor = make_actor(N_STATES, N_STATES, 1, hidden=(64, 64))
    qvalue = make_qvalue(N_STATES, N_STATES, 1, hidden=(64, 64))
    loss = WGCSLLoss(actor, qvalue)
    loss.make_value_estimator(gamma=0.9)
    _train(loss, data, steps=300, updater=SoftUpdate(loss, tau=0.05))
    assert all(_reaches_goal(actor)), _reaches_goal(actor)


def test_gcsl_chain_mdp_runs():
    """GCSL on the same data: reported, not required to succeed (its regression
    target is the mean relabeled action, not the best one)."""
    data = _chain_data()
    torch.manual_seed(0)
    actor = make_actor(N_STATES, N_STATES, 1, hidden=(64, 64))
    _train(GCSLLoss(actor), data, steps=300)
    reached = _reaches_goal(actor)
    print("GCSL chain MDP, goal reached from starts 0..4:", reached)


# --------------------------------------------------------------------------- GoFAR variants


def test_gofar_variants_are_configurations_of_one_loss():
    assert gofar_variant("gofar")["relabel"]["relabel_ratio"] == 0.0
    assert gofar_variant("gofar")["reward"] == "discriminator"
    assert gofar_variant("gofar_her")["relabel"]["relabel_ratio"] == 1.0
    binary = gofar_variant("gofar_binary")
    assert binary["reward"] == "task" and not binary["train_discriminator"]
    kl = gofar_variant("gofar_kl")
    assert kl["loss"] == {"divergence": "kl", "max_weight": 10.0}
    js = gofar_variant("gofar", divergence="js", relabel_ratio=0.5)
    assert js["loss"]["divergence"] == "js" and js["relabel"]["relabel_ratio"] == 0.5
    with pytest.raises((KeyError, ValueError)):
        gofar_variant("gofar", divergence="not_a_divergence")
    with pytest.raises(ValueError):
        gofar_variant("gofar_bogus")
    # fresh copies: editing one does not change the table
    gofar_variant("gofar")["loss"]["divergence"] = "kl"
    assert gofar_variant("gofar")["loss"]["divergence"] == "chi2_paper"
    actor = make_actor(OBS, GOAL, ACT, hidden=(8,))
    value = TensorDictModule(
        _Linear(OBS + GOAL, 1, 2), ["observation", "desired_goal"], ["state_value"]
    )
    loss = make_gofar_variant_loss(actor, value, "gofar_kl")
    assert isinstance(loss, GoFARLoss) and loss.max_weight == 10.0


def _plain_wgcsl(**kwargs):
    loss = WGCSLLoss(_linear_actor(), _linear_q(), **kwargs)
    loss.make_value_estimator(gamma=0.98)
    return loss


@pytest.mark.parametrize("make", [lambda **kw: GCSLLoss(_linear_actor(), **kw), _plain_wgcsl])
def test_reduction_and_loss_mask(make):
    td = _batch(seed=2)
    per = make(reduction="none")(td.clone())
    total = make(reduction="sum")(td.clone())
    mean = make()(td.clone())
    keys = [k for k in mean.keys() if k.startswith("loss_")]
    for key in keys:
        assert per[key].shape == (B,)
        torch.testing.assert_close(per[key].sum(), total[key])
        torch.testing.assert_close(per[key].mean(), mean[key])
    keep = torch.tensor([True, True, False, True, False, True])
    masked = td.clone()
    masked["collector", "mask"] = keep
    out = make()(masked)
    for key in keys:
        torch.testing.assert_close(out[key], per[key][keep].mean())
    with pytest.raises(ValueError, match="reduction"):
        make(reduction="max")
