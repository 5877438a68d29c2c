"""The GoFAR goal discriminator's math on plain tensors.

Shared by :class:`~torchrl_gofar.objectives.discriminator.GoalDiscriminatorLoss`
and the trainer's fast path (``torchrl_gofar.training.fast``), which calls
them without tensordicts. Both are re-exported by
:mod:`torchrl_gofar.objectives.discriminator`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["discriminator_bce", "gradient_penalty"]


def discriminator_bce(logits_positive: Tensor, logits_negative: Tensor) -> Tensor:
    """Per-pair ``-log c(g, g) - log(1 - c(ag, g))`` from the logits (numerically stable).

    Examples:
        >>> import torch
        >>> from torchrl_gofar.objectives.discriminator_math import discriminator_bce
        >>> discriminator_bce(torch.zeros(2), torch.zeros(2))  # 2 log 2 per pair
        tensor([1.3863, 1.3863])
    """
    return F.binary_cross_entropy_with_logits(
        logits_positive, torch.ones_like(logits_positive), reduction="none"
    ) + F.binary_cross_entropy_with_logits(
        logits_negative, torch.zeros_like(logits_negative), reduction="none"
    )


def _inside_functorch() -> bool:
    """Whether this runs inside a torch.func transform (e.g. StackedLoss's vmap)."""
    return torch._C._functorch.peek_interpreter_stack() is not None


def gradient_penalty(input_grad: Tensor, target: float = 1.0) -> Tensor:
    """Per-pair ``(||grad|| - target)^2`` (``||grad||^2`` for target 0) of ``[..., d]`` gradients.

    Examples:
        >>> import torch
        >>> from torchrl_gofar.objectives.discriminator_math import gradient_penalty
        >>> grad = torch.tensor([[3.0, 4.0]])
        >>> gradient_penalty(grad), gradient_penalty(grad, target=0.0)
        (tensor([16.]), tensor([25.]))
    """
    if target == 0.0:
        return input_grad.pow(2).sum(-1)
    return (torch.linalg.vector_norm(input_grad, dim=-1) - target).pow(2)
