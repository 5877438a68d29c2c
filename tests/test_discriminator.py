"""Tests for the GoFAR goal discriminator (torchrl_gofar.objectives.discriminator)."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import LazyTensorStorage, ReplayBuffer, TensorDictReplayBuffer

from torchrl_gofar.objectives.discriminator import (
    GoalDiscriminatorLoss,
    GoalDiscriminatorReward,
    make_goal_discriminator,
)

GOAL_DIM = 3


def _data(batch=(8,), goal_dim=GOAL_DIM, seed=0, **keys):
    gen = torch.Generator().manual_seed(seed)
    ag_key = keys.get("ag_key", "achieved_goal")
    g_key = keys.get("g_key", "desired_goal")
    return TensorDict(
        {
            ag_key: torch.rand(*batch, goal_dim, generator=gen) * 2 - 1,
            g_key: torch.rand(*batch, goal_dim, generator=gen) * 2 - 1,
        },
        batch_size=list(batch),
    )


def _linear_discriminator(weight, bias, **kwargs):
    """A TensorDictModule computing logit = w . [ag, g] + b with fixed weights."""
    weight = torch.as_tensor(weight, dtype=torch.float32)
    goal_dim = weight.numel() // 2
    disc = make_goal_discriminator(goal_dim, hidden=(), **kwargs)
    (linear,) = [m for m in disc.modules() if isinstance(m, nn.Linear)]
    with torch.no_grad():
        linear.weight.copy_(weight.reshape(1, -1))
        linear.bias.fill_(bias)
    return disc


def _total(out):
    return sum(value for key, value in out.items() if key.startswith("loss_"))


class TestKeys:
    def test_default_keys_and_outputs(self):
        loss = GoalDiscriminatorLoss(make_goal_discriminator(GOAL_DIM))
        assert loss.tensor_keys.achieved_goal == "achieved_goal"
        assert loss.tensor_keys.desired_goal == "desired_goal"
        assert loss.tensor_keys.logits == "logits"
        assert loss.in_keys == ["achieved_goal", "desired_goal"]
        out = loss(_data())
        assert set(out.keys()) == set(loss.out_keys)
        assert {k for k in out.keys() if k.startswith("loss_")} == {
            "loss_discriminator",
            "loss_gradient_penalty",
        }
        for value in out.values():
            assert value.shape == torch.Size([])
            assert torch.isfinite(value)
        for key in ("accuracy_positive", "accuracy_negative", "logits_positive", "logits_negative"):
            assert not out[key].requires_grad

    def test_set_keys(self):
        disc = make_goal_discriminator(
            GOAL_DIM,
            achieved_goal_key=("obs", "ag"),
            desired_goal_key=("obs", "g"),
            logits_key="d_logit",
        )
        loss = GoalDiscriminatorLoss(disc)
        loss.set_keys(achieved_goal=("obs", "ag"), desired_goal=("obs", "g"), logits="d_logit")
        assert loss.in_keys == [("obs", "ag"), ("obs", "g")]
        data = TensorDict(
            {"obs": _data(ag_key="ag", g_key="g").to_dict()},
            batch_size=[8],
        )
        out = loss(data)
        assert torch.isfinite(out["loss_discriminator"])
        # Unknown key names are refused; None restores the default.
        with pytest.raises(ValueError, match="not an accepted tensordict key"):
            loss.set_keys(reward="r")
        loss.set_keys(logits=None)
        assert loss.tensor_keys.logits == "logits"

    def test_data_keys_differ_from_discriminator_keys(self):
        # The discriminator reads (achieved_goal, desired_goal); the data lives
        # elsewhere: the inputs are matched by position.
        disc = make_goal_discriminator(GOAL_DIM)
        loss = GoalDiscriminatorLoss(disc)
        loss.set_keys(achieved_goal=("next", "achieved_goal"), desired_goal="goal")
        base = _data()
        data = TensorDict(
            {
                ("next", "achieved_goal"): base["achieved_goal"],
                "goal": base["desired_goal"],
            },
            batch_size=[8],
        )
        torch.manual_seed(0)
        out_moved = loss(data)
        loss.set_keys(achieved_goal=None, desired_goal=None)
        torch.manual_seed(0)
        out_default = loss(base)
        torch.testing.assert_close(out_moved.to_dict(), out_default.to_dict())

    def test_discriminator_keys_matched_by_name(self):
        # A discriminator declaring its in_keys as (goal, achieved goal) still
        # receives each tensor in the right slot.
        weight = torch.arange(1.0, 2 * GOAL_DIM + 1) / 10
        inner = _linear_discriminator(weight, 0.3).module
        swapped = TensorDictModule(
            lambda g, ag: inner(ag, g),
            in_keys=["desired_goal", "achieved_goal"],
            out_keys=["logits"],
        )
        data = _data()
        loss_ref = GoalDiscriminatorLoss(
            _linear_discriminator(weight, 0.3), gradient_penalty_coeff=None
        )
        loss_swapped = GoalDiscriminatorLoss(swapped, gradient_penalty_coeff=None)
        torch.testing.assert_close(loss_swapped(data).to_dict(), loss_ref(data).to_dict())

    def test_missing_key_error(self):
        loss = GoalDiscriminatorLoss(make_goal_discriminator(GOAL_DIM))
        data = _data().exclude("desired_goal")
        with pytest.raises(KeyError, match=r"desired_goal.*set_keys\(desired_goal="):
            loss(data)
        loss.set_keys(achieved_goal=("next", "achieved_goal"))
        with pytest.raises(KeyError, match=r"'next', 'achieved_goal'.*set_keys\(achieved_goal="):
            loss(_data())

    def test_missing_logits_error(self):
        loss = GoalDiscriminatorLoss(make_goal_discriminator(GOAL_DIM, logits_key="score"))
        with pytest.raises(KeyError, match=r"'logits'.*set_keys\(logits="):
            loss(_data())
        loss.set_keys(logits="score")
        loss(_data())

    def test_discriminator_must_read_two_keys(self):
        disc = TensorDictModule(
            nn.Linear(GOAL_DIM, 1), in_keys=["achieved_goal"], out_keys=["logits"]
        )
        with pytest.raises(ValueError, match="exactly two"):
            GoalDiscriminatorLoss(disc)
        with pytest.raises(ValueError, match="exactly two"):
            GoalDiscriminatorReward(disc)

    def test_shape_mismatch_error(self):
        loss = GoalDiscriminatorLoss(make_goal_discriminator(GOAL_DIM))
        data = _data()
        data["desired_goal"] = torch.zeros(8, GOAL_DIM + 1)
        with pytest.raises(ValueError, match="same shape"):
            loss(data)

    def test_dispatch_kwargs(self):
        loss = GoalDiscriminatorLoss(make_goal_discriminator(GOAL_DIM))
        data = _data()
        torch.manual_seed(0)
        outputs = loss(achieved_goal=data["achieved_goal"], desired_goal=data["desired_goal"])
        torch.manual_seed(0)
        out = loss(data)
        assert len(outputs) == len(loss.out_keys)
        for key, value in zip(loss.out_keys, outputs, strict=True):
            torch.testing.assert_close(value, out[key])


class TestValues:
    def test_bce_matches_hand_computation(self):
        weight = [0.5, -1.0, 0.25, 2.0, 0.1, -0.3]
        bias = 0.2
        loss = GoalDiscriminatorLoss(
            _linear_discriminator(weight, bias), gradient_penalty_coeff=None
        )
        data = _data(batch=(5,))
        ag, g = data["achieved_goal"].tolist(), data["desired_goal"].tolist()

        def logit(x, y):
            return sum(wi * vi for wi, vi in zip(weight, x + y, strict=True)) + bias

        def softplus(z):
            return math.log1p(math.exp(z))

        pos = [logit(gi, gi) for gi in g]
        neg = [logit(ai, gi) for ai, gi in zip(ag, g, strict=True)]
        # -log sigmoid(z) = softplus(-z), -log(1 - sigmoid(z)) = softplus(z)
        expected = sum(softplus(-z) for z in pos) / 5 + sum(softplus(z) for z in neg) / 5
        out = loss(data)
        assert out["loss_discriminator"].item() == pytest.approx(expected, rel=1e-5)
        assert out["loss_gradient_penalty"].item() == 0.0
        assert out["logits_positive"].item() == pytest.approx(sum(pos) / 5, rel=1e-5, abs=1e-6)
        assert out["logits_negative"].item() == pytest.approx(sum(neg) / 5, rel=1e-5, abs=1e-6)
        assert out["accuracy_positive"].item() == pytest.approx(sum(z > 0 for z in pos) / 5)
        assert out["accuracy_negative"].item() == pytest.approx(sum(z < 0 for z in neg) / 5)

    @pytest.mark.parametrize("target", [1.0, 0.0, 0.5])
    def test_gradient_penalty_linear_closed_form(self, target):
        # For a linear discriminator grad_x logit = w everywhere, so the
        # penalty is coeff * (||w|| - t)^2 whatever the interpolates.
        weight = torch.tensor([0.5, -1.0, 0.25, 2.0, 0.1, -0.3])
        coeff = 0.01
        disc = _linear_discriminator(weight, -0.4)
        loss = GoalDiscriminatorLoss(
            disc, gradient_penalty_coeff=coeff, gradient_penalty_target=target
        )
        out = loss(_data(batch=(16,)))
        norm = weight.norm().item()
        expected = coeff * (norm - target) ** 2
        assert out["loss_gradient_penalty"].item() == pytest.approx(expected, rel=1e-5)
        # The penalty is differentiable in the weights (double backward):
        # d/dw coeff * (||w|| - t)^2 = 2 coeff (||w|| - t) w / ||w||.
        out["loss_gradient_penalty"].backward()
        (linear,) = [m for m in disc.modules() if isinstance(m, nn.Linear)]
        expected_grad = 2 * coeff * (norm - target) * weight / norm
        torch.testing.assert_close(linear.weight.grad.reshape(-1), expected_grad)
        # The bias does not enter the input-gradient.
        assert linear.bias.grad is None or (linear.bias.grad == 0).all()

    def test_gradient_penalty_matches_autograd(self):
        # Nonlinear discriminator: compare with a direct autograd computation on
        # the same interpolates (same random draw).
        torch.manual_seed(0)
        disc = make_goal_discriminator(GOAL_DIM, hidden=(16, 16))
        loss = GoalDiscriminatorLoss(disc, gradient_penalty_coeff=0.5)
        data = _data(batch=(6,))
        torch.manual_seed(123)
        out = loss(data)
        torch.manual_seed(123)
        ag, g = data["achieved_goal"], data["desired_goal"]
        eps = torch.rand(6, 1)
        x_ag = (eps * g + (1 - eps) * ag).requires_grad_(True)
        x_g = g.clone().requires_grad_(True)
        logits = disc(TensorDict({"achieved_goal": x_ag, "desired_goal": x_g}, [6]))["logits"]
        grads = torch.autograd.grad(logits.sum(), (x_ag, x_g))
        norm = torch.cat(grads, -1).norm(dim=-1)
        expected = 0.5 * ((norm - 1) ** 2).mean()
        torch.testing.assert_close(out["loss_gradient_penalty"], expected)

    def test_coefficient_is_a_schedulable_buffer(self):
        weight = torch.tensor([3.0, 0.0, 0.0, 0.0, 0.0, 4.0])  # ||w|| = 5
        loss = GoalDiscriminatorLoss(_linear_discriminator(weight, 0.0))
        assert "gradient_penalty_coeff" in dict(loss.named_buffers())
        loss.gradient_penalty_coeff = 1.0
        assert isinstance(loss.gradient_penalty_coeff, torch.Tensor)
        assert loss(_data())["loss_gradient_penalty"].item() == pytest.approx(16.0)

    @pytest.mark.parametrize("batch", [(7,), (3, 5), (2, 3, 4)])
    def test_batch_shapes(self, batch):
        torch.manual_seed(0)
        disc = make_goal_discriminator(GOAL_DIM, hidden=(32,))
        loss = GoalDiscriminatorLoss(disc)
        data = _data(batch=batch)
        torch.manual_seed(1)
        out = loss(data)
        # Same numbers as the flattened batch (same random interpolates).
        torch.manual_seed(1)
        flat = loss(data.reshape(-1))
        torch.testing.assert_close(out.to_dict(), flat.to_dict())
        _total(out).backward()

    def test_reduction_none_and_sum(self):
        weight = torch.tensor([0.5, -1.0, 0.25, 2.0, 0.1, -0.3])
        data = _data(batch=(4, 5))
        per_pair = GoalDiscriminatorLoss(_linear_discriminator(weight, 0.1), reduction="none")(data)
        assert per_pair["loss_discriminator"].shape == torch.Size([4, 5])
        assert per_pair["loss_gradient_penalty"].shape == torch.Size([4, 5])
        summed = GoalDiscriminatorLoss(_linear_discriminator(weight, 0.1), reduction="sum")(data)
        mean = GoalDiscriminatorLoss(_linear_discriminator(weight, 0.1))(data)
        torch.testing.assert_close(
            summed["loss_discriminator"], per_pair["loss_discriminator"].sum()
        )
        torch.testing.assert_close(
            mean["loss_discriminator"], per_pair["loss_discriminator"].mean()
        )

    def test_loss_mask(self):
        weight = torch.tensor([0.5, -1.0, 0.25, 2.0, 0.1, -0.3])
        loss = GoalDiscriminatorLoss(
            _linear_discriminator(weight, 0.1), gradient_penalty_coeff=None
        )
        data = _data(batch=(2, 6))
        mask = torch.ones(2, 6, 1, dtype=torch.bool)
        mask[:, 4:] = False
        masked = data.clone()
        masked["collector", "mask"] = mask
        out = loss(masked)
        ref = loss(data[:, :4])
        torch.testing.assert_close(out.to_dict(), ref.to_dict())


class TestGradients:
    def test_gradients_reach_only_the_discriminator(self):
        torch.manual_seed(0)
        # Upstream modules producing the goals (e.g. learned encoders) must get
        # no gradient from the discriminator loss.
        encoder_ag = TensorDictModule(
            nn.Linear(GOAL_DIM, GOAL_DIM), in_keys=["raw_ag"], out_keys=["achieved_goal"]
        )
        encoder_g = TensorDictModule(
            nn.Linear(GOAL_DIM, GOAL_DIM), in_keys=["raw_g"], out_keys=["desired_goal"]
        )
        disc = make_goal_discriminator(GOAL_DIM, hidden=(32, 32))
        loss = GoalDiscriminatorLoss(disc)
        data = TensorDict(
            {"raw_ag": torch.randn(10, GOAL_DIM), "raw_g": torch.randn(10, GOAL_DIM)}, [10]
        )
        data = encoder_g(encoder_ag(data))
        assert data["achieved_goal"].requires_grad
        _total(loss(data)).backward()
        for p in list(encoder_ag.parameters()) + list(encoder_g.parameters()):
            assert p.grad is None
        disc_params = set(disc.parameters())
        assert set(loss.parameters()) == disc_params
        for p in disc.parameters():
            assert p.grad is not None and torch.isfinite(p.grad).all()
        assert any(p.grad.abs().sum() > 0 for p in disc.parameters())

    def test_works_under_no_grad(self):
        loss = GoalDiscriminatorLoss(make_goal_discriminator(GOAL_DIM, hidden=(8,)))
        with torch.no_grad():
            out = loss(_data())
        assert torch.isfinite(out["loss_gradient_penalty"])
        assert not out["loss_discriminator"].requires_grad


def test_state_dict_round_trip():
    torch.manual_seed(0)
    loss = GoalDiscriminatorLoss(make_goal_discriminator(GOAL_DIM, hidden=(16, 16)))
    loss.gradient_penalty_coeff = 0.3
    state = loss.state_dict()
    assert "gradient_penalty_coeff" in state
    assert any(key.startswith("discriminator_network_params") for key in state)
    torch.manual_seed(1)
    fresh_disc = make_goal_discriminator(GOAL_DIM, hidden=(16, 16))
    fresh = GoalDiscriminatorLoss(fresh_disc)
    data = _data()
    torch.manual_seed(2)
    before = fresh(data)
    fresh.load_state_dict(state)
    torch.manual_seed(2)
    after = fresh(data)
    torch.manual_seed(2)
    reference = loss(data)
    torch.testing.assert_close(after.to_dict(), reference.to_dict())
    assert not torch.allclose(before["loss_discriminator"], after["loss_discriminator"])
    # The module handed to the loss shares the loaded parameters.
    torch.testing.assert_close(
        fresh_disc(data.clone())["logits"], loss.discriminator_network(data.clone())["logits"]
    )


class TestReward:
    def test_writes_logit_as_reward(self):
        torch.manual_seed(0)
        disc = make_goal_discriminator(GOAL_DIM, hidden=(16,))
        reward = GoalDiscriminatorReward(disc)
        assert reward.in_keys == ["achieved_goal", "desired_goal"]
        assert reward.out_keys == [("next", "reward")]
        data = _data(batch=(4, 5))
        assert torch.is_grad_enabled()
        out = reward(data)
        assert out is data
        r = data["next", "reward"]
        assert r.shape == torch.Size([4, 5, 1])
        assert not r.requires_grad and r.grad_fn is None
        expected = disc(data.select("achieved_goal", "desired_goal"))["logits"]
        torch.testing.assert_close(r, expected.detach())

    def test_next_achieved_goal_and_custom_keys(self):
        torch.manual_seed(0)
        disc = make_goal_discriminator(GOAL_DIM, hidden=(16,))
        data = _data(batch=(6,))
        data["next", "achieved_goal"] = torch.rand(6, GOAL_DIM)
        reward = GoalDiscriminatorReward(
            disc, achieved_goal_key=("next", "achieved_goal"), reward_key="gofar_reward"
        )
        reward(data)
        expected = disc(
            TensorDict(
                {
                    "achieved_goal": data["next", "achieved_goal"],
                    "desired_goal": data["desired_goal"],
                },
                [6],
            )
        )["logits"]
        torch.testing.assert_close(data["gofar_reward"], expected.detach())
        assert ("next", "reward") not in data.keys(True)

    def test_clip(self):
        disc = _linear_discriminator(torch.full((2 * GOAL_DIM,), 10.0), 0.0)
        data = _data(batch=(32,))
        raw = GoalDiscriminatorReward(disc)(data.clone())["next", "reward"]
        assert raw.max() > 1 and raw.min() < -1
        clipped = GoalDiscriminatorReward(disc, clip=1.0)(data.clone())["next", "reward"]
        torch.testing.assert_close(clipped, raw.clamp(-1, 1))
        upper = GoalDiscriminatorReward(disc, clip=(None, 0.5))(data.clone())["next", "reward"]
        torch.testing.assert_close(upper, raw.clamp(max=0.5))
        with pytest.raises(ValueError):
            GoalDiscriminatorReward(disc, clip=(1.0, -1.0))

    def test_missing_key_error(self):
        reward = GoalDiscriminatorReward(make_goal_discriminator(GOAL_DIM))
        with pytest.raises(KeyError, match="achieved_goal"):
            reward(_data().exclude("achieved_goal"))

    def test_in_tensordict_sequential(self):
        torch.manual_seed(0)
        disc = make_goal_discriminator(GOAL_DIM, hidden=(16,))
        scale = TensorDictModule(lambda r: 2 * r, in_keys=[("next", "reward")], out_keys=["scaled"])
        seq = TensorDictSequential(GoalDiscriminatorReward(disc), scale)
        out = seq(_data())
        torch.testing.assert_close(out["scaled"], 2 * out["next", "reward"])

    @pytest.mark.parametrize("rb_class", [ReplayBuffer, TensorDictReplayBuffer])
    def test_replay_buffer_transform(self, rb_class):
        torch.manual_seed(0)
        disc = make_goal_discriminator(GOAL_DIM, hidden=(16,))
        loss = GoalDiscriminatorLoss(disc)
        rb = rb_class(storage=LazyTensorStorage(64), batch_size=16)
        rb.append_transform(GoalDiscriminatorReward(disc))
        rb.extend(_data(batch=(64,)))
        # append_transform calls .eval() on the transform; the shared
        # discriminator's mode is left alone.
        assert disc.training
        sample = rb.sample()
        r = sample["next", "reward"]
        assert r.shape == torch.Size([16, 1])
        assert not r.requires_grad
        torch.testing.assert_close(
            r, disc(sample.select("achieved_goal", "desired_goal"))["logits"].detach()
        )
        # Storage is not modified: the reward is recomputed at sampling time...
        assert ("next", "reward") not in rb.storage[:].keys(True)
        # ...so it follows the discriminator as the loss trains it.
        optim = torch.optim.Adam(loss.parameters(), lr=1e-2)
        for _ in range(3):
            optim.zero_grad()
            _total(loss(rb.storage[:])).backward()
            optim.step()
        sample = rb.sample()
        torch.testing.assert_close(
            sample["next", "reward"],
            disc(sample.select("achieved_goal", "desired_goal"))["logits"].detach(),
        )


def test_make_goal_discriminator_defaults():
    disc = make_goal_discriminator(4)
    linears = [m for m in disc.modules() if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [
        (8, 256),
        (256, 256),
        (256, 256),
        (256, 1),
    ]
    assert sum(isinstance(m, nn.Tanh) for m in disc.modules()) == 3
    assert disc.in_keys == ["achieved_goal", "desired_goal"]
    assert disc.out_keys == ["logits"]
    out = disc(_data(batch=(2, 3), goal_dim=4))
    assert out["logits"].shape == torch.Size([2, 3, 1])
    relu = make_goal_discriminator(4, hidden=(64, 64), activation=nn.ReLU)
    assert sum(isinstance(m, nn.ReLU) for m in relu.modules()) == 2


def test_learned_reward_prefers_reached_goals():
    """Behaviour: after training, R(g, g) > R(ag, g) and R falls with ||ag - g||.

    Achieved goals and goals are independent uniform points in a box, so the
    data never holds a reached pair: (g, g) only ever appears as a positive.
    """
    torch.manual_seed(0)
    goal_dim, batch, steps = 2, 256, 300
    disc = make_goal_discriminator(goal_dim)
    loss = GoalDiscriminatorLoss(disc)
    optim = torch.optim.Adam(loss.parameters(), lr=5e-4)
    for _ in range(steps):
        data = TensorDict(
            {
                "achieved_goal": torch.rand(batch, goal_dim) * 2 - 1,
                "desired_goal": torch.rand(batch, goal_dim) * 2 - 1,
            },
            [batch],
        )
        out = loss(data)
        optim.zero_grad()
        _total(out).backward()
        optim.step()
    assert out["accuracy_positive"] > 0.9
    assert out["accuracy_negative"] > 0.6

    reward = GoalDiscriminatorReward(disc)
    gen = torch.Generator().manual_seed(1)
    n = 2000
    goal = torch.rand(n, goal_dim, generator=gen) * 2 - 1
    ag = torch.rand(n, goal_dim, generator=gen) * 2 - 1
    r_reached = reward(TensorDict({"achieved_goal": goal, "desired_goal": goal}, [n]))[
        "next", "reward"
    ].squeeze(-1)
    r_data = reward(TensorDict({"achieved_goal": ag, "desired_goal": goal}, [n]))[
        "next", "reward"
    ].squeeze(-1)
    distance = (ag - goal).norm(dim=-1)
    far = distance > 0.5
    assert far.sum() > 1000
    assert r_reached.mean() > r_data[far].mean() + 1.0
    assert (r_reached[far] > r_data[far]).float().mean() >= 0.95

    # Monotone on average: mean reward per distance quintile strictly decreases
    # and the rank correlation with distance is clearly negative.
    order = distance.argsort()
    bin_means = torch.stack([chunk.mean() for chunk in r_data[order].chunk(5)])
    assert (bin_means[1:] < bin_means[:-1]).all(), bin_means
    ranks_d = distance.argsort().argsort().float()
    ranks_r = r_data.argsort().argsort().float()
    spearman = torch.corrcoef(torch.stack([ranks_d, ranks_r]))[0, 1]
    assert spearman < -0.7, spearman


def test_input_normalizer_puts_loss_penalty_and_reward_in_normalised_space():
    """Linear D: the penalty is lambda (||w|| - 1)^2 on normalised inputs, not (||w / std|| - 1)^2."""
    from torchrl_gofar.networks import InputNormalizer

    w = torch.tensor([0.3, -0.2, 0.1, 0.5, 0.4, -0.6])
    mean, std = torch.tensor([0.5, -0.2, 0.4]), torch.tensor([0.1, 0.05, 0.01])
    norm = InputNormalizer(GOAL_DIM, mean=mean, std=std)
    disc = _linear_discriminator(w, 0.2)
    loss = GoalDiscriminatorLoss(disc, gradient_penalty_coeff=0.5, input_normalizer=norm)
    gen = torch.Generator().manual_seed(0)
    # raw goals a few std from the mean (inside the clip range)
    data = TensorDict(
        {
            "achieved_goal": mean + std * torch.randn(16, GOAL_DIM, generator=gen),
            "desired_goal": mean + std * torch.randn(16, GOAL_DIM, generator=gen),
        },
        [16],
    )
    out = loss(data)
    ag_n, g_n = (data["achieved_goal"] - mean) / std, (data["desired_goal"] - mean) / std
    pos = torch.cat([g_n, g_n], -1) @ w + 0.2
    neg = torch.cat([ag_n, g_n], -1) @ w + 0.2
    bce = torch.nn.functional.softplus(-pos).mean() + torch.nn.functional.softplus(neg).mean()
    torch.testing.assert_close(out["loss_discriminator"], bce)
    torch.testing.assert_close(out["loss_gradient_penalty"], 0.5 * (w.norm() - 1) ** 2)
    reward = GoalDiscriminatorReward(disc, input_normalizer=norm)(data.clone())["next", "reward"]
    torch.testing.assert_close(reward.squeeze(-1), neg)
    # without the normaliser the same network sees metres
    raw = GoalDiscriminatorLoss(disc, gradient_penalty_coeff=0.5)(data)
    assert not torch.allclose(raw["loss_discriminator"], out["loss_discriminator"])


@pytest.mark.parametrize("activation", [torch.nn.Tanh, torch.nn.ReLU])
def test_the_chain_rule_penalty_equals_the_autograd_penalty(activation):
    """The first-order input gradient (one merged forward) gives autograd's losses and grads."""
    torch.manual_seed(0)
    net = make_goal_discriminator(GOAL_DIM, hidden=(16, 16), activation=activation)
    data = _data()
    losses = {}
    grads = {}
    for mode in ("chain_rule", "autograd"):
        loss = GoalDiscriminatorLoss(net, gradient_penalty_coeff=0.5, input_gradient=mode)
        assert loss.input_gradient == mode
        torch.manual_seed(1)  # the same interpolates
        out = loss(data)
        total = out["loss_discriminator"] + out["loss_gradient_penalty"]
        grads[mode] = torch.autograd.grad(total, list(loss.parameters()))
        losses[mode] = out
    torch.testing.assert_close(losses["chain_rule"].to_dict(), losses["autograd"].to_dict())
    for a, b in zip(grads["chain_rule"], grads["autograd"], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert GoalDiscriminatorLoss(net).input_gradient == "chain_rule"  # "auto" picks it
    custom = TensorDictModule(
        lambda ag, g: (ag * g).sum(-1, keepdim=True), ["achieved_goal", "desired_goal"], ["logits"]
    )
    assert GoalDiscriminatorLoss(custom).input_gradient == "autograd"
    with pytest.raises(ValueError, match="chain_rule"):
        GoalDiscriminatorLoss(custom, input_gradient="chain_rule")
