"""The GoFAR discriminator reward: ``R(s; g)``, the discriminator's logit.

:class:`GoalDiscriminatorReward` writes the reward of a (shared) goal
discriminator into a tensordict, directly, inside a
:class:`~tensordict.nn.TensorDictSequential` or as a replay-buffer transform.
The discriminator is trained by
:class:`~torchrl_gofar.objectives.discriminator.GoalDiscriminatorLoss`; see
:mod:`torchrl_gofar.objectives.discriminator` (which re-exports this class) for
the sign convention.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torch import Tensor, nn

from torchrl_gofar.objectives.discriminator_network import (
    _discriminator_input_keys,
    _discriminator_logits,
    _flat_goal_pairs,
    _missing_key_error,
)

__all__ = ["GoalDiscriminatorReward"]


class GoalDiscriminatorReward(TensorDictModuleBase):
    r"""Writes the GoFAR discriminator reward :math:`R(s; g)` into a tensordict.

    The reward is the discriminator's logit for the pair (achieved goal,
    goal), :math:`R(s; g) = \log p(s; g) / d^O(s; g)`, computed under
    :func:`torch.no_grad`. It is written with a trailing singleton dimension
    (``[*batch, 1]``), TorchRL's reward convention.

    It can be used

    * directly: ``reward_module(tensordict)`` (modifies and returns it);
    * inside a :class:`~tensordict.nn.TensorDictSequential`;
    * as a replay-buffer transform: ``rb.append_transform(reward_module)``,
      which relabels every sampled batch with the current discriminator.

    The discriminator is shared, not copied: once the
    :class:`GoalDiscriminatorLoss` built on the same module updates its
    parameters, the reward follows. Calling ``.train()`` / ``.eval()`` on this
    module (``rb.append_transform`` calls ``.eval()``) does **not** change the
    mode of the shared discriminator; set it on the discriminator itself.

    Args:
        discriminator (TensorDictModule): the goal discriminator (see
            :func:`make_goal_discriminator` and :class:`GoalDiscriminatorLoss`
            for the key conventions).

    Keyword Args:
        achieved_goal_key (NestedKey, optional): entry holding the achieved
            goal. Defaults to ``"achieved_goal"``, the current state's, which
            is ``R(s_t; g)`` of Algorithm 2 and what the public code uses. Pass
            ``("next", "achieved_goal")`` to score the next state instead.
        desired_goal_key (NestedKey, optional): entry holding the goal.
            Defaults to ``"desired_goal"``.
        reward_key (NestedKey, optional): where the reward is written.
            Defaults to ``("next", "reward")`` (an existing entry is
            overwritten).
        logits_key (NestedKey, optional): the discriminator's output entry.
            Defaults to its only out_key, or ``"logits"`` if it has several.
        clip (float or (float | None, float | None), optional): bounds applied
            to the reward; a float ``c`` means ``(-c, c)``. Defaults to
            ``None`` (no clipping).
        input_normalizer (nn.Module, optional): applied to both inputs before
            the discriminator; must be the one given to
            :class:`GoalDiscriminatorLoss`. Defaults to ``None``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, ReplayBuffer
        >>> from torchrl_gofar.objectives.discriminator import (
        ...     GoalDiscriminatorReward, make_goal_discriminator)
        >>> discriminator = make_goal_discriminator(goal_dim=3)
        >>> reward = GoalDiscriminatorReward(discriminator)
        >>> data = TensorDict(
        ...     {"achieved_goal": torch.randn(10, 3), "desired_goal": torch.randn(10, 3)},
        ...     batch_size=[10],
        ... )
        >>> reward(data)["next", "reward"].shape
        torch.Size([10, 1])
        >>> rb = ReplayBuffer(storage=LazyTensorStorage(10), batch_size=4)
        >>> _ = rb.append_transform(reward)
        >>> _ = rb.extend(data.exclude("next"))
        >>> rb.sample()["next", "reward"].shape
        torch.Size([4, 1])
    """

    def __init__(
        self,
        discriminator: TensorDictModuleBase,
        *,
        achieved_goal_key: NestedKey = "achieved_goal",
        desired_goal_key: NestedKey = "desired_goal",
        reward_key: NestedKey = ("next", "reward"),
        logits_key: NestedKey | None = None,
        clip: float | tuple[float | None, float | None] | None = None,
        input_normalizer: nn.Module | None = None,
    ) -> None:
        super().__init__()
        self.input_normalizer = input_normalizer
        if len(discriminator.in_keys) != 2:
            raise ValueError(
                "The goal discriminator must read exactly two entries, ordered "
                f"(achieved goal, goal); got in_keys={list(discriminator.in_keys)}."
            )
        self.discriminator = discriminator
        self.achieved_goal_key = unravel_key(achieved_goal_key)
        self.desired_goal_key = unravel_key(desired_goal_key)
        self.reward_key = unravel_key(reward_key)
        if logits_key is None:
            out_keys = list(discriminator.out_keys)
            logits_key = out_keys[0] if len(out_keys) == 1 else "logits"
        self.logits_key = unravel_key(logits_key)
        if clip is None:
            self.clip = None
        elif isinstance(clip, (int, float)):
            if clip < 0:
                raise ValueError(f"A scalar clip must be non-negative, got {clip}.")
            self.clip = (-float(clip), float(clip))
        else:
            low, high = clip
            if low is not None and high is not None and low > high:
                raise ValueError(f"clip bounds must satisfy low <= high, got {clip}.")
            self.clip = (low, high)
        self.in_keys = [self.achieved_goal_key, self.desired_goal_key]
        self.out_keys = [self.reward_key]

    def train(self, mode: bool = True) -> GoalDiscriminatorReward:
        """Sets this module's flag only; the shared discriminator is left as is."""
        self.training = mode
        return self

    def _get_input(self, tensordict: TensorDictBase, key: NestedKey, name: str) -> Tensor:
        value = tensordict.get(key, None)
        if value is None:
            raise _missing_key_error(
                type(self).__name__,
                key,
                name,
                f"Pass {name}=<key> to the constructor to read another entry.",
                tensordict,
            )
        return value

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes ``R = logit(achieved goal, goal)`` at ``reward_key``."""
        achieved_goal, goal, leading = _flat_goal_pairs(
            self._get_input(tensordict, self.achieved_goal_key, "achieved_goal_key"),
            self._get_input(tensordict, self.desired_goal_key, "desired_goal_key"),
            self.input_normalizer,
        )
        ag_slot, goal_slot = _discriminator_input_keys(
            self.discriminator, self.achieved_goal_key, self.desired_goal_key
        )
        n = achieved_goal.shape[0]
        inputs = TensorDict({ag_slot: achieved_goal, goal_slot: goal}, batch_size=[n])
        logits = _discriminator_logits(
            self.discriminator,
            inputs,
            self.logits_key,
            n,
            "Pass logits_key=<key> to the constructor to read another entry.",
        )
        reward = logits.reshape(*leading, 1)
        if self.clip is not None:
            reward = reward.clamp(min=self.clip[0], max=self.clip[1])
        tensordict.set(self.reward_key, reward)
        return tensordict
