"""ActionableModelLoss: hand-computed formula, goal chaining, TorchRL conventions, chain MDP."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.objectives import SoftUpdate

from torchrl_gofar.data.relabel import STRATEGIES
from torchrl_gofar.objectives import ActionableModelLoss

OBS, GOAL, ACT = 3, 2, 2
GAMMA = 0.9
RANDOM = STRATEGIES.index("random")


class Cat(nn.Module):
    """Concatenate the inputs, then apply ``net`` (and ``tanh`` if asked)."""

    def __init__(self, net: nn.Module, tanh: bool = False):
        super().__init__()
        self.net = net
        self.tanh = tanh

    def forward(self, *xs):
        out = self.net(torch.cat(xs, -1))
        return out.tanh() if self.tanh else out


def make_nets(seed: int = 0):
    torch.manual_seed(seed)
    actor = TensorDictModule(
        Cat(nn.Linear(OBS + GOAL, ACT), tanh=True), ["observation", "desired_goal"], ["action"]
    )
    qvalue = TensorDictModule(
        Cat(nn.Linear(OBS + GOAL + ACT, 1)),
        ["observation", "desired_goal", "action"],
        ["state_action_value"],
    )
    return actor, qvalue


def make_batch(n: int = 6, seed: int = 1, num_random: int = 4) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(n, OBS, generator=g),
            "desired_goal": torch.randn(n, GOAL, generator=g),
            "action": torch.rand(n, ACT, generator=g) * 2 - 1,
            "goal_source": torch.tensor([0, 1, RANDOM, 1, RANDOM, 0])[:n],
            "random_action": torch.rand(n, num_random, ACT, generator=g) * 2 - 1,
            "next": {
                "observation": torch.randn(n, OBS, generator=g),
                "desired_goal": torch.randn(n, GOAL, generator=g),
                "reward": -(torch.rand(n, 1, generator=g) > 0.5).float(),
                "done": torch.zeros(n, 1, dtype=torch.bool),
                "terminated": torch.tensor([[False], [False], [False], [True], [False], [False]])[
                    :n
                ],
            },
        },
        [n],
    )


def make_loss(**kwargs):
    actor, qvalue = make_nets()
    kwargs.setdefault("chain_target", "next_q")  # the paper's chaining, what these tests derive
    loss = ActionableModelLoss(actor, qvalue, **kwargs)
    loss.make_value_estimator(gamma=GAMMA)
    return loss, actor, qvalue


def _linear(module: TensorDictModule) -> nn.Linear:
    return module.module.net


def by_hand(actor, qvalue, data, *, chained=True, coeff=1.0, subtract=False):
    """The AM losses computed from the linear networks' weights (targets = copies at init)."""
    a_lin, q_lin = _linear(actor), _linear(qvalue)

    def q(obs, goal, act):
        return torch.cat([obs, goal, act], -1) @ q_lin.weight.T + q_lin.bias

    def pi(obs, goal):
        return torch.tanh(torch.cat([obs, goal], -1) @ a_lin.weight.T + a_lin.bias)

    with torch.no_grad():
        nxt = data["next"]
        next_q = q(
            nxt["observation"], nxt["desired_goal"], pi(nxt["observation"], nxt["desired_goal"])
        )
        not_term = 1.0 - nxt["terminated"].float()
        td = nxt["reward"] + GAMMA * not_term * next_q
        if chained:
            chain = (data["goal_source"] == RANDOM).unsqueeze(-1)
            td = torch.where(chain, next_q, td)
        target = td.clamp(-1 / (1 - GAMMA), 0.0)
        pred = q(data["observation"], data["desired_goal"], data["action"])
        loss_q = ((pred - target) ** 2).mean()
        rand = data["random_action"]
        n = rand.shape[1]
        obs = data["observation"].unsqueeze(1).expand(-1, n, -1)
        goal = data["desired_goal"].unsqueeze(1).expand(-1, n, -1)
        q_rand = q(obs, goal, rand).squeeze(-1)
        w = torch.softmax(q_rand, -1)
        per_state = (w * q_rand).sum(-1)
        if subtract:
            per_state = per_state - pred.squeeze(-1)
        loss_c = coeff * per_state.mean()
        loss_a = -q(
            data["observation"], data["desired_goal"], pi(data["observation"], data["desired_goal"])
        ).mean()
    return target, loss_q, loss_c, loss_a


@pytest.mark.parametrize("subtract", [False, True])
def test_losses_equal_hand_formula(subtract):
    loss, actor, qvalue = make_loss(conservative_coeff=0.7, subtract_data_q=subtract)
    data = make_batch()
    out = loss(data.clone())
    target, loss_q, loss_c, loss_a = by_hand(actor, qvalue, data, coeff=0.7, subtract=subtract)
    torch.testing.assert_close(out["loss_qvalue"], loss_q)
    torch.testing.assert_close(out["loss_conservative"], loss_c)
    torch.testing.assert_close(out["loss_actor"], loss_a)
    torch.testing.assert_close(loss.target_value(data), target)


def test_bounds_auto_from_gamma_and_explicit():
    loss, *_ = make_loss()
    assert loss.bounds() == pytest.approx((-10.0, 0.0))
    loss.make_value_estimator(gamma=0.98)
    assert loss.bounds() == pytest.approx((-50.0, 0.0))
    loss2, *_ = make_loss(target_bounds=None)
    data = make_batch()
    data["next", "reward"] = torch.full((6, 1), 100.0)
    assert (loss2.target_value(data) > 0).any()
    assert (loss.target_value(data) <= 0).all()
    with pytest.raises(ValueError):
        ActionableModelLoss(*make_nets(), target_bounds=(1.0, -1.0))


def test_goal_chaining_target_is_target_q_on_chained_rows():
    loss, actor, qvalue = make_loss()
    data = make_batch()
    fresh_target, *_ = by_hand(actor, qvalue, data, chained=False)
    # move the online networks away from their target copies: the chained
    # target must come from the *target* networks
    with torch.no_grad():
        loss.qvalue_network_params.apply(lambda p: p.data.add_(1.0))
        loss.actor_network_params.apply(lambda p: p.data.add_(1.0))
    target = loss.target_value(data)
    chain = data["goal_source"] == RANDOM
    assert chain.sum() == 2
    td_next = data["next"].select("observation", "desired_goal").clone()
    with loss.target_actor_network_params.to_module(actor):
        actor(td_next)
    with loss.target_qvalue_network_params.to_module(qvalue):
        qvalue(td_next)
    next_q = td_next["state_action_value"].clamp(-10.0, 0.0)
    torch.testing.assert_close(target[chain], next_q[chain])
    # the other rows keep the reward-based TD target r + gamma (1 - term) Q'(s', pi'(s'))
    torch.testing.assert_close(target[~chain], fresh_target[~chain])
    assert not torch.allclose(target[chain], fresh_target[chain])
    # without goal chaining (or with chain_target="td") every row is a TD row
    for kwargs in ({"goal_chaining": False}, {"chain_target": "td"}):
        other, *_ = make_loss(**kwargs)
        torch.testing.assert_close(other.target_value(data), fresh_target)
    # goal_chaining=False does not need goal_source
    no_chain, *_ = make_loss(goal_chaining=False)
    del data["goal_source"]
    out = no_chain(data)
    assert out["chain_fraction"] == 0


def test_no_chaining_matches_hand_formula():
    loss, actor, qvalue = make_loss(goal_chaining=False)
    data = make_batch()
    target, loss_q, *_ = by_hand(actor, qvalue, data, chained=False)
    torch.testing.assert_close(loss.target_value(data), target)
    torch.testing.assert_close(loss(data)["loss_qvalue"], loss_q)


def test_missing_keys_and_set_keys():
    loss, *_ = make_loss()
    data = make_batch()
    del data["goal_source"]
    with pytest.raises(KeyError, match="goal_chaining=False"):
        loss(data)
    data = make_batch()
    data["source"] = data.pop("goal_source")
    data["next", "r"] = data["next"].pop("reward")
    loss.set_keys(goal_source="source", reward="r")
    assert "source" in loss.in_keys and ("next", "r") in loss.in_keys
    out = loss(data)
    assert torch.isfinite(out["loss_qvalue"])
    assert data["td_error"].shape == (6,)


def test_random_actions_sampled_with_generator_in_bounds():
    data = make_batch()
    del data["random_action"]
    outs = []
    for _ in range(2):
        loss, *_ = make_loss(generator=torch.Generator().manual_seed(3), num_random_actions=10)
        outs.append(loss(data.clone())["loss_conservative"])
    torch.testing.assert_close(outs[0], outs[1])
    loss, *_ = make_loss(action_low=-0.5, action_high=0.25)
    rand = loss.random_actions(data, data["action"])
    assert rand.shape == (6, 10, ACT)
    assert rand.min() >= -0.5 and rand.max() <= 0.25


def _grad_names(loss, value):
    loss.zero_grad(set_to_none=True)
    value.backward(retain_graph=True)
    return {n for n, p in loss.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0}


def test_gradients_reach_only_intended_params():
    loss, *_ = make_loss()
    out = loss(make_batch())
    critic = _grad_names(loss, out["loss_qvalue"] + out["loss_conservative"])
    assert critic and all(n.startswith("qvalue_network_params") for n in critic)
    actor = _grad_names(loss, out["loss_actor"])
    assert actor and all(n.startswith("actor_network_params") for n in actor)


def test_targets_untouched_by_optimizer_then_soft_update():
    loss, *_ = make_loss()
    updater = SoftUpdate(loss, tau=0.5)
    before = loss.target_qvalue_network_params.clone()
    before_actor = loss.target_actor_network_params.clone()
    optim = torch.optim.Adam(loss.parameters(), lr=0.1)
    out = loss(make_batch())
    (out["loss_qvalue"] + out["loss_conservative"] + out["loss_actor"]).backward()
    optim.step()
    assert (loss.target_qvalue_network_params == before).all()
    assert (loss.target_actor_network_params == before_actor).all()
    assert not (loss.qvalue_network_params == before).all()
    updater.step()
    assert not (loss.target_qvalue_network_params == before).all()


def test_state_dict_roundtrip():
    loss, *_ = make_loss()
    loss.qvalue_network_params.apply(lambda p: p.data.mul_(2.0))
    state = loss.state_dict()
    assert any(k.startswith("target_qvalue_network_params") for k in state)
    fresh, *_ = make_loss()
    fresh.load_state_dict(state)
    data = make_batch()
    a, b = loss(data.clone()), fresh(data.clone())
    for key in ("loss_qvalue", "loss_conservative", "loss_actor"):
        torch.testing.assert_close(a[key], b[key])


# --------------------------------------------------------------------------- chain MDP

N_STATES = 6
GOAL_STATE = N_STATES - 1


def _chain_step(state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    move = torch.where(action.squeeze(-1) < 0, -1, 1)
    return (state + move).clamp(0, N_STATES - 1)


def test_chain_mdp_greedy_policy_reaches_goal():
    """Uniform-policy offline data on a 6-state chain; AM's greedy actor walks to the goal."""
    torch.manual_seed(0)
    eye = torch.eye(N_STATES)
    per_state = 48
    state = torch.arange(N_STATES).repeat_interleave(per_state)
    action = torch.rand(state.shape[0], 1) * 2 - 1
    nxt = _chain_step(state, action)
    goal = eye[torch.full_like(state, GOAL_STATE)]
    n = state.shape[0]
    data = TensorDict(
        {
            "observation": eye[state],
            "desired_goal": goal,
            "action": action,
            "goal_source": torch.zeros(n, dtype=torch.int64),
            "next": {
                "observation": eye[nxt],
                "desired_goal": goal,
                "reward": -(nxt != GOAL_STATE).float().unsqueeze(-1),
                "done": torch.zeros(n, 1, dtype=torch.bool),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        [n],
    )
    actor = TensorDictModule(
        Cat(nn.Linear(2 * N_STATES, 1), tanh=True), ["observation", "desired_goal"], ["action"]
    )
    qvalue = TensorDictModule(
        Cat(nn.Sequential(nn.Linear(2 * N_STATES + 1, 64), nn.ReLU(), nn.Linear(64, 1))),
        ["observation", "desired_goal", "action"],
        ["state_action_value"],
    )
    # Uniform data is all in-distribution: eq. 59's push-down (no data-Q term)
    # then biases every Q by about -coeff * w(a) / (2 p(a)) / (1 - gamma), more
    # for the better action (larger softmax weight). At coeff 1 this flips the
    # smallest gap (state 0, 0.41 at gamma 0.8) on some seeds (1 of 6 tried);
    # at 0.1 all 8 seeds tried pass.
    loss = ActionableModelLoss(
        actor,
        qvalue,
        conservative_coeff=0.1,
        chain_target="next_q",
        generator=torch.Generator().manual_seed(0),
    )
    loss.make_value_estimator(gamma=0.8)
    updater = SoftUpdate(loss, tau=0.1)
    optim = torch.optim.Adam(loss.parameters(), lr=3e-3)
    for _ in range(400):
        out = loss(data)
        total = out["loss_qvalue"] + out["loss_conservative"] + out["loss_actor"]
        optim.zero_grad()
        total.backward()
        optim.step()
        updater.step()
    with torch.no_grad():
        for start in range(N_STATES):
            s = torch.tensor([start])
            for _ in range(N_STATES):
                td = TensorDict({"observation": eye[s], "desired_goal": eye[[GOAL_STATE]]}, [1])
                s = _chain_step(s, actor(td)["action"])
            assert int(s) == GOAL_STATE, f"from state {start} the greedy policy ends in {int(s)}"


def test_public_chaining_equals_the_public_codes_update_by_hand():
    """``chain_target="public"`` (rl_modules/actionablemodel_agent.py): rows B//2.. get the
    goals of that half shuffled, reward Q(s, a, g_c) from the online critic, the bootstrap on
    the row's own next-state goal, and every term on g_c."""
    loss, actor, qvalue = make_loss(chain_target="public")
    data = make_batch()
    del data["goal_source"]  # not read: the public chaining picks the second half
    data["chain_index"] = torch.tensor([0, 1, 2, 5, 3, 4])
    out = loss(data.clone())

    g = data["desired_goal"]
    g_c = g[data["chain_index"]]
    assert torch.equal(g_c[3:], torch.stack([g[5], g[3], g[4]]))
    q_lin = _linear(qvalue)
    with torch.no_grad():
        q_c = (
            torch.cat([data["observation"], g_c, data["action"]], -1) @ q_lin.weight.T + q_lin.bias
        )
    expected = data.clone()
    expected["desired_goal"] = g_c
    rows = torch.arange(6).unsqueeze(-1) >= 3
    expected["next", "reward"] = torch.where(rows, q_c, data["next", "reward"])
    target, loss_q, loss_c, loss_a = by_hand(actor, qvalue, expected, chained=False)
    torch.testing.assert_close(out["loss_qvalue"], loss_q)
    torch.testing.assert_close(out["loss_conservative"], loss_c)
    torch.testing.assert_close(out["loss_actor"], loss_a)
    assert float(out["chain_fraction"]) == 0.5
    # the next state's goal is the row's own: changing the shuffle moves only root-goal terms
    assert torch.equal(
        loss.public_chain(data)["next", "desired_goal"], data["next", "desired_goal"]
    )
    # drawn from the loss's generator (before the random actions) when not given
    del data["chain_index"]
    draws = []
    for _ in range(2):
        drawn, *_ = make_loss(chain_target="public", generator=torch.Generator().manual_seed(5))
        draws.append(drawn.public_chain(data)["desired_goal"])
    torch.testing.assert_close(draws[0], draws[1])
    assert torch.equal(draws[0][:3], g[:3])
    assert sorted(map(tuple, draws[0][3:].tolist())) == sorted(map(tuple, g[3:].tolist()))
    with pytest.raises(ValueError, match="flat batch"):
        loss(data.reshape(2, 3))
