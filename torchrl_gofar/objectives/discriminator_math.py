"""The GoFAR goal discriminator's math on plain tensors.

Used by :class:`~torchrl_gofar.objectives.discriminator.GoalDiscriminatorLoss`
and re-exported by :mod:`torchrl_gofar.objectives.discriminator`:
the classification loss, the gradient penalty, and the input gradient of an
MLP written out by the chain rule (:func:`mlp_logits_and_input_gradient`),
which makes the penalty first-order: no double backward, so the whole
discriminator step compiles and batches under ``torch.vmap``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = [
    "discriminator_bce",
    "gradient_penalty",
    "mlp_layers",
    "mlp_logits_and_input_gradient",
]

_ACTIVATIONS = (nn.Tanh, nn.ReLU)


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


def mlp_layers(module: nn.Module) -> list[nn.Module] | None:
    """``module``'s leaf layers if it is an MLP ``Linear -> act -> ... -> Linear(out=1)``.

    ``act`` is one of ``Tanh`` / ``ReLU``, the same throughout (TorchRL's
    :class:`~torchrl.modules.MLP` and :func:`make_goal_discriminator` build
    these); ``None`` for anything else, whose input gradient then comes from
    autograd.
    """
    leaves = [m for m in module.modules() if not list(m.children())]
    if not leaves or not isinstance(leaves[-1], nn.Linear) or leaves[-1].out_features != 1:
        return None
    acts = {type(m) for m in leaves[1::2]}
    if len(acts) > 1 or not acts <= set(_ACTIVATIONS):
        return None
    if not all(isinstance(m, nn.Linear) for m in leaves[0::2]) or len(leaves) % 2 == 0:
        return None
    return leaves


def mlp_logits_and_input_gradient(
    layers: Sequence[nn.Module], x: Tensor, grad_rows: slice
) -> tuple[Tensor, Tensor]:
    """``(mlp(x), d mlp(x)[rows] / d x[rows])`` for a scalar-output MLP given as its layers.

    The input gradient is the chain rule as ordinary ops (``W_L`` back through
    each layer's activation derivative), so it is differentiable in the
    weights by first-order autograd. Rows are dim 0 of ``x`` (``[B, in]``).
    The layers' current ``weight`` / ``bias`` are read, so inside a TorchRL
    ``params.to_module(...)`` block they are the loss's functional parameters.

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from torchrl_gofar.objectives.discriminator_math import (
        ...     mlp_layers, mlp_logits_and_input_gradient)
        >>> mlp = nn.Sequential(nn.Linear(4, 8), nn.Tanh(), nn.Linear(8, 1))
        >>> x = torch.randn(6, 4)
        >>> out, grad = mlp_logits_and_input_gradient(mlp_layers(mlp), x, slice(2, 6))
        >>> xi = x[2:].requires_grad_()
        >>> torch.allclose(grad, torch.autograd.grad(mlp(xi).sum(), xi)[0], atol=1e-6)
        True
    """
    derivatives = []
    h = x
    for linear, act in zip(layers[0:-1:2], layers[1::2], strict=True):
        z = F.linear(h, linear.weight, linear.bias)
        if isinstance(act, nn.Tanh):
            h = torch.tanh(z)
            rows = h[grad_rows]
            derivatives.append(1 - rows * rows)
        else:
            h = torch.relu(z)
            derivatives.append((z[grad_rows] > 0).to(h.dtype))
    last = layers[-1]
    out = F.linear(h, last.weight, last.bias)
    n = len(range(*grad_rows.indices(x.shape[0])))
    grad = last.weight.to(out.dtype).expand(n, last.weight.shape[-1])
    for linear, deriv in zip(reversed(layers[0:-1:2]), reversed(derivatives), strict=True):
        grad = (grad * deriv) @ linear.weight.to(grad.dtype)
    return out, grad
