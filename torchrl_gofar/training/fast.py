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

The pieces live in sibling modules: the packed table and sampler in
:mod:`~torchrl_gofar.training.fast_sampler`, the functional network chains
in :mod:`~torchrl_gofar.training.fast_networks`, the stacked-members
machinery (K seeds as one update) in
:mod:`~torchrl_gofar.training.fast_members`; this module holds the GoFAR
step itself, its precision / compile handling and the factories.

:func:`make_fast_step` returns ``None`` with the reason when a method or a
custom network is not covered; the trainer then uses the TensorDict path.
The equivalence is a test (``tests/test_fast_path.py``): N updates through
either path give the same parameters to float tolerance.

``precision="bf16"`` runs the network calls under ``torch.autocast`` in
bfloat16 (weights, optimiser state and the loss arithmetic stay float32).
"""

from __future__ import annotations

import contextlib

import torch
from torch import Tensor

from torchrl_gofar.data import HindsightRelabel
from torchrl_gofar.training.fast_members import StackedMembers
from torchrl_gofar.training.fast_networks import _ACTIVATIONS as _ACTIVATIONS  # re-export
from torchrl_gofar.training.fast_networks import (
    Unsupported,
    _Chain,
    _GoalNet,
    _normalizer,
    _target_tensors,
    _tensordict_module,
)
from torchrl_gofar.training.fast_networks import _linear as _linear  # re-export
from torchrl_gofar.training.fast_sampler import FastBatch, PackedSampler

__all__ = [
    "FastBatch",
    "FastGoFARStep",
    "PRECISIONS",
    "PackedSampler",
    "autocast_context",
    "make_fast_step",
    "make_stacked_step",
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


def _rows(x: Tensor, start: int, stop: int | None = None) -> Tensor:
    return x[..., start:stop, :]


# --------------------------------------------------------------------------- GoFAR


class FastGoFARStep(StackedMembers):
    """GoFAR's update (every variant with a deterministic actor) on plain tensors.

    Built by :func:`make_fast_step` for one run, or by
    :func:`make_stacked_step` for K runs trained in one process: then each
    network's weights are stacked ``[K, ...]`` (one batched matmul per layer
    for all members), every member has its own batches (its own RNG stream),
    its own loss and its own Adam state (Adam is elementwise, so one fused
    Adam over the stacked tensors is K independent Adams), and
    :meth:`sync_to_members` writes the weights and optimiser states back into
    the members' own modules and optimisers for evaluation and checkpoints.

    ``sample`` / ``discriminator_step`` / ``update`` mirror the
    :class:`~torchrl_gofar.training.OfflineAlgorithm` methods the trainer calls.
    """

    def __init__(
        self,
        algorithms: list,
        samplers: list[PackedSampler],
        *,
        precision: str = "fp32",
        compile: bool = False,
        generators: list[torch.Generator | None] | None = None,
    ) -> None:
        from torchrl_gofar.objectives import GoFARLoss

        self._init_members(algorithms, samplers, precision, generators)
        algorithm, loss = self.algorithm, self.loss
        for a in algorithms:
            if not isinstance(a.loss, GoFARLoss):
                raise Unsupported(f"{type(a.loss).__name__} is not a GoFARLoss")
        if loss.actor_loss_type != "mse":
            raise Unsupported("probabilistic actors (actor_loss='nll') use the TensorDict path")
        self.actor = _GoalNet(_tensordict_module(loss.actor_network))
        value_module = _tensordict_module(loss.value_network)
        self.value = _GoalNet(value_module)
        self.target_value = (
            self.value.chain.with_weights(
                _target_tensors(self.value.chain, value_module, loss.target_value_network_params)
            )
            if loss.delay_value
            else None
        )
        # the estimator's float32 gamma, so r + gamma (1 - term) V(s') rounds as TD(0) does
        self.gamma = loss.value_estimator.gamma.detach().to(self.device, torch.float32)
        self._setup_discriminator(algorithm)
        self.optimizer = algorithm.optimizer
        self.discriminator_optimizer = algorithm.discriminator_optimizer
        if self.members is not None:
            self._stack()
        self._setup_compile(compile)
        self._last_disc: list[dict[str, Tensor]] | None = None

    def _setup_discriminator(self, algorithm) -> None:
        """The learned reward's discriminator as a chain, its normalisers and penalty settings."""
        from torchrl_gofar.objectives import GoalDiscriminatorLoss, GoalDiscriminatorReward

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

    def _setup_compile(self, compile: bool) -> None:
        """The loss functions the updates call: ``torch.compile``-d ones with ``compile=True``."""
        self._disc_losses = self._discriminator_losses
        self._main = self._main_losses
        self._clone_stats = False
        if compile:
            # on a GPU, "reduce-overhead" replays each compiled forward / backward as a CUDA
            # graph (one launch); its outputs live in the graph's buffers, so the stats are
            # cloned before the next replay overwrites them. NOT yet run on a GPU.
            mode = "reduce-overhead" if self.device.type == "cuda" else None
            self._clone_stats = mode is not None
            self._disc_losses = torch.compile(self._discriminator_losses, dynamic=False, mode=mode)
            self._main = torch.compile(self._main_losses, dynamic=False, mode=mode)

    # -- the pieces -------------------------------------------------------------
    def _split(self, x: Tensor) -> list[Tensor]:
        return [x] if self.members is None else list(x.unbind(0))

    def _discriminator_losses(
        self, achieved_goal: Tensor, goal: Tensor, eps: Tensor
    ) -> tuple[Tensor, list[dict[str, Tensor]]]:
        from torchrl_gofar.objectives.discriminator import discriminator_bce, gradient_penalty

        ag, g = self.disc_norm(achieved_goal), self.disc_norm(goal)
        n = ag.shape[-2]
        # positives (g, g), data pairs (ag, g) and interpolates, in one call
        pairs = [torch.cat([g, g], -1), torch.cat([ag, g], -1)]
        if self.use_gp:
            pairs.append(torch.cat([eps * g + (1 - eps) * ag, g], -1))
        x = torch.cat(pairs, -2)
        with autocast_context(self.precision, self.device):
            if self.use_gp:
                logits, grad = self.disc.with_input_grad(x, slice(2 * n, 3 * n))
            else:
                logits, grad = self.disc(x), None
        logits = logits.float().squeeze(-1)
        grads = self._split(grad) if grad is not None else None
        total, stats = 0, []
        for k, member_logits in enumerate(self._split(logits)):
            pos, neg = member_logits[:n], member_logits[n : 2 * n]
            loss = discriminator_bce(pos, neg).mean()
            if grads is not None:
                loss_gp = self.gp_coeff * gradient_penalty(grads[k].float(), self.gp_target).mean()
            else:
                loss_gp = torch.zeros_like(loss)
            total = total + loss + loss_gp
            pos, neg = pos.detach(), neg.detach()
            stats.append(
                {
                    "loss_discriminator": loss.detach(),
                    "loss_gradient_penalty": loss_gp.detach(),
                    "accuracy_positive": (pos > 0).float().mean(),
                    "accuracy_negative": (neg < 0).float().mean(),
                    "logits_positive": pos.mean(),
                    "logits_negative": neg.mean(),
                }
            )
        return total, stats

    def _main_losses(self, b: FastBatch) -> tuple[Tensor, list[dict[str, Tensor]]]:
        from torchrl_gofar.objectives.gofar import (
            gofar_diagnostics,
            gofar_dual_objective,
            gofar_policy_weights,
            squared_action_error,
        )

        loss = self.loss
        n = b.observation.shape[-2]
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
            goals = torch.cat([b.goal] * len(states), -2)
            values = self.value(torch.cat(states, -2), goals).float()
            value, value_initial = _rows(values, 0, n), _rows(values, n, 2 * n)
            if self.target_value is None:
                next_value = _rows(values, 2 * n)
            else:
                with torch.no_grad():
                    next_value = self.value(
                        b.next_observation, b.goal, chain=self.target_value
                    ).float()
            pred = self.actor(b.observation, b.goal).float()
        residual = reward + self.gamma * b.not_terminated * next_value - value
        per_sample = squared_action_error(pred, b.action, loss.action_reduction)
        total, stats = 0, []
        split = self._split
        levels = loss._quantile_levels.to(residual.device)
        for r, y, v, v0, e in zip(
            split(reward), split(residual), split(value), split(value_initial), split(per_sample),
            strict=True,
        ):  # fmt: skip
            # per member: a normalised divergence (KL's log-mean-exp) is over its own batch
            w = gofar_policy_weights(y, loss.divergence, loss.max_weight)
            loss_value = gofar_dual_objective(
                v0, y, loss.divergence, gamma=self.gamma, dual_scale=loss.dual_scale
            )
            loss_actor = (w.squeeze(-1) * e).mean()
            total = total + loss_value + loss_actor
            member = {"loss_value": loss_value.detach(), "loss_actor": loss_actor.detach()}
            member.update(gofar_diagnostics(y, v, v0, w, r, self.gamma, levels))
            stats.append(member)
        return total, stats

    # -- the trainer's interface ------------------------------------------------
    def _eps(self, n: int) -> Tensor:
        # drawn outside the compiled region, from each member's stream, as GoalDiscriminatorLoss
        eps = [torch.rand(n, 1, device=self.device, generator=g) for g in self.generators]
        return eps[0] if self.members is None else torch.stack(eps)

    def discriminator_step(self, batch: FastBatch):
        if self.disc is None:
            return None
        eps = self._eps(batch.goal.shape[-2])
        total, stats = self._disc_losses(batch.achieved_goal, batch.goal, eps)
        opt = self.discriminator_optimizer
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
        if self._clone_stats:
            stats = [{k: v.clone() for k, v in member.items()} for member in stats]
        self._last_disc = stats
        return stats[0] if self.members is None else stats

    def update(self, batch: FastBatch, step: int):
        """One update; the stats of the run (a list of K dicts for stacked members)."""
        algo = self.algorithm
        self._apply_lr_schedules(step)
        if algo.discriminator_cycle is None:
            self.discriminator_step(batch)
        disc = self._last_disc
        total, stats = self._main(batch)
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        if self._clone_stats:
            stats = [{k: v.clone() for k, v in member.items()} for member in stats]
        if algo.target_updater is not None and (step + 1) % algo.target_update_every == 0:
            self._soft_update()
        if disc is not None:
            for member, d in zip(stats, disc, strict=True):
                member.update({f"discriminator/{k}": v for k, v in d.items()})
        return stats[0] if self.members is None else stats


# --------------------------------------------------------------------------- factory


def _step_class(algorithm) -> type:
    """The fast step of ``algorithm``'s method; :class:`Unsupported` when there is none."""
    from torchrl_gofar.objectives import ActionableModelLoss, GCSLLoss, GoFARLoss, WGCSLLoss
    from torchrl_gofar.objectives.ddpg_her import HERDDPGLoss
    from torchrl_gofar.training.fast_actor_critic import (  # imports this module
        FastAMStep,
        FastDDPGStep,
        FastGCSLStep,
        FastWGCSLStep,
    )

    if isinstance(algorithm.loss, GoFARLoss):
        return FastGoFARStep
    if isinstance(algorithm.loss, WGCSLLoss):
        return FastWGCSLStep
    if isinstance(algorithm.loss, HERDDPGLoss):
        return FastDDPGStep
    if isinstance(algorithm.loss, GCSLLoss):
        return FastGCSLStep
    if isinstance(algorithm.loss, ActionableModelLoss):
        return FastAMStep
    raise Unsupported(f"no fast path for {algorithm.name} ({type(algorithm.loss).__name__})")


def make_fast_step(
    algorithm,
    dataset,
    relabel: HindsightRelabel,
    batch_size: int,
    *,
    device: torch.device | str = "cpu",
    precision: str = "fp32",
    compile: bool = False,
) -> tuple[StackedMembers | None, str]:
    """``(step, reason)``: the fast update of ``algorithm``, or ``(None, why not)``.

    Covered: the GoFAR family (``gofar``, ``gofar_her``, ``gofar_binary``,
    ``gofar_kl``, ``gofar_paper``; any f-divergence), ``wgcsl``, ``ddpg``, ``am`` and ``gcsl``
    (:mod:`~torchrl_gofar.training.fast_actor_critic`) built by
    :func:`~torchrl_gofar.training.build_algorithm`.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}.")
    try:
        cls = _step_class(algorithm)
        sampler = PackedSampler(dataset, relabel, batch_size, device)
        return cls([algorithm], [sampler], precision=precision, compile=compile), ""
    except Unsupported as why:
        return None, str(why)


def make_stacked_step(
    algorithms: list,
    dataset,
    relabels: list[HindsightRelabel],
    batch_size: int,
    generators: list[torch.Generator],
    *,
    device: torch.device | str = "cpu",
    precision: str = "fp32",
    compile: bool = False,
) -> tuple[StackedMembers | None, str]:
    """K members (same method and config, different seeds) trained as one stacked step.

    Member ``k`` samples and draws its gradient-penalty interpolates from
    ``generators[k]`` only (its relabel transform is pointed at it too), so it
    sees the batches a separate run with that RNG state would see.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}.")
    try:
        cls = _step_class(algorithms[0])
        samplers: list[PackedSampler] = []
        for algorithm, relabel, generator in zip(algorithms, relabels, generators, strict=True):
            if _step_class(algorithm) is not cls:
                raise Unsupported("stacked members must be one method")
            relabel.generator = generator
            if samplers:
                samplers.append(samplers[0].share(relabel, generator))
            else:
                samplers.append(
                    PackedSampler(dataset, relabel, batch_size, device, generator=generator)
                )
        step = cls(
            algorithms, samplers, precision=precision, compile=compile, generators=generators
        )
        return step, ""
    except Unsupported as why:
        return None, str(why)
