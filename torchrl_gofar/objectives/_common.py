"""Pieces shared by the losses: nested-key helpers, the transition keys every TD loss
reads, the TD(0) gamma estimator and the actor / critic calls of the Q-learning losses."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import ValueEstimators, dispatch_value_estimator
from torchrl.objectives.value import ValueEstimatorBase


def as_tuple(key: NestedKey) -> tuple[str, ...]:
    return key if isinstance(key, tuple) else (key,)


def join_key(prefix: NestedKey, key: NestedKey) -> tuple[str, ...]:
    return (*as_tuple(prefix), *as_tuple(key))


def flat_key(key: NestedKey) -> NestedKey:
    key = as_tuple(key)
    return key[0] if len(key) == 1 else key


def clamp_target(target: torch.Tensor, target_bounds, gamma) -> torch.Tensor:
    """Clamp TD targets to ``target_bounds``: ``"auto"`` is ``[-1/(1-gamma), 0]``, the
    range of discounted returns of {-1, 0} rewards; ``(low, high)`` (either may be None);
    ``None`` leaves them. ``gamma`` stays a tensor: no host sync, no graph break."""
    if target_bounds is None:
        return target
    if target_bounds == "auto":
        gamma = torch.as_tensor(gamma, dtype=target.dtype, device=target.device)
        low = -1.0 / (1.0 - gamma)
        return torch.minimum(torch.maximum(target, low), torch.zeros_like(low))
    low, high = target_bounds
    if low is None and high is None:
        return target
    return target.clamp(low, high)


def _check_reduction(reduction: str | None) -> str:
    reduction = "mean" if reduction is None else reduction
    if reduction not in ("none", "mean", "sum"):
        raise ValueError(f"reduction must be 'none', 'mean' or 'sum', got {reduction!r}.")
    return reduction


def refuse_empty(tensordict, name: str) -> None:
    """An empty batch would give NaN means (silently NaN parameters after the step)."""
    if tensordict.batch_size.numel() == 0:
        raise ValueError(f"{name}: the batch is empty (batch size {list(tensordict.batch_size)}).")


def missing_keys(tensordict, in_keys, optional: tuple = ()) -> list[NestedKey]:
    """The ``in_keys`` absent from ``tensordict``, minus ``optional`` ones."""
    skip = {as_tuple(k) for k in optional}
    return [k for k in in_keys if tensordict.get(k, None) is None and as_tuple(k) not in skip]


def check_batch(tensordict, in_keys, name: str, optional: tuple = ()) -> None:
    """Refuse a batch a loss cannot use, naming what is wrong (an absent key would
    otherwise surface deep inside the loss as ``'NoneType' object has no attribute``)."""
    refuse_empty(tensordict, name)
    missing = missing_keys(tensordict, in_keys, optional)
    if missing:
        raise KeyError(
            f"{name}: the input tensordict lacks {missing}. Rename them with loss.set_keys(...) "
            "or check the networks' in_keys."
        )


#: listed in TorchRL losses' ``in_keys`` but not needed (the target actor gives the
#: next action; the priority weight only matters with a prioritised sampler)
TORCHRL_OPTIONAL_KEYS = (("next", "action"), "priority_weight")


#: TorchRL's loss-mask key (``LossModule``'s ``_loss_mask_key`` default)
LOSS_MASK_KEY = ("collector", "mask")


def require_batch_keys(loss: LossModule, optional: tuple = TORCHRL_OPTIONAL_KEYS) -> LossModule:
    """Check every batch given to a TorchRL loss we build, and honour the loss mask.

    A forward pre-hook. TorchRL 0.14.1's IQL / CQL losses do not fully honour
    ``("collector", "mask")`` (IQL's value loss selects its keys before
    reducing, CQL's regulariser reads masked rows), so a masked batch is cut to
    its kept rows first: masked transitions then change nothing, whatever they
    hold, and the result is the kept subset's.
    """

    def hook(module, args, kwargs):
        td = args[0] if args else next(iter(kwargs.values()), None)
        if td is None or not hasattr(td, "batch_size"):
            return None
        mask = td.get(LOSS_MASK_KEY, None)
        if mask is not None:
            td = td[mask.reshape(td.batch_size).bool()].exclude(LOSS_MASK_KEY)
            if args:
                args = (td, *args[1:])
            else:
                kwargs = {**kwargs, next(iter(kwargs)): td}
        check_batch(td, module.in_keys, type(module).__name__, optional)
        return (args, kwargs) if mask is not None else None

    loss.register_forward_pre_hook(hook, with_kwargs=True)
    return loss


@dataclass
class TransitionKeys:
    """The transition keys of every TD loss here (a base of their ``_AcceptedKeys``).

    Attributes:
        action (NestedKey): the data action (also the key a deterministic actor
            writes and a critic reads). Defaults to ``"action"``.
        reward (NestedKey): the reward, read under ``"next"``. Defaults to ``"reward"``.
        done (NestedKey): the done flag, read under ``"next"``. Defaults to ``"done"``.
        terminated (NestedKey): the termination flag, read under ``"next"``;
            masks the bootstrap. Defaults to ``"terminated"``.
    """

    action: NestedKey = "action"
    reward: NestedKey = "reward"
    done: NestedKey = "done"
    terminated: NestedKey = "terminated"


class TD0GammaMixin:
    """``make_value_estimator`` for losses whose estimator only supplies gamma and masks.

    The TD(0) estimator combines reward, gamma and the terminated mask into
    ``r + gamma (1 - terminated) V(s')``; ``gamma`` defaults to 0.98 (the
    paper's table 3). Subclasses name the tensor key the estimator reads as
    its value through :meth:`_estimator_value_key`.
    """

    default_value_estimator = ValueEstimators.TD0
    SUPPORTED_VALUE_ESTIMATORS = (ValueEstimators.TD0,)
    #: the paper's and the public code's discount (table 3).
    DEFAULT_GAMMA = 0.98

    def _estimator_value_key(self) -> NestedKey:
        return self.tensor_keys.value

    def make_value_estimator(self, value_type: ValueEstimators = None, **hyperparams):
        """Build the TD(0) estimator that supplies gamma and the terminated mask.

        ``gamma`` defaults to 0.98 (the paper's table 3) when not given.
        """
        if isinstance(value_type, ValueEstimatorBase) or (
            isinstance(value_type, type) and issubclass(value_type, ValueEstimatorBase)
        ):
            return LossModule.make_value_estimator(self, value_type, **hyperparams)
        hyperparams.setdefault("gamma", self.DEFAULT_GAMMA)
        dispatch_value_estimator(
            self,
            self.default_value_estimator if value_type is None else value_type,
            supported=self.SUPPORTED_VALUE_ESTIMATORS,
            tensor_keys={
                "value": self._estimator_value_key(),
                "reward": self.tensor_keys.reward,
                "done": self.tensor_keys.done,
                "terminated": self.tensor_keys.terminated,
            },
            **hyperparams,
        )
        return self

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        if self._value_estimator is not None:
            self._value_estimator.set_keys(
                value=self._estimator_value_key(),
                reward=self.tensor_keys.reward,
                done=self.tensor_keys.done,
                terminated=self.tensor_keys.terminated,
            )
        self._set_in_keys()

    def _gamma(self) -> torch.Tensor:
        # not a ``gamma`` attribute: TorchRL's dispatch_value_estimator reads that one
        return self.value_estimator.gamma


class ActorCriticMixin:
    """Actor and critic calls of the Q-learning losses (WGCSL, ActionableModel).

    Expects ``actor_network`` / ``qvalue_network`` functional parameters (and
    their targets when ``delay_actor`` / ``delay_qvalue``), ``target_bounds``
    and the critic's output key from ``_estimator_value_key``.
    """

    def _critic_state_keys(self) -> list[NestedKey]:
        action = as_tuple(self.tensor_keys.action)
        return [k for k in self.qvalue_network.in_keys if as_tuple(k) != action]

    def _act(
        self, tensordict: TensorDictBase, params: TensorDictBase, deterministic: bool = False
    ) -> torch.Tensor:
        td = tensordict.select(*self.actor_network.in_keys)
        with params.to_module(self.actor_network, preserve_module_state=False):
            if deterministic:
                with set_exploration_type(ExplorationType.DETERMINISTIC):
                    self.actor_network(td)
            else:
                self.actor_network(td)
        return td.get(self.tensor_keys.action)

    def _q(
        self, tensordict: TensorDictBase, action: torch.Tensor, params: TensorDictBase
    ) -> torch.Tensor:
        td = tensordict.select(*self._critic_state_keys())
        td.set(self.tensor_keys.action, action)
        with params.to_module(self.qvalue_network, preserve_module_state=False):
            self.qvalue_network(td)
        return td.get(self._estimator_value_key())

    def _bootstrap_params(self) -> tuple[TensorDictBase, TensorDictBase]:
        """(actor, critic) parameters of the bootstrap: the targets where delayed."""
        actor = self.target_actor_network_params if self.delay_actor else self.actor_network_params
        critic = (
            self.target_qvalue_network_params if self.delay_qvalue else self.qvalue_network_params
        )
        return actor, critic

    def bounds(self) -> tuple[float | None, float | None] | None:
        """The TD-target clamp in use: ``(-1/(1-gamma), 0)`` for ``target_bounds="auto"``."""
        if self.target_bounds is None:
            return None
        if self.target_bounds == "auto":
            return (-1.0 / (1.0 - float(self._gamma())), 0.0)
        return tuple(None if b is None else float(b) for b in self.target_bounds)

    def _clamp(self, target: torch.Tensor) -> torch.Tensor:
        return clamp_target(target, self.target_bounds, self._gamma())


class LazyInKeysMixin:
    """``in_keys`` built on first use by the loss's ``_set_in_keys``, plus a missing-key scan."""

    #: keys that may be absent (e.g. ``("next", "terminated")`` falls back to ``done``)
    _optional_keys: tuple = ()

    @property
    def in_keys(self) -> list[NestedKey]:
        if self._in_keys is None:
            self._set_in_keys()
        return self._in_keys

    @in_keys.setter
    def in_keys(self, values) -> None:
        self._in_keys = values

    def _missing_keys(self, tensordict, optional: tuple = ()) -> list[NestedKey]:
        """The ``in_keys`` absent from ``tensordict`` (minus optional ones).

        Every loss calls this first, so an empty batch (NaN means) is refused here.
        """
        refuse_empty(tensordict, type(self).__name__)
        return missing_keys(tensordict, self.in_keys, (*self._optional_keys, *optional))
