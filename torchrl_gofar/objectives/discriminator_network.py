"""The GoFAR goal discriminator network: default builder and calling convention.

:func:`make_goal_discriminator` builds the default discriminator, an MLP over
the pair ``[achieved_goal, goal]`` writing one logit. The private helpers
here fix how :class:`~torchrl_gofar.objectives.discriminator.GoalDiscriminatorLoss`
and :class:`~torchrl_gofar.objectives.discriminator_reward.GoalDiscriminatorReward`
call any discriminator: which of its two ``in_keys`` is the achieved-goal slot,
how its logits are read and checked, and the error raised for a missing input
entry. Everything is re-exported by :mod:`torchrl_gofar.objectives.discriminator`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torch import Tensor, nn
from torchrl.modules import MLP

__all__ = ["make_goal_discriminator"]


def _discriminator_input_keys(
    discriminator: TensorDictModuleBase,
    achieved_goal_key: NestedKey,
    desired_goal_key: NestedKey,
) -> tuple[NestedKey, NestedKey]:
    """The discriminator's (achieved-goal slot, goal slot) input keys.

    If the discriminator reads exactly the two data keys, they are matched by
    name; otherwise its ``in_keys`` are taken in order (achieved goal, goal).
    """
    in_keys = [unravel_key(key) for key in discriminator.in_keys]
    if len(in_keys) != 2:
        raise ValueError(
            "The goal discriminator must read exactly two entries, ordered "
            f"(achieved goal, goal); got in_keys={list(discriminator.in_keys)}."
        )
    achieved_goal_key = unravel_key(achieved_goal_key)
    desired_goal_key = unravel_key(desired_goal_key)
    if achieved_goal_key != desired_goal_key and set(in_keys) == {
        achieved_goal_key,
        desired_goal_key,
    }:
        return achieved_goal_key, desired_goal_key
    return in_keys[0], in_keys[1]


def _flat_goal_pairs(
    achieved_goal: Tensor, goal: Tensor, normalizer: nn.Module | None
) -> tuple[Tensor, Tensor, torch.Size]:
    """``[*batch, goal_dim]`` pairs as ``[n, goal_dim]`` (normalised if given), and ``batch``.

    The loss and the reward module read their two inputs the same way.
    """
    if achieved_goal.shape != goal.shape:
        raise ValueError(
            "The achieved goal and the goal must have the same shape "
            f"[*batch, goal_dim]; got {tuple(achieved_goal.shape)} and {tuple(goal.shape)}."
        )
    batch_shape, goal_dim = achieved_goal.shape[:-1], achieved_goal.shape[-1]
    achieved_goal = achieved_goal.reshape(-1, goal_dim)
    goal = goal.reshape(-1, goal_dim)
    if normalizer is not None:
        achieved_goal, goal = normalizer(achieved_goal), normalizer(goal)
    return achieved_goal, goal, batch_shape


def _missing_key_error(owner: str, key: NestedKey, name: str, hint: str, td: TensorDictBase):
    present = sorted((str(k) for k in td.keys(True, True)), key=str)
    return KeyError(
        f"{owner}: the input tensordict has no entry {key!r} (the {name!r} key). "
        f"Entries present: {present}. {hint}"
    )


def _discriminator_logits(
    discriminator: TensorDictModuleBase,
    inputs: TensorDictBase,
    logits_key: NestedKey,
    numel: int,
    hint: str,
) -> Tensor:
    """Runs the discriminator and returns its logits as a flat [numel] tensor."""
    out = discriminator(inputs)
    logits = out.get(logits_key, None)
    if logits is None:
        raise KeyError(
            f"The goal discriminator did not write {logits_key!r}; its out_keys are "
            f"{list(discriminator.out_keys)}. {hint}"
        )
    if logits.numel() != numel:
        raise ValueError(
            "The goal discriminator must output one logit per (achieved goal, goal) "
            f"pair: expected {numel} values, got a tensor of shape {tuple(logits.shape)}."
        )
    return logits.reshape(numel)


def make_goal_discriminator(
    goal_dim: int,
    hidden: Sequence[int] = (256, 256, 256),
    activation: type[nn.Module] = nn.Tanh,
    *,
    achieved_goal_key: NestedKey = "achieved_goal",
    desired_goal_key: NestedKey = "desired_goal",
    logits_key: NestedKey = "logits",
    device: torch.device | str | None = None,
) -> TensorDictModule:
    """Builds the default GoFAR goal discriminator.

    An MLP over the concatenated pair ``[achieved_goal, goal]`` (``2 *
    goal_dim`` inputs) with one scalar output, the logit. The defaults, three
    hidden layers of 256 units with Tanh, follow the public GoFAR code (the
    paper's Table 3 lists 2 layers with ReLU; see ``docs/discriminator.md``).

    Args:
        goal_dim (int): dimension of the goal space.
        hidden (sequence of int, optional): hidden layer widths; an empty
            sequence gives a linear discriminator. Defaults to
            ``(256, 256, 256)``.
        activation (nn.Module class, optional): hidden activation. Defaults
            to :class:`torch.nn.Tanh`.

    Keyword Args:
        achieved_goal_key (NestedKey, optional): first input entry.
            Defaults to ``"achieved_goal"``.
        desired_goal_key (NestedKey, optional): second input entry.
            Defaults to ``"desired_goal"``.
        logits_key (NestedKey, optional): output entry. Defaults to
            ``"logits"``.
        device (torch.device, optional): device of the parameters.

    Returns:
        a :class:`~tensordict.nn.TensorDictModule` with
        ``in_keys=[achieved_goal_key, desired_goal_key]`` and
        ``out_keys=[logits_key]`` writing ``[*batch, 1]`` logits.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_gofar.objectives.discriminator import make_goal_discriminator
        >>> discriminator = make_goal_discriminator(goal_dim=3)
        >>> td = TensorDict(
        ...     {"achieved_goal": torch.randn(5, 3), "desired_goal": torch.randn(5, 3)}, [5])
        >>> discriminator(td)["logits"].shape
        torch.Size([5, 1])
    """
    if goal_dim <= 0:
        raise ValueError(f"goal_dim must be positive, got {goal_dim}.")
    net = MLP(
        in_features=2 * goal_dim,
        out_features=1,
        num_cells=list(hidden),
        activation_class=activation,
        device=device,
    )
    return TensorDictModule(
        net,
        in_keys=[achieved_goal_key, desired_goal_key],
        out_keys=[logits_key],
    )
