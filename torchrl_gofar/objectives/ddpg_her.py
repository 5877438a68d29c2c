"""Offline DDPG + HER: TorchRL's ``DDPGLoss`` with a clamped TD(0) target.

The GoFAR paper's DDPG baseline (appendix G.1, eqs. 57-58) is goal-conditioned
DDPG trained on the offline dataset with hindsight relabeling. Nothing is
re-implemented here: :func:`make_ddpg_her_loss` configures
:class:`HERDDPGLoss` (a :class:`~torchrl.objectives.DDPGLoss` whose TD(0)
target is clamped by :class:`ClampedTD0Estimator`; the online trainer of
:mod:`torchrl_gofar.online` uses the same loss). Relabeling is not the
loss's business: the HER ratio (0.5 for the paper's DDPG column) is set on the
:class:`~torchrl_gofar.data.HindsightRelabel` transform of the replay buffer.
See ``docs/baselines/ddpg_her.md``.
"""

from __future__ import annotations

from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import unravel_key
from torchrl.objectives import DDPGLoss, ValueEstimators
from torchrl.objectives.utils import default_value_kwargs
from torchrl.objectives.value import TD0Estimator

from torchrl_gofar.objectives._common import check_batch

__all__ = ["ClampedTD0Estimator", "DDPG_HER_RELABEL_RATIO", "HERDDPGLoss", "make_ddpg_her_loss"]


class ClampedTD0Estimator(TD0Estimator):
    """TD(0) target ``r + gamma * (1 - terminated) * V'(s')`` clamped to ``[clamp_min, clamp_max]``.

    TorchRL's losses take their bootstrapped targets from a value estimator's
    ``value_estimate``; clamping there keeps the loss untouched and works with
    any loss that accepts a TD(0) estimator (``loss.make_value_estimator(est)``).
    The public HER code clips the DDPG target to ``[-1/(1-gamma), 0]`` for its
    {-1, 0} rewards (``clip_return``); see :func:`return_bounds`.
    """

    def __init__(
        self, *, clamp_min: float | None = None, clamp_max: float | None = None, **kwargs
    ) -> None:
        super().__init__(**kwargs)
        if clamp_min is not None and clamp_max is not None and clamp_min > clamp_max:
            raise ValueError(f"clamp_min {clamp_min} > clamp_max {clamp_max}.")
        self.clamp_min = clamp_min
        self.clamp_max = clamp_max

    def value_estimate(self, tensordict, target_params=None, next_value=None, **kwargs):
        target = super().value_estimate(
            tensordict, target_params=target_params, next_value=next_value, **kwargs
        )
        if self.clamp_min is None and self.clamp_max is None:
            return target
        return target.clamp(self.clamp_min, self.clamp_max)


#: DDPGLoss's own outputs, read once (TorchRL's select_out_keys may later replace the
#: class attribute by a property)
_DDPG_OUT_KEYS = tuple(DDPGLoss.out_keys)


class HERDDPGLoss(DDPGLoss):
    """TorchRL's :class:`~torchrl.objectives.DDPGLoss` with HER's two additions.

    * the value target is clamped (``target_clamp=(low, high)``) through a
      :class:`ClampedTD0Estimator`, built by :meth:`make_value_estimator`
      whenever a TD(0) estimator is asked for (the default);
    * ``loss_action_l2 = action_l2 * mean((pi(s, g) / max_action)^2)``, the
      public HER code's penalty on the actor's actions (``action_l2 = 1``; the
      HER paper describes a penalty on the tanh pre-activations for the same
      purpose: keep tanh out of saturation). Add it to ``loss_actor``.

    Target actor and critic are both delayed by default (HER's target network
    holds both), to be updated with :class:`~torchrl.objectives.SoftUpdate`.
    Everything else (keys, ``loss_actor`` / ``loss_value``, ``td_error``)
    is DDPGLoss's.
    """

    # complete out_keys, as a class attribute: tensordict turns it into the property that
    # keeps the source apart from a select_out_keys selection (keyword calls see all)
    out_keys = [*_DDPG_OUT_KEYS, "loss_action_l2"]

    def __init__(
        self,
        actor_network: TensorDictModule,
        value_network: TensorDictModule,
        *,
        gamma: float = 0.98,
        target_clamp: tuple[float | None, float | None] | None = None,
        action_l2: float = 1.0,
        max_action: float = 1.0,
        delay_actor: bool = True,
        delay_value: bool = True,
        loss_function: str = "l2",
        reduction: str | None = None,
    ) -> None:
        super().__init__(
            actor_network,
            value_network,
            loss_function=loss_function,
            delay_actor=delay_actor,
            delay_value=delay_value,
            reduction=reduction,
        )
        self.target_clamp = None if target_clamp is None else tuple(target_clamp)
        self.action_l2 = float(action_l2)
        self.max_action = float(max_action)
        self.action_key = actor_network.out_keys[0]
        self.make_value_estimator(ValueEstimators.TD0, gamma=gamma)

    def _set_in_keys(self) -> None:
        super()._set_in_keys()
        # only what is read: the next action comes from the target actor and the priority
        # weight is used when present (a prioritised sampler). A listed key that is absent
        # makes tensordict take a TensorDict call for a keyword call (and select_out_keys
        # then filters nothing).
        unused = {unravel_key(("next", key)) for key in self.actor_network.out_keys}
        unused.add(unravel_key(self.tensor_keys.priority_weight))
        self._in_keys = [k for k in self._in_keys if k not in unused]

    def make_value_estimator(self, value_type=None, **hyperparams):
        if value_type is None:
            value_type = self.default_value_estimator
        if getattr(self, "target_clamp", None) is None:
            return super().make_value_estimator(value_type, **hyperparams)
        if value_type != ValueEstimators.TD0:  # the clamp would silently be lost
            raise NotImplementedError(
                f"Value type {value_type} is not implemented for HERDDPGLoss with a "
                "target clamp: HER's clamped target is one-step. Supported value types: "
                "['TD0'] (or target_clamp=None for TorchRL's estimators)."
            )
        hp = dict(default_value_kwargs(ValueEstimators.TD0))
        hp.update(hyperparams)
        hp.setdefault("device", self._default_device)
        low, high = self.target_clamp
        estimator = ClampedTD0Estimator(
            value_network=self.actor_critic, clamp_min=low, clamp_max=high, **hp
        )
        estimator.set_keys(
            value=self.tensor_keys.state_action_value,
            reward=self.tensor_keys.reward,
            done=self.tensor_keys.done,
            terminated=self.tensor_keys.terminated,
        )
        self._value_estimator = estimator
        self.value_type = ValueEstimators.TD0
        return self

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """TorchRL's DDPG losses plus the action penalty, with one actor forward for both.

        ``loss_value`` is :meth:`DDPGLoss.loss_value`; the actor's ``pi(s)`` feeds
        both ``loss_actor`` (``-Q(s, pi(s))`` through the critic's detached
        parameters, as :meth:`DDPGLoss.loss_actor`) and ``loss_action_l2``, instead
        of being computed twice.
        """
        check_batch(tensordict, self.in_keys, "HERDDPGLoss")  # in_keys: only what is read
        loss_value, metadata = self.loss_value(tensordict)
        weights = self._maybe_get_priority_weight(tensordict)
        td = tensordict.select(
            *self.actor_in_keys, *self.value_exclusive_keys, strict=False
        ).detach()
        with self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            td = self.actor_network(td)
        action = td.get(self.action_key)
        with self._cached_detached_value_params.to_module(
            self.value_network, preserve_module_state=False
        ):
            td = self.value_network(td)
        loss_actor = -td.get(self.tensor_keys.state_action_value).squeeze(-1)
        loss_actor = self._reduce_loss(loss_actor, tensordict=tensordict, weights=weights)
        per_sample = self.action_l2 * (action / self.max_action).pow(2).mean(-1)
        out = TensorDict(
            {
                "loss_actor": loss_actor,
                "loss_value": loss_value,
                **metadata,
                "loss_action_l2": self._reduce_loss(per_sample, tensordict),
            },
            batch_size=[],
        )
        self._clear_weakrefs(
            tensordict,
            out,
            "value_network_params",
            "target_value_network_params",
            "target_actor_network_params",
            "actor_network_params",
        )
        return out


#: the relabel ratio of the paper's DDPG baseline (tables 4-6, "(0.5)" on most
#: tasks; 0.2 on FetchReach and D'ClawTurn); set it on the relabel transform.
DDPG_HER_RELABEL_RATIO = 0.5


def make_ddpg_her_loss(
    actor: TensorDictModule,
    qvalue: TensorDictModule,
    *,
    gamma: float = 0.98,
    target_clamp: tuple[float | None, float | None] | str | None = "auto",
    action_l2: float = 1.0,
    max_action: float = 1.0,
    delay_actor: bool = True,
    delay_value: bool = True,
    loss_function: str = "l2",
    reduction: str | None = None,
) -> HERDDPGLoss:
    r"""Goal-conditioned DDPG for offline data (the GoFAR paper's DDPG baseline).

    Returns a :class:`HERDDPGLoss`, i.e. TorchRL's
    :class:`~torchrl.objectives.DDPGLoss` with

    * ``loss_value`` :math:`= \mathbb{E}[(Q(s, a, g) - [r + \gamma \bar Q(s', \bar\pi(s', g), g)])^2]`,
      the target clamped to ``target_clamp``;
    * ``loss_actor`` :math:`= -\mathbb{E}[Q(s, \pi(s, g), g)]`;
    * ``loss_action_l2`` :math:`=` ``action_l2`` :math:`\cdot \mathbb{E}[(\pi(s, g)/\text{max\_action})^2]`
      (the HER code's action penalty; ``action_l2=0`` drops it).

    Goal-conditioned networks simply read the goal too (e.g.
    ``in_keys=["observation", "desired_goal", "action"]``). The relabel
    transform supplies the goals and rewards: use
    ``HindsightRelabel(..., strategy="future", relabel_ratio=DDPG_HER_RELABEL_RATIO)``.

    Args:
        actor (TensorDictModule): deterministic goal-conditioned actor writing ``"action"``.
        qvalue (TensorDictModule): ``Q(s, a, g)`` writing ``"state_action_value"``.

    Keyword Args:
        gamma (float): discount. Defaults to 0.98 (table 3).
        target_clamp: ``"auto"`` (default): :math:`[-1/(1-\gamma), 0]`, the range
            of returns of {-1, 0} rewards (the public code); ``(low, high)``;
            or ``None`` for no clamp.
        action_l2 (float): action penalty coefficient. Defaults to 1.0 (HER code).
        max_action (float): action scale for the penalty. Defaults to 1.0.
        delay_actor, delay_value (bool): target networks (update them with
            :class:`~torchrl.objectives.SoftUpdate`). Default to ``True``.
        loss_function (str): TD loss. Defaults to ``"l2"``.

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl_gofar.objectives import make_ddpg_her_loss
        >>> class Cat(nn.Module):
        ...     def __init__(self, n_in, n_out):
        ...         super().__init__()
        ...         self.lin = nn.Linear(n_in, n_out)
        ...     def forward(self, *x):
        ...         return self.lin(torch.cat(x, -1))
        >>> actor = TensorDictModule(Cat(5, 2), ["observation", "desired_goal"], ["action"])
        >>> qvalue = TensorDictModule(
        ...     Cat(7, 1), ["observation", "desired_goal", "action"], ["state_action_value"])
        >>> loss = make_ddpg_her_loss(actor, qvalue, gamma=0.98)
        >>> data = TensorDict({
        ...     "observation": torch.randn(4, 3), "desired_goal": torch.randn(4, 2),
        ...     "action": torch.rand(4, 2) * 2 - 1,
        ...     "next": {"observation": torch.randn(4, 3), "desired_goal": torch.randn(4, 2),
        ...              "reward": -torch.ones(4, 1),
        ...              "done": torch.zeros(4, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(4, 1, dtype=torch.bool)},
        ... }, [4])
        >>> out = loss(data)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_action_l2', 'loss_actor', 'loss_value']
    """
    if isinstance(target_clamp, str):
        if target_clamp != "auto":
            raise ValueError(
                f"target_clamp must be 'auto', None or (low, high), got {target_clamp!r}."
            )
        if not 0.0 <= gamma < 1.0:
            raise ValueError(f"target_clamp='auto' needs 0 <= gamma < 1, got {gamma}.")
        target_clamp = (-1.0 / (1.0 - gamma), 0.0)
    return HERDDPGLoss(
        actor,
        qvalue,
        gamma=gamma,
        target_clamp=target_clamp,
        action_l2=action_l2,
        max_action=max_action,
        delay_actor=delay_actor,
        delay_value=delay_value,
        loss_function=loss_function,
        reduction=reduction,
    )
