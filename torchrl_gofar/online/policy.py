"""HER's exploration noise and the ``normaliser -> actor (-> exploration)`` policy.

The online DDPG+HER trainer (:mod:`torchrl_gofar.online.loop`) explores with
:class:`HERExploration` and evaluates the bare actor; :func:`make_her_policy`
chains the shared :class:`~torchrl_gofar.networks.GoalNormalizer` and the
actor (and optionally the exploration) into one TorchRL policy.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torchrl.envs.utils import ExplorationType, exploration_type

from torchrl_gofar.networks import GoalNormalizer

__all__ = [
    "ACTION_KEY",
    "GOAL_NORM_KEY",
    "OBS_NORM_KEY",
    "VALUE_KEY",
    "HERExploration",
    "make_her_policy",
]

#: keys the networks read (written by :class:`GoalNormalizer`)
OBS_NORM_KEY = "observation_norm"
GOAL_NORM_KEY = "desired_goal_norm"
ACTION_KEY = "action"
VALUE_KEY = "state_action_value"


class HERExploration(TensorDictModuleBase):
    """HER's exploration: Gaussian noise, then a uniformly random action with probability ``random_eps``.

    ``a <- clip(a + noise * max_action * N(0, I), -max_action, max_action)``,
    then with probability ``random_eps`` (per env) ``a <- U(-max_action,
    max_action)`` (the original HER baselines: ``noise_eps=0.2``,
    ``random_eps=0.3``). Active unless TorchRL's exploration type is
    deterministic / mode / mean, so :func:`~torchrl_gofar.evaluation.evaluate`
    (which sets ``ExplorationType.DETERMINISTIC``) sees the bare actor.
    """

    def __init__(
        self,
        noise: float = 0.2,
        random_eps: float = 0.3,
        *,
        max_action: float = 1.0,
        action_key: str = ACTION_KEY,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        if noise < 0 or not 0 <= random_eps <= 1:
            raise ValueError(
                f"need noise >= 0 and random_eps in [0, 1], got {noise}, {random_eps}."
            )
        self.in_keys = [action_key]
        self.out_keys = [action_key]
        self.noise = float(noise)
        self.random_eps = float(random_eps)
        self.max_action = float(max_action)
        self.generator = generator

    @staticmethod
    def active() -> bool:
        return exploration_type() not in (
            ExplorationType.DETERMINISTIC,
            ExplorationType.MODE,
            ExplorationType.MEAN,
        )

    def perturb(self, action: torch.Tensor) -> torch.Tensor:
        """The exploration applied to a ``[..., action_dim]`` tensor (whatever the exploration type).

        Draws, in this order: the Gaussian noise, the uniform actions, the
        per-env coin; :meth:`forward` and the online trainer's collector both
        call it, so they draw the same numbers from :attr:`generator`.
        """
        if self.noise == 0 and self.random_eps == 0:
            return action
        gen, m = self.generator, self.max_action
        noisy = action + self.noise * m * torch.randn(
            action.shape, generator=gen, dtype=action.dtype, device=action.device
        )
        noisy = noisy.clamp(-m, m)
        uniform = (
            torch.rand(action.shape, generator=gen, dtype=action.dtype, device=action.device) * 2
            - 1
        ) * m
        pick = (
            torch.rand(action.shape[:-1], generator=gen, device=action.device) < self.random_eps
        ).unsqueeze(-1)
        return torch.where(pick, uniform, noisy)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self.active() or (self.noise == 0 and self.random_eps == 0):
            return tensordict
        key = self.in_keys[0]
        tensordict.set(key, self.perturb(tensordict.get(key)))
        return tensordict

    def __repr__(self) -> str:
        return f"{type(self).__name__}(noise={self.noise}, random_eps={self.random_eps})"


def make_her_policy(
    normalizer: GoalNormalizer,
    actor: TensorDictModule,
    exploration: HERExploration | None = None,
) -> TensorDictSequential:
    """``normalizer -> actor (-> exploration)`` as one policy writing only ``"action"``."""
    modules = [normalizer, actor] + ([exploration] if exploration is not None else [])
    return TensorDictSequential(*modules, selected_out_keys=[ACTION_KEY])
