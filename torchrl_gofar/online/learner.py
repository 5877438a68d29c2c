"""The learning side of online DDPG+HER: networks, loss, optimiser and one update phase.

:class:`HERLearner` holds the :class:`~torchrl_gofar.networks.GoalNormalizer`,
the actor and critic, TorchRL's :class:`~torchrl.objectives.DDPGLoss` with
HER's target clamp and action penalty (:class:`HERDDPGLoss`, which lives in
:mod:`torchrl_gofar.objectives.ddpg_her`), the
:class:`~torchrl.objectives.SoftUpdate` of its target networks and the Adam
optimiser; :meth:`HERLearner.update` makes the gradient steps of one cycle.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.objectives import SoftUpdate

from torchrl_gofar.envs.registry import GoalTask, get_task
from torchrl_gofar.networks import GoalNormalizer, make_goal_actor_critic
from torchrl_gofar.objectives.ddpg_her import HERDDPGLoss
from torchrl_gofar.online.episode_buffer import EpisodeReplayBuffer

__all__ = ["HERLearner", "make_learner", "return_bounds"]


def return_bounds(task: str | GoalTask, gamma: float) -> tuple[float, float]:
    """Range of discounted returns of a task's sparse rewards.

    ``[-1/(1-gamma), 0]`` for {-1, 0} rewards (``return_offset == 1``: Fetch,
    HandReach) and ``[0, 1/(1-gamma)]`` for {0, 1} rewards.
    """
    horizon = 1.0 / (1.0 - gamma)
    return (-horizon, 0.0) if get_task(task).return_offset == 1.0 else (0.0, horizon)


@dataclass
class HERLearner:
    """Normaliser, networks, loss, target updater and optimiser of one DDPG+HER run."""

    normalizer: GoalNormalizer
    actor: TensorDictModule
    critic: TensorDictModule
    loss: HERDDPGLoss
    target_updater: SoftUpdate
    optimizer: torch.optim.Optimizer
    #: the target clamp (``None``: unclamped)
    bounds: tuple[float, float] | None

    def update(self, buffer: EpisodeReplayBuffer, steps: int) -> TensorDictBase | None:
        """``steps`` gradient steps on relabeled batches, then one soft target update.

        Each batch and its ``"next"`` are normalised before the loss; the
        total loss is actor + value (+ action penalty). Returns the loss
        output of the last step, or ``None`` (and no target update) if
        ``steps == 0``.
        """
        out = None
        for _ in range(steps):
            batch = buffer.sample()
            self.normalizer(batch)
            self.normalizer(batch.get("next"))
            out = self.loss(batch)
            total = out["loss_actor"] + out["loss_value"]
            if "loss_action_l2" in out.keys():
                total = total + out["loss_action_l2"]
            self.optimizer.zero_grad(set_to_none=True)
            total.backward()
            self.optimizer.step()
        if steps:
            self.target_updater.step()
        return out


def make_learner(
    task: GoalTask,
    *,
    hidden: Sequence[int],
    gamma: float,
    clip_target: bool,
    action_l2: float,
    tau: float,
    lr: float,
    actor_lr: float | None,
    max_action: float,
    device: torch.device,
) -> HERLearner:
    """Build a fresh :class:`HERLearner` (initialised from torch's global RNG) on ``device``."""
    normalizer = GoalNormalizer(task.obs_dim, task.goal_dim).to(device)
    actor, critic = make_goal_actor_critic(
        task.obs_dim,
        task.goal_dim,
        task.action_dim,
        hidden=hidden,
        max_action=max_action,
    )
    actor, critic = actor.to(device), critic.to(device)
    bounds = return_bounds(task, gamma) if clip_target else None
    loss = HERDDPGLoss(
        actor,
        critic,
        gamma=gamma,
        target_clamp=bounds,
        action_l2=action_l2,
        max_action=max_action,
    )
    target_updater = SoftUpdate(loss, tau=tau)
    optimizer = torch.optim.Adam(
        [
            {"params": list(loss.actor_network_params.values(True, True)), "lr": actor_lr or lr},
            {"params": list(loss.value_network_params.values(True, True)), "lr": lr},
        ]
    )
    return HERLearner(normalizer, actor, critic, loss, target_updater, optimizer, bounds)
