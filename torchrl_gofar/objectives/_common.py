"""Pieces shared by the losses: nested-key helpers and the TD(0) gamma estimator."""

from __future__ import annotations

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
        """The ``in_keys`` absent from ``tensordict`` (minus optional ones)."""
        skip = {as_tuple(k) for k in (*self._optional_keys, *optional)}
        return [
            k for k in self.in_keys if tensordict.get(k, None) is None and as_tuple(k) not in skip
        ]
