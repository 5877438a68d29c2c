"""The fast path's networks: the library's MLPs as chains of plain matmuls over their own weights.

* :class:`_Chain`: an alternating ``Linear -> ReLU/Tanh -> ... -> Linear``
  MLP as its ``(weight, bias)`` layers (the modules' own tensors, so an
  optimiser step on the module is seen here; optionally stacked ``[K, ...]``
  for K members), with :meth:`_Chain.with_input_grad`, the input gradient of a
  scalar-output MLP written out by the chain rule (first-order, compilable);
* :class:`_GoalNet`: a :class:`~torchrl_gofar.networks.GoalConditionedMLP`
  (normalisers, MLP, output squashing) as plain tensor calls;
* helpers that find a TorchRL module's inner network and its target copies;
* :class:`Unsupported`, raised when a network is not covered (the trainer
  then uses the TensorDict losses).

Private to :mod:`torchrl_gofar.training.fast` and its siblings.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from torchrl_gofar.networks import GoalConditionedMLP, InputNormalizer


class Unsupported(Exception):
    """The fast path does not cover this method or network; the reason is the message."""


_ACTIVATIONS: dict[type, Callable[[Tensor], Tensor]] = {nn.ReLU: torch.relu, nn.Tanh: torch.tanh}


def _linear(x: Tensor, w: Tensor, b: Tensor | None) -> Tensor:
    """``x W^T + b``; with stacked weights ``[K, out, in]`` and inputs ``[K, B, in]``, per member."""
    if w.ndim == 2:
        return F.linear(x, w, b)
    if b is None:
        return torch.bmm(x, w.transpose(1, 2))
    return torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))


class _Chain:
    """An MLP ``Linear -> act -> ... -> Linear`` as its layers, evaluated with plain matmuls.

    ``layers`` are the modules' own parameters (or, for a target copy, the
    target tensors), so an optimiser step on the module is seen here. Weights
    may carry a leading member dim ``K`` (stacked seeds); inputs are then
    ``[K, B, in]``. Rows are always dim ``-2``.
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
            x = self.act(_linear(x, w, b))
        w, b = self.layers[-1]
        return _linear(x, w, b)

    def with_input_grad(self, x: Tensor, grad_rows: slice) -> tuple[Tensor, Tensor]:
        """``(out, d sum(out[rows]) / d x[rows])`` for a scalar-output MLP (rows: dim -2).

        The input gradient is the chain rule written as ordinary ops
        (``W_L^T`` back through each layer's activation derivative), so it
        is differentiable in the weights by plain first-order autograd: the
        gradient penalty needs no double backward and compiles.
        """
        derivatives = []
        for w, b in self.layers[:-1]:
            z = _linear(x, w, b)
            x = self.act(z)
            rows = x[..., grad_rows, :]
            if self.activation is nn.Tanh:
                derivatives.append(1 - rows * rows)
            else:
                derivatives.append((z[..., grad_rows, :] > 0).to(rows.dtype))
        w, b = self.layers[-1]
        out = _linear(x, w, b)
        if w.shape[-2] != 1:
            raise Unsupported("the input gradient is written for a scalar-output network")
        n = grad_rows.stop - grad_rows.start
        grad = w.expand(*w.shape[:-2], n, w.shape[-1]).to(x.dtype)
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
        self.net = net
        self.chain = _Chain.from_module(net.mlp)
        self.obs_norm = _normalizer(net.obs_normalizer)
        self.goal_norm = _normalizer(net.goal_normalizer)

    def inputs(self, observation: Tensor, goal: Tensor, *extra: Tensor) -> Tensor:
        if self.net.extra_scale != 1.0:  # e.g. a critic's action / max_action, as the module
            extra = tuple(e / self.net.extra_scale for e in extra)
        return torch.cat([self.obs_norm(observation), self.goal_norm(goal), *extra], -1)

    def output(self, out: Tensor) -> Tensor:
        if self.net.tanh_output:
            out = self.net.out_scale * torch.tanh(out)
        return out

    def __call__(
        self, observation: Tensor, goal: Tensor, *extra: Tensor, chain: _Chain | None = None
    ) -> Tensor:
        return self.output((chain or self.chain)(self.inputs(observation, goal, *extra)))


def _target_tensors(chain: _Chain, module: nn.Module, target_params) -> list[tuple]:
    """The target copies of ``chain``'s weights in a TorchRL target-params TensorDict."""
    names = {id(p): n for n, p in module.named_parameters()}
    layers = []
    for w, b in chain.layers:
        pair = []
        for t in (w, b):
            # TorchRL keys a TensorDictModule's parameters under "module"
            key = None if t is None else ("module", *names[id(t)].split("."))
            pair.append(None if key is None else target_params.get(key))
        layers.append(tuple(pair))
    return layers


def _tensordict_module(module) -> nn.Module:
    inner = getattr(module, "module", None)
    if inner is None:
        raise Unsupported(f"{type(module).__name__} is not a TensorDictModule")
    return inner
