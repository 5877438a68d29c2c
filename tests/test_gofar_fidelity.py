"""GoFAR's ``gofar`` profile trains exactly what the public GoFAR code trains.

The reference below is plain PyTorch written from the public code's update
as documented (``docs/gofar_loss.md``, "paper vs public code"), not from this
library's modules:

* discriminator: both inputs goal-normalised; BCE of positives ``(g, g)``
  against data pairs ``(ag, g)``; gradient penalty
  ``0.01 * mean((||grad_x D(x)|| - 1)^2)`` at ``x = eps * pos + (1 - eps) * neg``
  in normalised space; Adam at 5e-4;
* reward ``R = D(ag, g)`` (the logit), after the discriminator's step;
* value: ``(1 - gamma) mean V(s0) + mean((R + gamma V_target(s') - V(s) + 1)^2)``;
* actor: ``mean(relu(e + 1).detach() * (pi(s) - a)^2)`` over batch and action dims;
* Adam at 1e-3 for actor and value, polyak 0.95 of the value target every 20 updates.

The library's training step (``UpdateStep``) on the same weights and batches
must give the same losses at every update and the same parameters after
three cycles of 20 updates.
"""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict
from toy_tasks import toy_task

from torchrl_gofar.networks import InputNormalizer
from torchrl_gofar.training import UpdateStep, build_algorithm

OBS, GOAL, ACT, BATCH = 7, 3, 4, 64
GAMMA, CYCLE, CYCLES = 0.98, 20, 3


def _linears(module: torch.nn.Module) -> list[torch.nn.Linear]:
    return [m for m in module.modules() if isinstance(m, torch.nn.Linear)]


class PlainMLP(torch.nn.Module):
    """ReLU / Tanh MLP from a list of (weight, bias) pairs."""

    def __init__(self, layers, activation, out=None):
        super().__init__()
        self.layers = torch.nn.ModuleList()
        for lin in layers:
            new = torch.nn.Linear(lin.in_features, lin.out_features)
            with torch.no_grad():
                new.weight.copy_(lin.weight)
                new.bias.copy_(lin.bias)
            self.layers.append(new)
        self.activation, self.out = activation, out

    def forward(self, x):
        for lin in self.layers[:-1]:
            x = self.activation(lin(x))
        x = self.layers[-1](x)
        return torch.tanh(x) if self.out == "tanh" else x


def _normalise(x, mean, std):
    return ((x - mean) / std).clamp(-5.0, 5.0)


def _batches(n_updates: int, generator: torch.Generator) -> list[TensorDict]:
    out = []
    for _ in range(n_updates):
        ag = torch.randn(BATCH, GOAL, generator=generator) * 0.1 + 0.5
        g = torch.randn(BATCH, GOAL, generator=generator) * 0.1 + 0.5
        # some pairs reach their goal, as in real data
        g[: BATCH // 4] = ag[: BATCH // 4]
        obs = torch.randn(BATCH, OBS, generator=generator)
        out.append(
            TensorDict(
                {
                    "observation": obs,
                    "achieved_goal": ag,
                    "desired_goal": g,
                    "action": torch.rand(BATCH, ACT, generator=generator) * 2 - 1,
                    "next": {
                        "observation": obs + 0.1 * torch.randn(BATCH, OBS, generator=generator),
                        "desired_goal": g,
                        "reward": torch.zeros(BATCH, 1),
                        "done": torch.zeros(BATCH, 1, dtype=torch.bool),
                        "terminated": torch.zeros(BATCH, 1, dtype=torch.bool),
                    },
                    "initial": {
                        "observation": torch.randn(BATCH, OBS, generator=generator),
                        "desired_goal": g,
                    },
                },
                [BATCH],
            )
        )
    return out


def _library(loss_params, module):
    """The Linear layers of ``module`` with ``loss_params`` loaded (trained or target)."""
    with loss_params.to_module(module):
        return [
            (lin.weight.detach().clone(), lin.bias.detach().clone()) for lin in _linears(module)
        ]


def _normalisers():
    gen = torch.Generator().manual_seed(1)
    obs_norm = InputNormalizer.from_data(torch.randn(500, OBS, generator=gen) * 2 + 1)
    goal_norm = InputNormalizer.from_data(torch.randn(500, GOAL, generator=gen) * 0.1 + 0.5)
    return obs_norm, goal_norm


@pytest.fixture
def setup():
    torch.manual_seed(0)
    obs_norm, goal_norm = _normalisers()
    task = toy_task("FidelityToy", OBS, GOAL, ACT, 10)
    params = {"hidden": [32, 32], "discriminator_hidden": [32, 32]}
    algo = build_algorithm("gofar", task, (obs_norm, goal_norm), params)
    return algo, obs_norm, goal_norm, _batches(CYCLE * CYCLES, torch.Generator().manual_seed(2))


@pytest.mark.parametrize("schedule", ["interleaved", "cycle"])
def test_gofar_profile_matches_a_plain_reimplementation_of_the_public_update(schedule):
    """``cycle`` is the public cadence: 20 discriminator steps on their own batches, then
    20 updates; ``interleaved`` (the default) one step before each update on its batch."""
    torch.manual_seed(0)
    obs_norm, goal_norm = _normalisers()
    params = {"hidden": [32, 32], "discriminator_hidden": [32, 32]}
    params["discriminator_schedule"] = schedule
    algo = build_algorithm(
        "gofar", toy_task("FidelityToy", OBS, GOAL, ACT, 10), (obs_norm, goal_norm), params
    )
    gen = torch.Generator().manual_seed(2)
    batches = _batches(CYCLE * CYCLES, gen)
    disc_batches = _batches(CYCLE * CYCLES, gen) if schedule == "cycle" else batches
    loss, disc_loss = algo.loss, algo.discriminator_loss
    step_of = UpdateStep.from_algorithm(algo)  # the trainer's step, fed these batches
    o_mean, o_std = obs_norm.mean.clone(), obs_norm.std.clone()
    g_mean, g_std = goal_norm.mean.clone(), goal_norm.std.clone()

    # the reference networks start from the library's initial weights
    actor = PlainMLP(_linears(loss.actor_network), F.relu, out="tanh")
    value = PlainMLP(_linears(loss.value_network), F.relu)
    value_target = copy.deepcopy(value)
    disc = PlainMLP(_linears(disc_loss.discriminator_network), torch.tanh)
    # the public initialisation: xavier-uniform weights, zero biases
    assert all(bool((lin.bias == 0).all()) for lin in actor.layers)
    initial = [
        (n, net, net.layers[0].weight.detach().clone())
        for n, net in [("actor", actor), ("value", value), ("discriminator", disc)]
    ]
    opt_actor = torch.optim.Adam(actor.parameters(), lr=1e-3)
    opt_value = torch.optim.Adam(value.parameters(), lr=1e-3)
    opt_disc = torch.optim.Adam(disc.parameters(), lr=5e-4)

    def reference_discriminator_step(batch, seed):
        torch.manual_seed(seed)  # the gradient penalty's interpolation weights
        ag_n = _normalise(batch["achieved_goal"], g_mean, g_std)
        g_n = _normalise(batch["desired_goal"], g_mean, g_std)
        pos, neg = torch.cat([g_n, g_n], 1), torch.cat([ag_n, g_n], 1)
        d_pos, d_neg = disc(pos), disc(neg)
        bce = F.binary_cross_entropy_with_logits(
            d_pos, torch.ones_like(d_pos)
        ) + F.binary_cross_entropy_with_logits(d_neg, torch.zeros_like(d_neg))
        eps = torch.rand(BATCH, 1)
        mix = (eps * pos + (1 - eps) * neg).requires_grad_(True)
        (grad,) = torch.autograd.grad(disc(mix).sum(), mix, create_graph=True)
        gp = 0.01 * (grad.norm(2, dim=1) - 1).pow(2).mean()
        opt_disc.zero_grad()
        (bce + gp).backward()
        opt_disc.step()
        return bce, gp

    for step, batch in enumerate(batches):
        # --- reference
        if schedule == "interleaved":
            disc_losses = [reference_discriminator_step(batch, 1000 + step)]
        elif step % CYCLE == 0:
            disc_losses = [
                reference_discriminator_step(disc_batches[step + i], 5000 + step + i)
                for i in range(CYCLE)
            ]
        ag_n = _normalise(batch["achieved_goal"], g_mean, g_std)
        g_n = _normalise(batch["desired_goal"], g_mean, g_std)
        with torch.no_grad():
            reward = disc(torch.cat([ag_n, g_n], 1))
        s_n = torch.cat([_normalise(batch["observation"], o_mean, o_std), g_n], 1)
        s0_n = torch.cat([_normalise(batch["initial", "observation"], o_mean, o_std), g_n], 1)
        s1_n = torch.cat([_normalise(batch["next", "observation"], o_mean, o_std), g_n], 1)
        v0, v = value(s0_n), value(s_n)
        with torch.no_grad():
            target = reward + GAMMA * value_target(s1_n)
        e = target - v
        value_loss = ((1 - GAMMA) * v0 + (e + 1).pow(2).mean()).mean()
        weight = torch.relu(e + 1).detach()
        actor_loss = torch.mean(weight * (actor(s_n) - batch["action"]).pow(2))
        opt_actor.zero_grad()
        actor_loss.backward()
        opt_actor.step()
        opt_value.zero_grad()
        value_loss.backward()
        opt_value.step()
        if (step + 1) % CYCLE == 0:
            with torch.no_grad():
                for t, p in zip(value_target.parameters(), value.parameters(), strict=True):
                    t.copy_(0.95 * t + 0.05 * p)

        # --- library, driven as the training loop drives it
        due = step_of.discriminator_due(step)
        assert due == (CYCLE if schedule == "cycle" and step % CYCLE == 0 else 0)
        lib_disc = []
        for i in range(due):
            torch.manual_seed(5000 + step + i)
            lib_disc.append(step_of.discriminator_update(disc_batches[step + i]))
        torch.manual_seed(1000 + step)
        stats = step_of.update(batch.clone(), step)
        if schedule == "interleaved":
            lib_disc = [
                {k.split("/")[1]: v for k, v in stats.items() if k.startswith("discriminator/")}
            ]
        if schedule == "interleaved" or step % CYCLE == 0:
            for (bce, gp), out in zip(disc_losses, lib_disc, strict=True):
                torch.testing.assert_close(
                    out["loss_discriminator"], bce.detach(), atol=1e-5, rtol=1e-5
                )
                torch.testing.assert_close(
                    out["loss_gradient_penalty"], gp.detach(), atol=1e-5, rtol=1e-5
                )
        for name, expected in [("loss_value", value_loss), ("loss_actor", actor_loss)]:
            torch.testing.assert_close(
                stats[name], expected.detach(), rtol=1e-5, atol=1e-5, msg=f"{name} at {step}"
            )

    def check(library, reference, name):
        for (w, b), lin in zip(library, reference.layers, strict=True):
            torch.testing.assert_close(w, lin.weight.detach(), rtol=1e-5, atol=1e-5, msg=name)
            torch.testing.assert_close(b, lin.bias.detach(), rtol=1e-5, atol=1e-5, msg=name)

    check(_library(loss.actor_network_params, loss.actor_network), actor, "actor")
    check(_library(loss.value_network_params, loss.value_network), value, "value")
    check(_library(loss.target_value_network_params, loss.value_network), value_target, "target")
    check(
        _library(disc_loss.discriminator_network_params, disc_loss.discriminator_network),
        disc,
        "discriminator",
    )
    # the networks moved: the comparison is not between two untrained copies
    for name, net, before in initial:
        moved = (net.layers[0].weight.detach() - before).abs().max()
        assert moved > 1e-3, (name, float(moved))


def test_paper_profile_differs_from_the_public_one_only_where_the_paper_says_so():
    from torchrl_gofar.training.algorithms import ALGORITHMS

    code, paper = ALGORITHMS["gofar"].defaults, ALGORITHMS["gofar_paper"].defaults
    differs = sorted(k for k in code if code[k] != paper[k])
    assert differs == [
        "actor_action_reduction",
        "discriminator_activation",
        "discriminator_hidden",
        "dual_scale",
        "hidden",
        "lr_actor",
        "lr_critic",
    ]
    assert paper["lr_actor"] == paper["lr_critic"] == 5e-4  # table 3
    assert code["lr_actor"] == code["lr_critic"] == 1e-3  # train.py defaults
    # every GoFAR variant gets the goal-normalised discriminator by default
    for name in ("gofar", "gofar_her", "gofar_kl", "gofar_paper"):
        assert ALGORITHMS[name].defaults["discriminator_normalized"] is True


def test_discriminator_normalisation_can_be_turned_off(setup):
    _, obs_norm, goal_norm, batches = setup
    task = toy_task("FidelityToy", OBS, GOAL, ACT, 10)
    small = {"hidden": [32], "discriminator_hidden": [32]}
    on = build_algorithm("gofar", task, (obs_norm, goal_norm), small)
    off = build_algorithm(
        "gofar", task, (obs_norm, goal_norm), {**small, "discriminator_normalized": False}
    )
    assert on.discriminator_loss.input_normalizer is goal_norm
    assert on.reward.input_normalizer is goal_norm
    assert off.discriminator_loss.input_normalizer is None and off.reward.input_normalizer is None
    # the reward is the logit of the normalised pair
    disc = on.discriminator_loss.discriminator_network
    batch = batches[0].clone()
    on.reward(batch)
    with torch.no_grad():
        expected = disc(
            TensorDict(
                {
                    "achieved_goal": goal_norm(batch["achieved_goal"]),
                    "desired_goal": goal_norm(batch["desired_goal"]),
                },
                [BATCH],
            )
        )["logits"]
    torch.testing.assert_close(batch["next", "reward"], expected)


def test_paper_profile_builds_the_table_3_networks(setup):
    _, obs_norm, goal_norm, _ = setup
    algo = build_algorithm(
        "gofar_paper", toy_task("FidelityToy", OBS, GOAL, ACT, 10), (obs_norm, goal_norm)
    )
    assert len(_linears(algo.loss.actor_network)) == 3  # 2 hidden layers
    disc = algo.discriminator_loss.discriminator_network
    assert len(_linears(disc)) == 3
    assert any(isinstance(m, torch.nn.ReLU) for m in disc.modules())
    assert not any(isinstance(m, torch.nn.Tanh) for m in disc.modules())
    assert algo.loss.dual_scale == 1.0 and algo.loss.action_reduction == "sum"
    assert [g["lr"] for g in algo.optimizer.param_groups] == [5e-4, 5e-4]


@pytest.mark.parametrize(
    "key, value",
    [
        ("init", "orthogonal"),
        ("goal_statistics", "achieved"),
        ("actor_action_reduction", "max"),
        ("discriminator_activation", "gelu"),
        ("dual_scale", -1.0),
    ],
)
def test_profile_options_are_validated(key, value):
    from torchrl_gofar.training.algorithms import resolve_params

    with pytest.raises(ValueError, match=key):
        resolve_params("gofar", "FetchPush", {key: value})


def test_goal_statistics_of_the_normalisers():
    """``goal_statistics: desired`` normalises goals with the desired-goal column only."""
    from torchrl_gofar.networks import normalizers_from_dataset

    data = TensorDict(
        {
            "observation": torch.zeros(6, OBS),
            "achieved_goal": torch.full((6, GOAL), 10.0),
            "desired_goal": torch.arange(6.0).unsqueeze(-1).expand(6, GOAL),
        },
        [6],
    )
    desired = normalizers_from_dataset(data, goals="desired")[1]
    torch.testing.assert_close(desired.mean, torch.full((GOAL,), 2.5))
    everything = normalizers_from_dataset(data, goals="all")[1]
    torch.testing.assert_close(everything.mean, torch.full((GOAL,), 6.25))
    with pytest.raises(ValueError, match="goals"):
        normalizers_from_dataset(data, goals="next")


@pytest.mark.parametrize("name", ["gcsl", "wgcsl", "ddpg", "am", "gofar"])
def test_every_method_of_the_comparison_starts_from_the_public_initialisation(name):
    """``weights_init_`` of the public code (rl_modules/models.py) is applied to the actor and
    critic of every agent: xavier-uniform weights (gain 1), zero biases; ``init: default``
    keeps torch's."""
    task = toy_task("InitToy", OBS, GOAL, ACT, 10)
    obs_norm, goal_norm = _normalisers()
    for init in ("xavier", "default"):
        torch.manual_seed(0)
        algo = build_algorithm(
            name, task, (obs_norm, goal_norm), {"hidden": [64, 64], "init": init}
        )
        linears = [
            m
            for key in ("actor_network", "qvalue_network", "value_network")
            if hasattr(algo.loss, key)
            for m in getattr(algo.loss, key).modules()
            if isinstance(m, torch.nn.Linear)
        ]
        assert len(linears) >= 3
        for lin in linears:
            lin = lin.requires_grad_(False)
            fan_out, fan_in = lin.weight.shape
            bound = (6 / (fan_in + fan_out)) ** 0.5  # xavier-uniform's
            if init == "xavier":
                assert bool((lin.bias == 0).all())
                assert float(lin.weight.abs().max()) <= bound
                # uniform on [-bound, bound] has std bound / sqrt(3)
                assert abs(float(lin.weight.std()) / (bound / 3**0.5) - 1) < 0.1
            else:  # torch's Kaiming-uniform(a=sqrt(5)): bound 1/sqrt(fan_in), biases non-zero
                assert not bool((lin.bias == 0).all())
                assert float(lin.weight.abs().max()) <= 1 / fan_in**0.5
