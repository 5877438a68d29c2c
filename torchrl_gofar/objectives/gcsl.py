"""GCSL: goal-conditioned supervised learning (Ghosh et al., 2021) as a TorchRL loss.

Behaviour cloning of the data action given the state and a hindsight goal
(appendix G.1, eq. 60)::

    min_pi  -E_{(s, a, g) ~ d^O_relabeled}[log pi(a | s, g)]

meant for data relabeled with ratio 1.0 ("future" goals), as the public code
and the paper do. A deterministic actor regresses by squared error instead
(the public code's choice).
"""

from __future__ import annotations

from dataclasses import dataclass

from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import (
    ProbabilisticTensorDictModule,
    ProbabilisticTensorDictSequential,
    TensorDictModule,
    dispatch,
)
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.objectives.common import LossModule

from torchrl_gofar.objectives._common import LazyInKeysMixin, _check_reduction

__all__ = ["GCSLLoss"]

_ACTOR_LOSSES = ("auto", "mse", "nll")


def _is_probabilistic(actor) -> bool:
    return isinstance(actor, (ProbabilisticTensorDictSequential, ProbabilisticTensorDictModule))


def _resolve_actor_loss(actor, actor_loss: str, name: str) -> str:
    if actor_loss not in _ACTOR_LOSSES:
        raise ValueError(f"actor_loss must be one of {_ACTOR_LOSSES}, got {actor_loss!r}.")
    probabilistic = _is_probabilistic(actor)
    if actor_loss == "auto":
        return "nll" if probabilistic else "mse"
    if actor_loss == "nll" and not probabilistic:
        raise ValueError(
            f"{name}: actor_loss='nll' needs a probabilistic actor (e.g. torchrl.modules."
            f"ProbabilisticActor); got {type(actor).__name__}."
        )
    return actor_loss


def _per_sample_actor_loss(
    loss: LossModule, tensordict: TensorDictBase, action_key: NestedKey
) -> Tensor:
    """``[*batch]`` squared error (summed over action dims) or negative log-likelihood."""
    action = tensordict.get(action_key)
    td = tensordict.select(*loss.actor_network.in_keys)
    with loss.actor_network_params.to_module(loss.actor_network, preserve_module_state=False):
        if loss.actor_loss_type == "nll":
            log_prob = loss.actor_network.get_dist(td).log_prob(action)
            if log_prob.shape == action.shape and action.ndim > len(tensordict.batch_size):
                log_prob = log_prob.sum(-1)  # factorised distribution
            return -log_prob
        out_keys = loss.actor_network.out_keys
        pred_key = action_key if action_key in out_keys else out_keys[0]
        pred = loss.actor_network(td).get(pred_key)
        return (pred - action).pow(2).sum(-1)


def _check_keys(loss: LossModule, tensordict: TensorDictBase, name: str) -> None:
    missing = loss._missing_keys(tensordict)
    if missing:
        raise KeyError(
            f"{name}: the input tensordict lacks {missing}. Rename them with "
            f"loss.set_keys(...) (accepted: {list(loss._AcceptedKeys.__dataclass_fields__)}) "
            "or check the networks' in_keys."
        )


class GCSLLoss(LazyInKeysMixin, LossModule):
    r"""Goal-conditioned behaviour cloning (GCSL; Ghosh et al., ICLR 2021).

    Presented in "Learning to Reach Goals via Iterated Supervised Learning",
    https://arxiv.org/abs/1912.06088; used as a baseline in GoFAR (appendix G.1).

    ``loss_actor`` :math:`= \mathbb{E}[\ell(\pi, a)]` with :math:`\ell` the
    negative log-likelihood :math:`-\log \pi(a \mid s, g)` of a probabilistic
    actor (eq. 60) or the squared error :math:`\lVert \pi(s, g) - a \rVert^2`
    (summed over action dims) of a deterministic one (the public code). The
    goals are expected to be hindsight-relabeled (ratio 1.0, "future").

    Args:
        actor_network (TensorDictModule or ProbabilisticTensorDictSequential):
            the goal-conditioned policy, e.g. from
            :func:`torchrl_gofar.networks.make_actor`.

    Keyword Args:
        actor_loss (str): ``"auto"`` (default: ``"nll"`` for a probabilistic
            actor, ``"mse"`` otherwise), ``"mse"`` or ``"nll"``.
        reduction (str, optional): ``"mean"`` (default), ``"sum"`` or
            ``"none"``; the TorchRL loss mask (``("collector", "mask")``) drops
            transitions.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_gofar.networks import make_actor
        >>> from torchrl_gofar.objectives import GCSLLoss
        >>> actor = make_actor(5, 3, 2, hidden=(32, 32))
        >>> loss = GCSLLoss(actor)
        >>> data = TensorDict({
        ...     "observation": torch.randn(8, 5),
        ...     "desired_goal": torch.randn(8, 3),
        ...     "action": torch.rand(8, 2) * 2 - 1,
        ... }, [8])
        >>> out = loss(data)
        >>> list(out.keys())
        ['loss_actor']
        >>> out["loss_actor"].backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Maintains default values for all configurable tensordict keys.

        This class defines which tensordict keys can be set using
        ``.set_keys(key_name=key_value)`` and their default values.

        Attributes:
            action (NestedKey): the data action (and the actor's output key
                for a deterministic actor). Defaults to ``"action"``.
        """

        action: NestedKey = "action"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    default_value_estimator = None
    out_keys = ["loss_actor"]

    actor_network: TensorDictModule
    actor_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams | None

    def __init__(
        self,
        actor_network: TensorDictModule,
        *,
        actor_loss: str = "auto",
        reduction: str | None = None,
    ) -> None:
        self._in_keys = None
        super().__init__()
        self.reduction = _check_reduction(reduction)
        self.actor_loss_type = _resolve_actor_loss(actor_network, actor_loss, "GCSLLoss")
        self.convert_to_functional(actor_network, "actor_network", create_target_params=False)
        # built now, not on first use: a compiled step then sees the same keys on every call
        self._set_in_keys()

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        self._set_in_keys()

    def _set_in_keys(self) -> None:
        keys = [self.tensor_keys.action, *self.actor_network.in_keys]
        self._in_keys = list(dict.fromkeys(keys))

    def make_value_estimator(self, value_type=None, **hyperparams):
        """GCSL has no value function: nothing to build."""
        return self

    def actor_loss(self, tensordict: TensorDictBase) -> Tensor:
        """The behaviour-cloning loss, reduced by ``reduction`` (the loss mask honoured)."""
        per_sample = _per_sample_actor_loss(self, tensordict, self.tensor_keys.action)
        return self._reduce_loss(per_sample, tensordict)

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Compute ``loss_actor``."""
        _check_keys(self, tensordict, "GCSLLoss")
        out = TensorDict({"loss_actor": self.actor_loss(tensordict)}, batch_size=[])
        self._clear_weakrefs(tensordict, out, "actor_network_params")
        return out
