"""K parameter sets of one loss, stacked ``[K, ...]`` and evaluated in one ``torch.vmap``.

A TorchRL loss keeps each network's weights as functional parameters
(``TensorDictParams`` such as ``actor_network_params`` and
``target_value_network_params``, made by ``convert_to_functional``) and calls
the stateless network through ``params.to_module(network)``. :class:`StackedLoss`
stacks those parameter sets of K losses of the same kind (an ensemble over
seeds, or K critics trained side by side) and maps the unchanged loss over the
leading dimension, so every loss in this package becomes a K-member loss
without a line of its own: the same machinery TorchRL's ensembles use
(``convert_to_functional(expand_dim=K)``, ``num_qvalue_nets``), applied to the
whole loss instead of one network.

The members stay independent: their losses are returned per member (``[K]``),
and the sum's gradient for each member's parameters is that member's own
gradient. Randomness inside the loss (ActionableModel's and CQL's random
actions) is drawn per member (``randomness="different"``).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictParams
from torch import nn
from torchrl.objectives import LossModule

__all__ = ["StackedLoss"]


def _functional_names(loss: LossModule) -> list[str]:
    return [n for n, c in loss.named_children() if isinstance(c, TensorDictParams)]


def _erase_cache(loss: nn.Module) -> None:
    erase = getattr(loss, "_erase_cache", None)  # TorchRL's LossModule
    if erase is not None:
        erase()


def _as_params(data: TensorDictBase, like: TensorDictBase) -> TensorDict:
    """``data`` with the leaves that are trainable in ``like`` as ``nn.Parameter`` s."""
    for key, value in like.items(include_nested=True, leaves_only=True):
        if isinstance(value, nn.Parameter) and value.requires_grad:
            data.set(key, nn.Parameter(data.get(key)))
    return data


class StackedLoss(nn.Module):
    """K losses of one kind as a single module with stacked functional parameters.

    Args:
        losses: K (>= 1) loss modules of the same class and configuration, e.g.
            built from K seeds; their functional parameters are copied.
        shared_batch: ``True`` (default): every member reads the same
            tensordict. ``False``: the tensordict has a leading member
            dimension ``[K, ...]`` and member ``k`` reads ``tensordict[k]``.
        randomness: ``torch.vmap``'s randomness for draws inside the loss.

    ``forward`` returns the members' outputs stacked ``[K]`` (TensorDict in,
    TensorDict out). ``params`` holds every member's parameters (optimise
    ``stacked.parameters()``); :meth:`soft_update` is TorchRL's ``SoftUpdate``
    (parameters lerped, buffers kept) for all members at once; :meth:`member` gives member ``k`` back as an
    ordinary loss.

    Raises:
        ValueError: if the losses differ in class or parameter layout, or a
            loss holds parameters outside its functional parameter sets.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_gofar.objectives import GCSLLoss, StackedLoss
        >>> from torchrl_gofar.networks import make_actor
        >>> def gcsl(seed):
        ...     torch.manual_seed(seed)
        ...     return GCSLLoss(make_actor(4, 2, 3, hidden=[16]))
        >>> losses = [gcsl(s) for s in range(3)]
        >>> batch = TensorDict({"observation": torch.randn(8, 4),
        ...     "desired_goal": torch.randn(8, 2), "action": torch.rand(8, 3) * 2 - 1}, [8])
        >>> stacked = StackedLoss(losses)
        >>> out = stacked(batch)
        >>> out["loss_actor"].shape
        torch.Size([3])
        >>> torch.allclose(out["loss_actor"][1], losses[1](batch)["loss_actor"])
        True
    """

    def __init__(
        self,
        losses: Sequence[LossModule],
        *,
        shared_batch: bool = True,
        randomness: str = "different",
    ) -> None:
        super().__init__()
        if not losses:
            raise ValueError("StackedLoss needs at least one loss.")
        kinds = {type(loss) for loss in losses}
        if len(kinds) > 1:
            raise ValueError(
                f"StackedLoss needs losses of one class, got {sorted(map(str, kinds))}."
            )
        self.names = _functional_names(losses[0])
        if not self.names:
            raise ValueError(f"{type(losses[0]).__name__} has no functional parameters to stack.")
        for loss in losses:
            own = [n for n, _ in loss.named_parameters(recurse=False)]
            if own or _functional_names(loss) != self.names:
                raise ValueError(
                    f"{type(loss).__name__}: parameters outside its functional sets "
                    f"({own}) or a different layout ({_functional_names(loss)} vs {self.names})."
                )
        self.num_members = len(losses)
        self.shared_batch = bool(shared_batch)
        self.randomness = randomness
        first = losses[0]
        stacked = {
            n: _as_params(
                torch.stack([getattr(loss, n).data for loss in losses]).clone(), getattr(first, n)
            )
            for n in self.names
        }
        self.params = TensorDictParams(
            TensorDict(stacked, batch_size=[self.num_members]), no_convert=True
        )
        # the template: the loss without its functional sets (each member's go in their
        # place in turn); its other buffers (e.g. action bounds) move with this module
        self.template = copy.deepcopy(first)
        for n in self.names:
            self.template._modules[n] = None

    def _member_forward(self, params: TensorDictBase, tensordict: TensorDictBase) -> TensorDict:
        loss = self.template
        try:
            # TorchRL losses cache views of their parameters (e.g. DDPG's detached critic):
            # a cache from another call would hold another member's (or another vmap's) tensors
            _erase_cache(loss)
            for n in self.names:  # the loss reads self.<name>; plain TensorDicts work there
                loss._modules[n] = params.get(n)
            out = loss(tensordict)
        finally:
            _erase_cache(loss)
            for n in self.names:
                loss._modules[n] = None
        return out.select(*[k for k in out.keys() if isinstance(out.get(k), torch.Tensor)])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self.shared_batch and tensordict.batch_size[:1] != torch.Size([self.num_members]):
            raise ValueError(
                f"shared_batch=False needs a leading member dimension of {self.num_members}, "
                f"got batch size {tuple(tensordict.batch_size)}."
            )
        in_dims = (0, None if self.shared_batch else 0)
        mapped = torch.vmap(self._member_forward, in_dims, randomness=self.randomness)
        try:
            return mapped(self.params, tensordict)
        except RuntimeError as err:
            if "under vmap" in str(err):
                raise RuntimeError(
                    f"{type(self.template).__name__} cannot run under torch.vmap ({err}); "
                    "train its members separately."
                ) from err
            raise

    @torch.no_grad()
    def soft_update(self, tau: float) -> None:
        """``target <- (1 - tau) target + tau online`` for every member's target parameters
        (buffers, e.g. normaliser statistics, are left alone, as TorchRL's ``SoftUpdate`` does)."""
        for name in self.names:
            if name.startswith("target_"):
                online = self.params.get(name[len("target_") :])
                target = self.params.get(name)
                for key, value in online.items(include_nested=True, leaves_only=True):
                    if isinstance(value, nn.Parameter):
                        target.get(key).lerp_(value, tau)

    def member(self, k: int) -> LossModule:
        """Member ``k`` as an ordinary loss (a copy with its parameters)."""
        if not -self.num_members <= k < self.num_members:
            raise IndexError(f"member {k} of {self.num_members}")
        loss = copy.deepcopy(self.template)
        for n in self.names:
            own = self.params.get(n)[k].data.clone()
            loss._modules[n] = TensorDictParams(
                _as_params(own, self.params.get(n)), no_convert=True
            )
        return loss
