"""The learning side of online DDPG+HER: networks, loss, optimiser and one update phase.

:class:`HERLearner` holds the :class:`~torchrl_gofar.networks.GoalNormalizer`,
the actor and critic, TorchRL's :class:`~torchrl.objectives.DDPGLoss` with
HER's target clamp and action penalty (:class:`HERDDPGLoss`, which lives in
:mod:`torchrl_gofar.objectives.ddpg_her`), the
:class:`~torchrl.objectives.SoftUpdate` of its target networks and the Adam
optimiser; :meth:`HERLearner.update` makes the gradient steps of one cycle
through the library's training step, :class:`~torchrl_gofar.training.UpdateStep`
(``compile=True`` compiles each update whole: losses, gradients, Adam, target
lerp; ``precision="bf16"`` runs the losses under autocast).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.objectives import SoftUpdate

from torchrl_gofar.envs.registry import GoalTask, get_task
from torchrl_gofar.networks import GoalNormalizer, make_goal_actor_critic
from torchrl_gofar.objectives.ddpg_her import HERDDPGLoss
from torchrl_gofar.online.episode_buffer import EpisodeReplayBuffer
from torchrl_gofar.training.update_step import UpdateStep

__all__ = ["HERLearner", "make_learner", "return_bounds"]


def return_bounds(task: str | GoalTask, gamma: float) -> tuple[float, float]:
    """Range of discounted returns of a task's sparse rewards.

    ``[-1/(1-gamma), 0]`` for {-1, 0} rewards (``return_offset == 1``: Fetch,
    HandReach) and ``[0, 1/(1-gamma)]`` for {0, 1} rewards.
    """
    horizon = 1.0 / (1.0 - gamma)
    return (-horizon, 0.0) if get_task(task).return_offset == 1.0 else (0.0, horizon)


class _HERLoss(HERDDPGLoss):
    """:class:`HERDDPGLoss` that also reports ``q_mean``, the batch mean of ``Q(s, a, g)``.

    :class:`~torchrl_gofar.training.UpdateStep` hands back only the scalar
    outputs; the loop logs the critic's mean value, so the loss reduces it.
    """

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        out = super().forward(tensordict)
        out.set("q_mean", out.get("pred_value").detach().mean())
        return out


@dataclass
class HERLearner:
    """Normaliser, networks, loss, target updater, optimiser and training step of one run."""

    normalizer: GoalNormalizer
    actor: TensorDictModule
    critic: TensorDictModule
    loss: HERDDPGLoss
    target_updater: SoftUpdate
    optimizer: torch.optim.Optimizer
    #: the target clamp (``None``: unclamped)
    bounds: tuple[float, float] | None
    #: the update (loss, Adam, target lerp every ``updates_per_cycle`` updates)
    step: UpdateStep

    def update(
        self, buffer: EpisodeReplayBuffer, steps: int, first: int = 0
    ) -> dict[str, torch.Tensor] | None:
        """``steps`` gradient steps on relabeled batches, with the soft target update
        after every ``target_update_every``-th (HER's: once per cycle, after the last).

        The ``steps`` batches are drawn from the buffer in one call (it does not
        change during the updates, so this is ``steps`` independent uniform
        batches, relabeled, as drawn one by one) and normalised (the batch and
        its ``"next"``) in one pass; each update is then one
        :meth:`UpdateStep.update <torchrl_gofar.training.UpdateStep.update>`
        numbered ``first + i`` (the target lerp follows update ``k`` when
        ``k + 1`` is a multiple of ``target_update_every``). Returns the last
        update's detached scalars (``loss_actor``, ``loss_value``,
        ``loss_action_l2``, ``q_mean``) without reading them, or ``None`` if
        ``steps == 0``.
        """
        if steps == 0:
            return None
        size = buffer.batch_size
        batches = buffer.sample(steps * size)
        self.normalizer(batches)
        self.normalizer(batches.get("next"))
        out = None
        for i in range(steps):
            out = self.step.update(batches[i * size : (i + 1) * size], first + i)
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
    target_update_every: int = 40,
    compile: bool = False,
    precision: str = "fp32",
) -> HERLearner:
    """Build a fresh :class:`HERLearner` (initialised from torch's global RNG) on ``device``.

    Its :class:`~torchrl_gofar.training.UpdateStep` lerps the targets once every
    ``target_update_every`` updates (the loop passes ``updates_per_cycle``: after
    each cycle's last update, HER's cadence).
    """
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
    loss = _HERLoss(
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
    step = UpdateStep(
        loss,
        optimizer,
        None,
        target_updater=target_updater,
        target_update_every=max(1, int(target_update_every)),
        precision=precision,
        compile=compile,
    )
    return HERLearner(normalizer, actor, critic, loss, target_updater, optimizer, bounds, step)
