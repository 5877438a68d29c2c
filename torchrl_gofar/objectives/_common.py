"""Pieces shared by the losses: nested-key helpers and the TD(0) gamma estimator."""

from __future__ import annotations

import torch
from tensordict.utils import NestedKey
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


def require_batch_keys(loss: LossModule, optional: tuple = TORCHRL_OPTIONAL_KEYS) -> LossModule:
    """Check every batch given to a TorchRL loss we build (a forward pre-hook)."""

    def hook(module, args, kwargs):
        td = args[0] if args else next(iter(kwargs.values()), None)
        if td is not None and hasattr(td, "batch_size"):
            check_batch(td, module.in_keys, type(module).__name__, optional)

    loss.register_forward_pre_hook(hook, with_kwargs=True)
    return loss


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
