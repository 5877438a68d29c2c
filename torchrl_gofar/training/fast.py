"""The trainer's fast update path: the same update as ``OfflineAlgorithm.update``, on plain tensors.

``OfflineAlgorithm.update`` runs the TorchRL losses on TensorDicts; on a
2-core CPU a fifth of a GoFAR update is TensorDict / TorchRL glue
(``benchmarks/training_throughput.py``). This module runs the *same*
parameters, optimisers, target updater and loss math
(:func:`~torchrl_gofar.objectives.gofar.gofar_dual_objective` and its
siblings, which ``GoFARLoss`` itself calls) on plain tensors:

* :class:`PackedSampler` draws a batch with one gather from a packed
  ``[N, C]`` table of the columns the update reads, and relabels it with
  :meth:`HindsightRelabel.draw` (the transform's own random draws, in the
  same order), so for a given RNG state it returns the batch the replay
  buffer would;
* the networks run as chains of ``F.linear`` over their own ``nn.Linear``
  weights (no copy: the optimiser steps the same tensors), with forwards
  merged where the math allows (``V(s)`` and ``V(s0)`` in one call; positive,
  negative and interpolated discriminator pairs in one call);
* the discriminator's gradient penalty differentiates the MLP by hand (the
  chain rule as ordinary ops), so the whole loss is first-order, and
  ``torch.compile`` can fuse it;
* no host synchronisation: statistics come back as detached tensors.

:func:`make_fast_step` returns ``None`` with the reason when a method or a
custom network is not covered; the trainer then uses the TensorDict path.
The equivalence is a test (``tests/test_fast_path.py``): N updates through
either path give the same parameters to float tolerance.

``precision="bf16"`` runs the network calls under ``torch.autocast`` in
bfloat16 (weights, optimiser state and the loss arithmetic stay float32).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any, NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from torchrl_gofar.data import HindsightRelabel
from torchrl_gofar.networks import GoalConditionedMLP, InputNormalizer

__all__ = [
    "FastBatch",
    "FastGoFARStep",
    "PRECISIONS",
    "PackedSampler",
    "autocast_context",
    "make_fast_step",
]

PRECISIONS = ("fp32", "bf16")


def autocast_context(
    precision: str, device: torch.device, *, cache: bool = True
) -> contextlib.AbstractContextManager:
    """``torch.autocast`` to bfloat16 for ``precision="bf16"``; a no-op for ``"fp32"``.

    ``cache=False`` when an optimiser steps inside the context: autocast's
    cache of bfloat16 weight copies would otherwise serve the weights of
    before the step to every later forward in the context.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}.")
    if precision == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16, cache_enabled=cache)


class Unsupported(Exception):
    """The fast path does not cover this method or network; the reason is the message."""


# --------------------------------------------------------------------------- batches


class FastBatch(NamedTuple):
    """A relabelled batch as plain tensors (``[B, dim]``; flags ``[B, 1]`` float)."""

    observation: Tensor
    achieved_goal: Tensor
    goal: Tensor  # the (relabelled) desired goal of s, s' and s0
    action: Tensor
    next_observation: Tensor
    next_achieved_goal: Tensor
    not_terminated: Tensor
    initial_observation: Tensor
    reward: Tensor  # the task reward of (next achieved goal, goal)


class PackedSampler:
    """Uniform transition sampling + hindsight relabelling with one gather per batch.

    Args:
        dataset: the :class:`~torchrl_gofar.data.EpisodicDataset`.
        relabel: the :class:`~torchrl_gofar.data.HindsightRelabel` the replay
            buffer uses (its draws, episode index and goal column are reused).
        batch_size: transitions per batch.
        device: where the packed table lives (and batches are made).

    ``sample()`` consumes the global torch RNG exactly as
    ``dataset.to_replay_buffer(batch_size, transforms=[relabel]).sample()``
    (one ``randint`` for the rows, then the transform's two uniforms), so a
    run can switch between the paths without changing its batches.
    """

    def __init__(
        self,
        dataset,
        relabel: HindsightRelabel,
        batch_size: int,
        device: torch.device | str = "cpu",
    ) -> None:
        self.device = torch.device(device)
        self.batch_size = int(batch_size)
        self.relabel = relabel
        data = dataset.data
        self.num_rows = int(dataset.num_transitions)
        self.reward_fn = relabel.reward_fn
        self.success_fn = relabel.success_fn
        columns = [
            ("observation", data.get("observation")),
            ("achieved_goal", data.get("achieved_goal")),
            ("goal", data.get("desired_goal")),
            ("action", data.get("action")),
            ("next_observation", data.get(("next", "observation"))),
            ("next_achieved_goal", data.get(("next", "achieved_goal"))),
            ("not_terminated", ~data.get(("next", "terminated")).reshape(-1, 1).bool()),
        ]
        self._slices: dict[str, slice] = {}
        start = 0
        for name, column in columns:
            width = column.reshape(self.num_rows, -1).shape[1]
            self._slices[name] = slice(start, start + width)
            start += width
        # one contiguous float32 table: a batch is one index_select
        self.table = torch.cat(
            [c.reshape(self.num_rows, -1).to(self.device, torch.float32) for _, c in columns], 1
        )
        self.episode = data.get("episode").to(self.device, torch.int64)
        self.step = data.get("step").to(self.device, torch.int64)

    def sample(self) -> FastBatch:
        index = torch.randint(0, self.num_rows, (self.batch_size,), device=self.device)
        rows = self.table.index_select(0, index)
        part = {name: rows[:, s] for name, s in self._slices.items()}
        episode, step = self.episode[index], self.step[index]
        relabel = self.relabel
        row, source, _ = relabel.draw(episode, step)
        keep = (source == 0).unsqueeze(-1)  # "current": the stored goal is kept
        new_goal = relabel.next_achieved_goal[row].to(torch.float32)
        goal = torch.where(keep, part["goal"], new_goal)
        next_ag = part["next_achieved_goal"]
        reward = self.reward_fn(next_ag, goal).unsqueeze(-1).to(torch.float32)
        not_terminated = part["not_terminated"]
        if relabel.terminate_on_success:
            not_terminated = (~self.success_fn(next_ag, goal)).unsqueeze(-1).to(torch.float32)
        return FastBatch(
            observation=part["observation"],
            achieved_goal=part["achieved_goal"],
            goal=goal,
            action=part["action"],
            next_observation=part["next_observation"],
            next_achieved_goal=next_ag,
            not_terminated=not_terminated,
            initial_observation=relabel.initial_observation[episode].to(torch.float32),
            reward=reward,
        )


# --------------------------------------------------------------------------- networks

_ACTIVATIONS: dict[type, Callable[[Tensor], Tensor]] = {nn.ReLU: torch.relu, nn.Tanh: torch.tanh}


class _Chain:
    """An MLP ``Linear -> act -> ... -> Linear`` as its layers, evaluated with ``F.linear``.

    ``weights`` are the modules' own parameters (or, for a target copy, the
    target tensors), so an optimiser step on the module is seen here.
    """

    def __init__(self, layers: list[tuple[Tensor, Tensor | None]], activation: type) -> None:
        self.layers = layers
        self.activation = activation
        self.act = _ACTIVATIONS[activation]

    @classmethod
    def from_module(cls, mlp: nn.Module) -> _Chain:
        mods = [m for m in mlp.modules() if not list(m.children())]
        linears = [m for m in mods if isinstance(m, nn.Linear)]
        acts = [type(m) for m in mods if not isinstance(m, nn.Linear)]
        if not linears or set(acts) - set(_ACTIVATIONS) or len(set(acts)) > 1:
            raise Unsupported(f"not a Linear/ReLU or Linear/Tanh MLP: {mlp}")
        expected = [nn.Linear] + [acts[0] if acts else nn.ReLU, nn.Linear] * (len(linears) - 1)
        if [type(m) for m in mods] != expected:
            raise Unsupported(f"not an alternating Linear/activation MLP: {mlp}")
        return cls([(m.weight, m.bias) for m in linears], acts[0] if acts else nn.ReLU)

    def with_weights(self, tensors: list[tuple[Tensor, Tensor | None]]) -> _Chain:
        return _Chain(tensors, self.activation)

    def __call__(self, x: Tensor) -> Tensor:
        for w, b in self.layers[:-1]:
            x = self.act(F.linear(x, w, b))
        w, b = self.layers[-1]
        return F.linear(x, w, b)

    def with_input_grad(self, x: Tensor, grad_rows: slice) -> tuple[Tensor, Tensor]:
        """``(out, d sum(out[grad_rows]) / d x[grad_rows])`` for a scalar-output MLP.

        The input gradient is the chain rule written as ordinary ops
        (``W_L^T`` back through each layer's activation derivative), so it
        is differentiable in the weights by plain first-order autograd: the
        gradient penalty needs no double backward and compiles.
        """
        derivatives = []
        for w, b in self.layers[:-1]:
            z = F.linear(x, w, b)
            x = self.act(z)
            rows = x[grad_rows]
            if self.activation is nn.Tanh:
                derivatives.append(1 - rows * rows)
            else:
                derivatives.append((z[grad_rows] > 0).to(rows.dtype))
        w, b = self.layers[-1]
        out = F.linear(x, w, b)
        if w.shape[0] != 1:
            raise Unsupported("the input gradient is written for a scalar-output network")
        n = grad_rows.stop - grad_rows.start
        grad = w.expand(n, w.shape[1]).to(x.dtype)
        for (w_in, _), deriv in zip(reversed(self.layers[:-1]), reversed(derivatives), strict=True):
            grad = (grad * deriv) @ w_in.to(grad.dtype)
        return out, grad


def _normalizer(module: nn.Module | None) -> Callable[[Tensor], Tensor]:
    if module is None:
        return lambda x: x
    if not isinstance(module, InputNormalizer):
        raise Unsupported(f"normaliser {type(module).__name__} is not an InputNormalizer")
    return module  # its forward is already plain tensor math on its buffers


class _GoalNet:
    """A :class:`~torchrl_gofar.networks.GoalConditionedMLP` as plain tensor calls."""

    def __init__(self, net: nn.Module) -> None:
        if not isinstance(net, GoalConditionedMLP):
            raise Unsupported(f"network {type(net).__name__} is not a GoalConditionedMLP")
        if net.extra_scale != 1.0:
            raise Unsupported("extra inputs are not used by the covered methods")
        self.net = net
        self.chain = _Chain.from_module(net.mlp)
        self.obs_norm = _normalizer(net.obs_normalizer)
        self.goal_norm = _normalizer(net.goal_normalizer)

    def inputs(self, observation: Tensor, goal: Tensor) -> Tensor:
        return torch.cat([self.obs_norm(observation), self.goal_norm(goal)], -1)

    def output(self, out: Tensor) -> Tensor:
        if self.net.tanh_output:
            out = self.net.out_scale * torch.tanh(out)
        return out

    def __call__(self, observation: Tensor, goal: Tensor, chain: _Chain | None = None) -> Tensor:
        return self.output((chain or self.chain)(self.inputs(observation, goal)))


def _target_chain(chain: _Chain, module: nn.Module, target_params) -> _Chain:
    """The chain of ``module`` with its weights read from a TorchRL target-params TensorDict."""
    names = {id(p): n for n, p in module.named_parameters()}
    layers = []
    for w, b in chain.layers:
        pair = []
        for t in (w, b):
            if t is None:
                pair.append(None)
                continue
            # TorchRL keys a TensorDictModule's parameters under "module"
            key = ("module", *names[id(t)].split("."))
            pair.append(target_params.get(key))
        layers.append(tuple(pair))
    return chain.with_weights(layers)


def _tensordict_module(module) -> nn.Module:
    inner = getattr(module, "module", None)
    if inner is None:
        raise Unsupported(f"{type(module).__name__} is not a TensorDictModule")
    return inner


# --------------------------------------------------------------------------- GoFAR


class FastGoFARStep:
    """GoFAR's update (every variant with a deterministic actor) on plain tensors.

    Built by :func:`make_fast_step`; ``sample`` / ``discriminator_step`` /
    ``update`` mirror the :class:`~torchrl_gofar.training.OfflineAlgorithm`
    methods the trainer calls.
    """

    def __init__(
        self,
        algorithm,
        sampler: PackedSampler,
        *,
        precision: str = "fp32",
        compile: bool = False,
    ) -> None:
        from torchrl_gofar.objectives import (
            GoalDiscriminatorLoss,
            GoalDiscriminatorReward,
            GoFARLoss,
        )

        loss = algorithm.loss
        if not isinstance(loss, GoFARLoss):
            raise Unsupported(f"{type(loss).__name__} is not a GoFARLoss")
        if loss.actor_loss_type != "mse":
            raise Unsupported("probabilistic actors (actor_loss='nll') use the TensorDict path")
        self.algorithm = algorithm
        self.sampler = sampler
        self.precision = precision
        self.device = sampler.device
        self.loss = loss
        self.actor = _GoalNet(_tensordict_module(loss.actor_network))
        value_module = _tensordict_module(loss.value_network)
        self.value = _GoalNet(value_module)
        self.target_value = (
            _target_chain(self.value.chain, value_module, loss.target_value_network_params)
            if loss.delay_value
            else None
        )
        # the estimator's float32 gamma, so r + gamma (1 - term) V(s') rounds as TD(0) does
        self.gamma = loss.value_estimator.gamma.detach().to(self.device, torch.float32)
        self.disc = None
        disc_loss = algorithm.discriminator_loss
        if disc_loss is not None:
            if not isinstance(disc_loss, GoalDiscriminatorLoss) or disc_loss.reduction != "mean":
                raise Unsupported("only a GoalDiscriminatorLoss with reduction='mean' is covered")
            reward = algorithm.reward
            if not isinstance(reward, GoalDiscriminatorReward) or reward.clip is not None:
                raise Unsupported("only an unclipped GoalDiscriminatorReward is covered")
            if reward.discriminator is not disc_loss.discriminator_network:
                raise Unsupported("the reward does not read the trained discriminator")
            keys = (disc_loss.tensor_keys.achieved_goal, disc_loss.tensor_keys.desired_goal)
            if tuple(disc_loss.discriminator_network.in_keys) != keys:
                raise Unsupported("the discriminator reads other keys than (achieved, desired)")
            self.disc = _Chain.from_module(_tensordict_module(disc_loss.discriminator_network))
            self.disc_norm = _normalizer(disc_loss.input_normalizer)
            self.reward_norm = _normalizer(reward.input_normalizer)
            self.gp_coeff = disc_loss.gradient_penalty_coeff
            self.gp_target = disc_loss.gradient_penalty_target
            self.use_gp = disc_loss._use_gradient_penalty
        elif algorithm.reward is not None:
            raise Unsupported("a reward module without a discriminator loss")
        self._disc_losses = self._discriminator_losses
        self._main = self._main_losses
        if compile:
            self._disc_losses = torch.compile(self._discriminator_losses, dynamic=False)
            self._main = torch.compile(self._main_losses, dynamic=False)
        self._last_disc: dict[str, Tensor] | None = None

    # -- the pieces -------------------------------------------------------------
    def sample(self) -> FastBatch:
        return self.sampler.sample()

    def _discriminator_losses(
        self, achieved_goal: Tensor, goal: Tensor, eps: Tensor
    ) -> tuple[Tensor, dict[str, Tensor]]:
        from torchrl_gofar.objectives.discriminator import discriminator_bce, gradient_penalty

        ag, g = self.disc_norm(achieved_goal), self.disc_norm(goal)
        n = ag.shape[0]
        # positives (g, g), data pairs (ag, g) and interpolates, in one call
        pairs = [torch.cat([g, g], -1), torch.cat([ag, g], -1)]
        if self.use_gp:
            pairs.append(torch.cat([eps * g + (1 - eps) * ag, g], -1))
        x = torch.cat(pairs, 0)
        with autocast_context(self.precision, self.device):
            if self.use_gp:
                logits, grad = self.disc.with_input_grad(x, slice(2 * n, 3 * n))
            else:
                logits, grad = self.disc(x), None
        logits = logits.float().reshape(-1)
        pos, neg = logits[:n], logits[n : 2 * n]
        loss = discriminator_bce(pos, neg).mean()
        if grad is not None:
            loss_gp = self.gp_coeff * gradient_penalty(grad.float(), self.gp_target).mean()
        else:
            loss_gp = torch.zeros_like(loss)
        pos, neg = pos.detach(), neg.detach()
        stats = {
            "loss_discriminator": loss.detach(),
            "loss_gradient_penalty": loss_gp.detach(),
            "accuracy_positive": (pos > 0).float().mean(),
            "accuracy_negative": (neg < 0).float().mean(),
            "logits_positive": pos.mean(),
            "logits_negative": neg.mean(),
        }
        return loss + loss_gp, stats

    def _main_losses(self, b: FastBatch) -> tuple[Tensor, dict[str, Tensor]]:
        from torchrl_gofar.objectives.gofar import (
            gofar_diagnostics,
            gofar_dual_objective,
            gofar_policy_weights,
            squared_action_error,
        )

        loss = self.loss
        n = b.observation.shape[0]
        with autocast_context(self.precision, self.device):
            if self.disc is not None:
                with torch.no_grad():
                    x = torch.cat([self.reward_norm(b.achieved_goal), self.reward_norm(b.goal)], -1)
                    reward = self.disc(x).float()
            else:
                reward = b.reward
            # V(s), V(s0) (and V(s') without a target network) in one call
            states = [b.observation, b.initial_observation]
            if self.target_value is None:
                states.append(b.next_observation)
            goals = b.goal.repeat(len(states), 1)
            values = self.value(torch.cat(states, 0), goals).float()
            value, value_initial = values[:n], values[n : 2 * n]
            if self.target_value is None:
                next_value = values[2 * n :]
            else:
                with torch.no_grad():
                    next_value = self.value(
                        b.next_observation, b.goal, chain=self.target_value
                    ).float()
            pred = self.actor(b.observation, b.goal).float()
        residual = reward + self.gamma * b.not_terminated * next_value - value
        loss_value = gofar_dual_objective(
            value_initial, residual, loss.divergence, gamma=self.gamma, dual_scale=loss.dual_scale
        )
        weight = gofar_policy_weights(residual, loss.divergence, loss.max_weight)
        per_sample = squared_action_error(pred, b.action, loss.action_reduction)
        loss_actor = (weight.squeeze(-1) * per_sample).mean()
        stats = {"loss_value": loss_value.detach(), "loss_actor": loss_actor.detach()}
        stats.update(
            gofar_diagnostics(
                residual,
                value,
                value_initial,
                weight,
                reward,
                self.gamma,
                loss._quantile_levels.to(residual.device),
            )
        )
        return loss_value + loss_actor, stats

    # -- the trainer's interface ------------------------------------------------
    def discriminator_step(self, batch: FastBatch) -> dict[str, Tensor] | None:
        if self.disc is None:
            return None
        # drawn outside the compiled region: the eager RNG stream, as GoalDiscriminatorLoss
        eps = torch.rand(batch.goal.shape[0], 1, device=self.device)
        total, stats = self._disc_losses(batch.achieved_goal, batch.goal, eps)
        opt = self.algorithm.discriminator_optimizer
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
        self._last_disc = stats
        return stats

    def update(self, batch: FastBatch, step: int) -> dict[str, Tensor]:
        algo = self.algorithm
        algo._apply_lr_schedule(step)
        if algo.discriminator_cycle is None:
            self.discriminator_step(batch)
        disc = self._last_disc
        total, stats = self._main(batch)
        algo.optimizer.zero_grad(set_to_none=True)
        total.backward()
        algo.optimizer.step()
        if algo.target_updater is not None and (step + 1) % algo.target_update_every == 0:
            algo.target_updater.step()
        if disc is not None:
            stats.update({f"discriminator/{k}": v for k, v in disc.items()})
        return stats


# --------------------------------------------------------------------------- factory

_FAST_STEPS: dict[str, type] = {}


def make_fast_step(
    algorithm,
    dataset,
    relabel: HindsightRelabel,
    batch_size: int,
    *,
    device: torch.device | str = "cpu",
    precision: str = "fp32",
    compile: bool = False,
) -> tuple[Any | None, str]:
    """``(step, reason)``: the fast update of ``algorithm``, or ``(None, why not)``.

    Covered: the GoFAR family (``gofar``, ``gofar_her``, ``gofar_binary``,
    ``gofar_kl``, ``gofar_paper``; any f-divergence) built by
    :func:`~torchrl_gofar.training.build_algorithm`.
    """
    from torchrl_gofar.objectives import GoFARLoss

    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}.")
    try:
        if not isinstance(algorithm.loss, GoFARLoss):
            raise Unsupported(
                f"no fast path for {algorithm.name} ({type(algorithm.loss).__name__})"
            )
        sampler = PackedSampler(dataset, relabel, batch_size, device)
        return FastGoFARStep(algorithm, sampler, precision=precision, compile=compile), ""
    except Unsupported as why:
        return None, str(why)
