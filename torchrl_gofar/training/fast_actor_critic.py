"""The baselines on the fast path: WGCSL, DDPG+HER, ActionableModel and GCSL updates on plain tensors.

The costliest baselines of the comparison (an actor, a critic and both their
targets). As for GoFAR (:mod:`~torchrl_gofar.training.fast`), only how the
networks are evaluated and how batches are gathered changes: the parameters,
optimiser, target updater and the loss formulas (e.g.
:func:`~torchrl_gofar.objectives.wgcsl.wgcsl_weights`, which ``WGCSLLoss``
itself calls) are the method's own. Forwards of the plain path that compute
the same numbers twice are shared: the actor's ``pi(s)`` of WGCSL's regression
is the deterministic action of its ``"policy"`` advantage, and DDPG's
``pi(s)`` feeds both its actor loss and its action penalty.

Covered, with the library's networks (deterministic actor, a
``GoalConditionedCritic``), one run or K stacked members:

* :class:`FastWGCSLStep`: :class:`~torchrl_gofar.objectives.WGCSLLoss` with
  ``actor_loss="mse"``, ``loss_function="l2"``, ``reduction="mean"`` (the
  ``wgcsl`` config; either advantage form, targets on or off);
* :class:`FastDDPGStep`: :class:`~torchrl_gofar.objectives.HERDDPGLoss`
  (the ``ddpg`` config) with ``loss_function="l2"`` and ``reduction="mean"``;
* :class:`FastAMStep`: :class:`~torchrl_gofar.objectives.ActionableModelLoss`
  (the ``am`` config: conservative term over uniform random actions, goal
  chaining on or off) with ``loss_function="l2"`` and ``reduction="mean"``;
  the random actions are drawn outside the compiled region, from the global
  RNG (a member's own stream when stacked), after the batch, as the loss draws them;
* :class:`FastGCSLStep`: :class:`~torchrl_gofar.objectives.GCSLLoss` with a
  deterministic actor (the ``gcsl`` config), ``reduction="mean"``: no critic.

The equivalence with the TensorDict path is ``tests/test_fast_path.py``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchrl_gofar.training.fast_members import StackedMembers
from torchrl_gofar.training.fast_networks import (
    Unsupported,
    _Chain,
    _GoalNet,
    _target_tensors,
    _tensordict_module,
)
from torchrl_gofar.training.fast_sampler import FastBatch, PackedSampler

__all__ = ["FastAMStep", "FastDDPGStep", "FastGCSLStep", "FastWGCSLStep"]


class _FastActorCriticStep(StackedMembers):
    """An actor, a critic ``Q(s, a; g)`` and their optional targets, stepped by one optimiser.

    Subclasses name the loss's critic attributes (:attr:`_critic_attr`,
    :attr:`_critic_delay`; ``None`` for an actor alone), check the loss
    (:meth:`_check`) and write :meth:`_main_losses`, returning
    ``(total, [stats per member])``.
    """

    _main_networks = ("actor", "critic")
    _critic_attr: str | None = "qvalue_network"
    _critic_delay = "delay_qvalue"

    def __init__(
        self,
        algorithms: list,
        samplers: list[PackedSampler],
        *,
        precision: str = "fp32",
        compile: bool = False,
        generators: list[torch.Generator | None] | None = None,
    ) -> None:
        from torchrl_gofar.training.fast import autocast_context

        self._init_members(algorithms, samplers, precision, generators)
        for a in self.algorithms:
            self._check(a)
            if a.discriminator_loss is not None or a.reward is not None:
                raise Unsupported(f"{a.name} with a learned reward is not covered")
            if a.exclude_terms:
                raise Unsupported("excluded loss terms are not covered")
        self._autocast = lambda: autocast_context(precision, self.device)
        loss = self.loss
        self.actor = _GoalNet(_tensordict_module(loss.actor_network))
        self.critic = None
        if self._critic_attr is not None:
            self.critic = _GoalNet(_tensordict_module(getattr(loss, self._critic_attr)))
        self.target_actor = self.target_critic = None
        for name, chain in self._member_chains(self.algorithm).items():
            if name.startswith("target_"):
                setattr(
                    self,
                    name,
                    getattr(self, name.removeprefix("target_")).chain.with_weights(chain),
                )
        if self.critic is not None:
            # the estimator's float32 gamma: r + gamma (1 - term) Q(s', a') rounds as TD(0) does
            self.gamma = loss.value_estimator.gamma.detach().to(self.device, torch.float32)
        self.disc = None
        self.optimizer = self.algorithm.optimizer
        self.discriminator_optimizer = None
        if self.members is not None:
            self._stack()
        self._main = self._main_losses
        self._clone_stats = False
        if compile:
            # as FastGoFARStep: CUDA graphs on a GPU (outputs cloned before the next replay)
            mode = "reduce-overhead" if self.device.type == "cuda" else None
            self._clone_stats = mode is not None
            self._main = torch.compile(self._main_losses, dynamic=False, mode=mode)

    def _check(self, algorithm) -> None:
        raise NotImplementedError

    def _main_losses(self, b: FastBatch, *draws: Tensor) -> tuple[Tensor, list[dict[str, Tensor]]]:
        raise NotImplementedError

    def _draws(self, batch: FastBatch) -> tuple[Tensor, ...]:
        """Random tensors the losses need, drawn eagerly (outside a compiled region)."""
        return ()

    # -- stacked members ------------------------------------------------------------
    def _member_chains(self, algorithm) -> dict[str, list[tuple]]:
        loss, chains = algorithm.loss, {}
        networks = (("actor", "actor_network", "delay_actor"),)
        if self._critic_attr is not None:
            networks += (("critic", self._critic_attr, self._critic_delay),)
        for name, attr, delay in networks:
            module = _tensordict_module(getattr(loss, attr))
            chain = _Chain.from_module(module.mlp)
            chains[name] = chain.layers
            if getattr(loss, delay, False):
                chains[f"target_{name}"] = _target_tensors(
                    chain, module, getattr(loss, f"target_{attr}_params")
                )
        return chains

    def _install_stacked(self, stacked: dict[str, list[tuple]]) -> None:
        for name in self._main_networks:
            net = getattr(self, name)
            net.chain = net.chain.with_weights(stacked[name])
            if f"target_{name}" in stacked:
                setattr(self, f"target_{name}", net.chain.with_weights(stacked[f"target_{name}"]))

    def _per_member(self, columns: dict[str, Tensor]) -> list[dict[str, Tensor]]:
        """``[K]`` columns (scalars for one run) as one stats dict per member."""
        if self.members is None:
            return [columns]
        return [{k: v[i] for k, v in columns.items()} for i in range(self.members)]

    def _bootstrap(self, b: FastBatch) -> tuple[Tensor, Tensor]:
        """``(r + gamma (1 - terminated) Q'(s', pi'(s')), Q'(s', pi'(s')))``, unclamped.

        The targets where delayed, else the online networks.
        """
        with torch.no_grad():
            next_action = self.actor(b.next_observation, b.goal, chain=self.target_actor)
            next_q = self.critic(
                b.next_observation, b.goal, next_action.float(), chain=self.target_critic
            ).float()
        return b.reward + self.gamma * b.not_terminated * next_q, next_q

    def _frozen_critic(self) -> _Chain:
        """The critic with its weights detached: an actor loss through it moves only the actor."""
        return self.critic.chain.with_weights(
            [(w.detach(), None if c is None else c.detach()) for w, c in self.critic.chain.layers]
        )

    # -- the trainer's interface -----------------------------------------------------
    def discriminator_step(self, batch: FastBatch) -> None:
        return None  # no discriminator (never due)

    def update(self, batch: FastBatch, step: int):
        """One update; the stats of the run (a list of K dicts for stacked members)."""
        algo = self.algorithm
        self._apply_lr_schedules(step)
        total, stats = self._main(batch, *self._draws(batch))
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        if self._clone_stats:
            stats = [{k: v.clone() for k, v in member.items()} for member in stats]
        if algo.target_updater is not None and (step + 1) % algo.target_update_every == 0:
            self._soft_update()
        return stats[0] if self.members is None else stats


class FastWGCSLStep(_FastActorCriticStep):
    """WGCSL's update (``WGCSLLoss`` through ``OfflineAlgorithm.update``) on plain tensors."""

    def _check(self, algorithm) -> None:
        from torchrl_gofar.objectives import WGCSLLoss

        loss = algorithm.loss
        if not isinstance(loss, WGCSLLoss):
            raise Unsupported(f"{type(loss).__name__} is not a WGCSLLoss")
        if loss.actor_loss_type != "mse":
            raise Unsupported("probabilistic actors (actor_loss='nll') use the TensorDict path")
        if loss.loss_function != "l2" or loss.reduction != "mean":
            raise Unsupported("only loss_function='l2' with reduction='mean' is covered")

    def _main_losses(self, b: FastBatch) -> tuple[Tensor, list[dict[str, Tensor]]]:
        from torchrl_gofar.objectives._common import clamp_target
        from torchrl_gofar.objectives.wgcsl import wgcsl_weights

        loss = self.loss
        with self._autocast():
            target, _ = self._bootstrap(b)
            pred = self.actor(b.observation, b.goal).float()
            q = self.critic(b.observation, b.goal, b.action).float()
            if loss.advantage_type == "policy":
                with torch.no_grad():  # Q(s, pi(s)): pi(s) is the regression's own forward
                    baseline = self.critic(b.observation, b.goal, pred.detach()).float()
            else:
                baseline = q.detach()
        target = clamp_target(target, loss.target_bounds, self.gamma)
        loss_qvalue = (q - target).pow(2).squeeze(-1).mean(-1)
        advantage = (target - baseline).squeeze(-1)
        offset = b.goal_offset if loss.use_offset_weight else None
        weight = wgcsl_weights(advantage, offset, self.gamma, loss.max_weight)
        loss_actor = (weight * (pred - b.action).pow(2).sum(-1)).mean(-1)
        stats = self._per_member(
            {
                "loss_qvalue": loss_qvalue.detach(),
                "loss_actor": loss_actor.detach(),
                "weight_mean": weight.mean(-1),
                "advantage_mean": advantage.mean(-1),
                "qvalue_mean": q.detach().squeeze(-1).mean(-1),
                "target_mean": target.squeeze(-1).mean(-1),
            }
        )
        return (loss_qvalue + loss_actor).sum(), stats


class FastDDPGStep(_FastActorCriticStep):
    """DDPG+HER's update (``HERDDPGLoss`` through ``OfflineAlgorithm.update``) on plain tensors."""

    _critic_attr = "value_network"
    _critic_delay = "delay_value"

    def _check(self, algorithm) -> None:
        from torchrl_gofar.objectives.ddpg_her import HERDDPGLoss

        loss = algorithm.loss
        if not isinstance(loss, HERDDPGLoss):
            raise Unsupported(f"{type(loss).__name__} is not a HERDDPGLoss")
        if loss.loss_function != "l2" or loss.reduction != "mean":
            raise Unsupported("only loss_function='l2' with reduction='mean' is covered")

    def _main_losses(self, b: FastBatch) -> tuple[Tensor, list[dict[str, Tensor]]]:
        loss = self.loss
        frozen = self._frozen_critic()  # DDPGLoss: the actor's loss moves only the actor
        with self._autocast():
            target, _ = self._bootstrap(b)
            q = self.critic(b.observation, b.goal, b.action).float()
            pred = self.actor(b.observation, b.goal).float()
            q_pi = self.critic(b.observation, b.goal, pred, chain=frozen).float()
        if loss.target_clamp is not None:  # ClampedTD0Estimator's clamp
            target = target.clamp(*loss.target_clamp)
        pred_value, target = q.squeeze(-1), target.squeeze(-1)
        loss_value = (pred_value - target).pow(2).mean(-1)
        loss_actor = (-q_pi.squeeze(-1)).mean(-1)
        loss_l2 = loss.action_l2 * (pred / loss.max_action).pow(2).mean(-1).mean(-1)
        stats = self._per_member(
            {
                "loss_actor": loss_actor.detach(),
                "loss_value": loss_value.detach(),
                "loss_action_l2": loss_l2.detach(),
                "pred_value_max": pred_value.detach().amax(-1),
                "target_value_max": target.amax(-1),
            }
        )
        return (loss_value + loss_actor + loss_l2).sum(), stats


class FastAMStep(_FastActorCriticStep):
    """ActionableModel's update (``ActionableModelLoss`` through ``OfflineAlgorithm.update``)."""

    def _check(self, algorithm) -> None:
        from torchrl_gofar.objectives import ActionableModelLoss

        loss = algorithm.loss
        if not isinstance(loss, ActionableModelLoss):
            raise Unsupported(f"{type(loss).__name__} is not an ActionableModelLoss")
        if loss.loss_function != "l2" or loss.reduction != "mean":
            raise Unsupported("only loss_function='l2' with reduction='mean' is covered")
        if loss.generator is not None:
            raise Unsupported("a loss with its own random-action generator is not covered")

    def _public_chaining(self) -> bool:
        return self.loss.goal_chaining and self.loss.chain_target == "public"

    def _draws(self, batch: FastBatch) -> tuple[Tensor, ...]:
        from torchrl_gofar.objectives.actionable_model import public_chain_index

        # as ActionableModelLoss.forward, after the batch: the public chaining's shuffle of the
        # second half (ActionableModelLoss.chain_index), then the random actions U(low, high),
        # [B, N, action_dim] (ActionableModelLoss.random_actions)
        loss, action = self.loss, batch.action
        n = action.shape[-2]
        perms = []
        u = []
        for g in self.generators:
            if self._public_chaining():
                perms.append(public_chain_index(n, g).to(action.device))
            shape = (n, loss.num_random_actions, action.shape[-1])
            u.append(torch.rand(shape, device=action.device, dtype=action.dtype, generator=g))
        stack = (lambda xs: xs[0]) if self.members is None else torch.stack
        low = loss.action_low.to(device=action.device, dtype=action.dtype)
        high = loss.action_high.to(device=action.device, dtype=action.dtype)
        random_actions = low + (high - low) * stack(u)
        return (random_actions, stack(perms)) if perms else (random_actions,)

    def _main_losses(
        self, b: FastBatch, random_actions: Tensor, chain_index: Tensor | None = None
    ) -> tuple[Tensor, list[dict[str, Tensor]]]:
        from torchrl_gofar.goal_sources import RANDOM_GOAL_SOURCE
        from torchrl_gofar.objectives._common import clamp_target

        loss = self.loss
        n, num = b.observation.shape[-2], random_actions.shape[-2]
        chain = None
        goal = b.goal  # the goal the critic, conservative and actor terms see
        if chain_index is not None:  # the public code's chaining: the 2nd half's goals shuffled
            index = chain_index.unsqueeze(-1).expand(*chain_index.shape, goal.shape[-1])
            goal = goal.gather(-2, index)
            chain = (torch.arange(n, device=goal.device) >= n // 2).unsqueeze(-1)
        elif loss.goal_chaining:
            chain = (b.goal_source == RANDOM_GOAL_SOURCE).unsqueeze(-1)
        frozen = self._frozen_critic()
        lead = b.observation.shape[:-2]

        def per_action(x: Tensor) -> Tensor:  # [.., B, dim] -> [.., B * N, dim], each row N times
            return x.unsqueeze(-2).expand(*lead, n, num, x.shape[-1]).reshape(*lead, n * num, -1)

        with self._autocast():
            target, next_q = self._bootstrap(b)  # the next state keeps the row's own goal
            q = self.critic(b.observation, goal, b.action).float()
            if chain_index is not None:  # Q(s, a, g_c), detached, as the chained rows' reward
                reward = torch.where(chain, q.detach(), b.reward)
                target = reward + self.gamma * b.not_terminated * next_q
            q_rand = self.critic(
                per_action(b.observation),
                per_action(goal),
                random_actions.reshape(*lead, n * num, -1),
            ).float()
            pred = self.actor(b.observation, goal).float()
            q_pi = self.critic(b.observation, goal, pred, chain=frozen).float()
        if chain is not None and loss.chain_target == "next_q":
            target = torch.where(chain, next_q, target)
        target = clamp_target(target, loss.target_bounds, self.gamma)
        loss_qvalue = (q - target).pow(2).squeeze(-1).mean(-1)
        q_rand = q_rand.reshape(*lead, n, num)
        per_state = (torch.softmax(q_rand.detach(), dim=-1) * q_rand).sum(-1)
        if loss.subtract_data_q:
            per_state = per_state - q.squeeze(-1)
        conservative = per_state.mean(-1)
        loss_conservative = loss.conservative_coeff * conservative
        loss_actor = (-q_pi.squeeze(-1)).mean(-1)
        chain_fraction = torch.zeros_like(loss_actor)
        if chain is not None:  # [.., B, 1]; the public chaining's is the same for every member
            chain_fraction = chain_fraction + chain.float().squeeze(-1).mean(-1)
        stats = self._per_member(
            {
                "loss_qvalue": loss_qvalue.detach(),
                "loss_conservative": loss_conservative.detach(),
                "loss_actor": loss_actor.detach(),
                "pred_value": q.detach().squeeze(-1).mean(-1),
                "target_value": target.squeeze(-1).mean(-1),
                "conservative_q": conservative.detach(),
                "chain_fraction": chain_fraction,
                "random_q_mean": q_rand.detach().mean((-2, -1)),
            }
        )
        return (loss_qvalue + loss_conservative + loss_actor).sum(), stats


class FastGCSLStep(_FastActorCriticStep):
    """GCSL's update (``GCSLLoss`` through ``OfflineAlgorithm.update``) on plain tensors."""

    _main_networks = ("actor",)
    _critic_attr = None

    def _check(self, algorithm) -> None:
        from torchrl_gofar.objectives import GCSLLoss

        loss = algorithm.loss
        if not isinstance(loss, GCSLLoss):
            raise Unsupported(f"{type(loss).__name__} is not a GCSLLoss")
        if loss.actor_loss_type != "mse":
            raise Unsupported("probabilistic actors (actor_loss='nll') use the TensorDict path")
        if loss.reduction != "mean":
            raise Unsupported("only reduction='mean' is covered")

    def _main_losses(self, b: FastBatch) -> tuple[Tensor, list[dict[str, Tensor]]]:
        with self._autocast():
            pred = self.actor(b.observation, b.goal).float()
        loss_actor = (pred - b.action).pow(2).sum(-1).mean(-1)
        return loss_actor.sum(), self._per_member({"loss_actor": loss_actor.detach()})
