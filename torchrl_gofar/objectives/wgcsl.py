"""WGCSL: weighted goal-conditioned supervised learning (Yang et al., 2022) as a TorchRL loss.

A goal-conditioned critic trained by TD (as in DDPG) supplies an advantage,
and the policy regresses onto the data action with the weight (appendix G.1,
eq. 61)::

    w = gamma^(i - t) * clamp(exp(A(s_t, a_t, g)), 0, max_weight)

where ``i - t`` is the number of steps from the transition to the state whose
achieved goal became ``g`` (``goal_offset`` from
:class:`~torchrl_gofar.data.HindsightRelabel`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import distance_loss

from torchrl_gofar.objectives._common import (
    ActorCriticMixin,
    LazyInKeysMixin,
    TD0GammaMixin,
    TransitionKeys,
    as_tuple,
    flat_key,
    join_key,
)
from torchrl_gofar.objectives.gcsl import (
    _check_keys,
    _check_reduction,
    _is_probabilistic,
    _per_sample_actor_loss,
    _resolve_actor_loss,
)

__all__ = ["WGCSLLoss", "wgcsl_weights"]

_ADVANTAGES = ("policy", "data")


def wgcsl_weights(
    advantage: Tensor,
    goal_offset: Tensor | None,
    gamma: Tensor | float,
    max_weight: float | None,
) -> Tensor:
    """``gamma^offset * min(exp(A), max_weight)``; offset weight 1 where ``offset < 0``.

    Plain tensors (``goal_offset``: int, the shape of ``advantage``, or ``None``
    for no offset weight); :meth:`WGCSLLoss.weights` calls it.
    """
    weight = advantage.exp()
    if max_weight is not None:
        weight = weight.clamp(0.0, max_weight)
    if goal_offset is not None:
        offset = goal_offset.reshape(advantage.shape).clamp_min(0).to(weight.dtype)
        gamma = torch.as_tensor(gamma, device=weight.device)
        weight = weight * gamma.to(weight.dtype).pow(offset)
    return weight


class WGCSLLoss(ActorCriticMixin, TD0GammaMixin, LazyInKeysMixin, LossModule):
    r"""Weighted goal-conditioned supervised learning (WGCSL; Yang et al., ICLR 2022).

    Presented in "Rethinking Goal-conditioned Supervised Learning and Its
    Connection to Offline RL", https://arxiv.org/abs/2202.04478; used as a
    baseline in GoFAR (appendix G.1).

    With the clamped TD target
    :math:`y = \mathrm{clip}(r + \gamma (1 - \text{terminated})\,
    \bar Q(s', \bar\pi(s'); g),\ \text{low},\ \text{high})`
    (target actor :math:`\bar\pi` and target critic :math:`\bar Q`):

    * ``loss_qvalue`` :math:`= \mathbb{E}[(Q(s, a; g) - y)^2]` on the data action;
    * ``loss_actor`` :math:`= \mathbb{E}[w\, \ell(\pi, a)]` with the detached
      weight :math:`w = \gamma^{\text{offset}} \min(e^{A}, w_{\max})`, and
      :math:`\ell` the squared error (deterministic actor, public code) or the
      negative log-likelihood (probabilistic actor, eq. 61).

    The advantage is ``"data"`` (default): :math:`A = y - Q(s, a; g)`, the form
    written in the paper (G.1) and that of the GoFAR paper's WGCSL numbers, or
    ``"policy"``: :math:`A = y - Q(s, \pi(s); g)`, the public code's later
    fix. The defaults that are recipe hyper-parameters are ``algorithm=wgcsl``'s
    (``configs/algorithm/wgcsl.yaml``; ``tests/test_defaults.py``).

    Args:
        actor_network (TensorDictModule or ProbabilisticTensorDictSequential):
            the goal-conditioned policy (e.g. :func:`torchrl_gofar.networks.make_actor`).
            A probabilistic actor acts by its deterministic mode inside the
            critic's target and the advantage.
        qvalue_network (TensorDictModule): ``Q(s, a; g)`` reading e.g.
            ``["observation", "desired_goal", "action"]`` and writing
            ``"state_action_value"`` (e.g. :func:`torchrl_gofar.networks.make_qvalue`).

    Keyword Args:
        advantage (str): ``"data"`` (default) or ``"policy"``, see above.
        max_weight (float, optional): the upper bound of ``exp(A)``.
            Defaults to 10.0 (public code). ``None``: no bound.
        use_offset_weight (bool): multiply by ``gamma ** goal_offset``
            (default ``True``). Transitions with ``goal_offset < 0`` (kept or
            random goals, whose distance in steps is unknown) get offset
            weight 1.
        delay_qvalue (bool): use a target critic for :math:`\bar Q`
            (default ``True``; update with :class:`~torchrl.objectives.SoftUpdate`).
        delay_actor (bool): use a target actor for :math:`\bar\pi`
            (default ``True``, as the public DDPG-based code).
        target_bounds (tuple, "auto" or None): clamp of the TD target.
            ``"auto"`` (default): ``(-1/(1-gamma), 0)``, the return range for
            rewards in ``{-1, 0}`` (public code), computed from the value
            estimator's gamma. ``None``: no clamp.
        actor_loss (str): ``"auto"`` (``"nll"`` for a probabilistic actor,
            ``"mse"`` otherwise), ``"mse"`` or ``"nll"``.
        loss_function (str): the critic's distance, ``"l2"`` (default),
            ``"l1"`` or ``"smooth_l1"``.
        reduction (str, optional): ``"mean"`` (default), ``"sum"`` or
            ``"none"``; the TorchRL loss mask (``("collector", "mask")``) drops
            transitions. Diagnostics are always means.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.objectives import SoftUpdate
        >>> from torchrl_gofar.networks import make_actor, make_qvalue
        >>> from torchrl_gofar.objectives import WGCSLLoss
        >>> obs_dim, goal_dim, act_dim, batch = 5, 3, 2, 8
        >>> actor = make_actor(obs_dim, goal_dim, act_dim, hidden=(32, 32))
        >>> qvalue = make_qvalue(obs_dim, goal_dim, act_dim, hidden=(32, 32))
        >>> loss = WGCSLLoss(actor, qvalue)
        >>> _ = loss.make_value_estimator(gamma=0.98)
        >>> updater = SoftUpdate(loss, tau=0.05)
        >>> data = TensorDict({
        ...     "observation": torch.randn(batch, obs_dim),
        ...     "desired_goal": torch.randn(batch, goal_dim),
        ...     "action": torch.rand(batch, act_dim) * 2 - 1,
        ...     "goal_offset": torch.randint(-1, 5, (batch,)),
        ...     "next": {
        ...         "observation": torch.randn(batch, obs_dim),
        ...         "desired_goal": torch.randn(batch, goal_dim),
        ...         "reward": -torch.randint(0, 2, (batch, 1)).float(),
        ...         "done": torch.zeros(batch, 1, dtype=torch.bool),
        ...         "terminated": torch.zeros(batch, 1, dtype=torch.bool),
        ...     },
        ... }, [batch])
        >>> out = loss(data)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_actor', 'loss_qvalue']
        >>> (out["loss_qvalue"] + out["loss_actor"]).backward()
        >>> updater.step()
    """

    @dataclass
    class _AcceptedKeys(TransitionKeys):
        """Maintains default values for all configurable tensordict keys.

        This class defines which tensordict keys can be set using
        ``.set_keys(key_name=key_value)`` and their default values: ``action``,
        ``reward``, ``done``, ``terminated`` (see ``TransitionKeys``) and

        Attributes:
            value (NestedKey): where the critic writes ``Q``.
                Defaults to ``"state_action_value"``.
            goal_offset (NestedKey): steps from the transition to its goal
                (int, ``[*batch]``; ``< 0`` for kept goals). Defaults to
                ``"goal_offset"``.
        """

        value: NestedKey = "state_action_value"
        goal_offset: NestedKey = "goal_offset"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    out_keys = [
        "loss_qvalue",
        "loss_actor",
        "weight_mean",
        "advantage_mean",
        "qvalue_mean",
        "target_mean",
    ]

    actor_network: TensorDictModule
    actor_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams | None
    qvalue_network: TensorDictModule
    qvalue_network_params: TensorDictParams
    target_qvalue_network_params: TensorDictParams | None

    def __init__(
        self,
        actor_network: TensorDictModule,
        qvalue_network: TensorDictModule,
        *,
        advantage: str = "data",
        max_weight: float | None = 10.0,
        use_offset_weight: bool = True,
        delay_qvalue: bool = True,
        delay_actor: bool = True,
        target_bounds: tuple[float, float] | str | None = "auto",
        actor_loss: str = "auto",
        loss_function: str = "l2",
        reduction: str | None = None,
    ) -> None:
        self._in_keys = None
        super().__init__()
        self.reduction = _check_reduction(reduction)
        if advantage not in _ADVANTAGES:
            raise ValueError(f"advantage must be one of {_ADVANTAGES}, got {advantage!r}.")
        if max_weight is not None and not max_weight > 0:
            raise ValueError(f"max_weight must be positive or None, got {max_weight}.")
        if not (target_bounds is None or target_bounds == "auto" or len(target_bounds) == 2):
            raise ValueError(
                f"target_bounds must be 'auto', None or (low, high), got {target_bounds}."
            )
        self.advantage_type = advantage
        self.max_weight = max_weight
        self.use_offset_weight = bool(use_offset_weight)
        self.delay_qvalue = bool(delay_qvalue)
        self.delay_actor = bool(delay_actor)
        self.target_bounds = target_bounds
        self.loss_function = loss_function
        self.probabilistic_actor = _is_probabilistic(actor_network)
        self.actor_loss_type = _resolve_actor_loss(actor_network, actor_loss, "WGCSLLoss")
        self.convert_to_functional(
            actor_network, "actor_network", create_target_params=self.delay_actor
        )
        self.convert_to_functional(
            qvalue_network,
            "qvalue_network",
            create_target_params=self.delay_qvalue,
            compare_against=list(actor_network.parameters()),
        )
        # built now, not on first use: a compiled step then sees the same keys on every call
        self._set_in_keys()

    # -- keys -----------------------------------------------------------------
    @property
    def _optional_keys(self) -> tuple:
        # terminated falls back to done, as in TorchRL's TD estimators
        keys = [("next", *as_tuple(self.tensor_keys.terminated))]
        if not self.use_offset_weight:
            keys.append(flat_key(self.tensor_keys.goal_offset))
        return tuple(flat_key(k) for k in keys)

    def _set_in_keys(self) -> None:
        action = self.tensor_keys.action
        keys = [
            action,
            ("next", self.tensor_keys.reward),
            ("next", self.tensor_keys.done),
            ("next", self.tensor_keys.terminated),
            *self.actor_network.in_keys,
            *[join_key("next", key) for key in self.actor_network.in_keys],
            *self.qvalue_network.in_keys,
            *[join_key("next", key) for key in self.qvalue_network.in_keys if key != action],
        ]
        if self.use_offset_weight:
            keys.append(self.tensor_keys.goal_offset)
        self._in_keys = list(dict.fromkeys(flat_key(k) for k in keys))

    # -- value estimator ---------------------------------------------------------

    @torch.no_grad()
    def td_target(self, tensordict: TensorDictBase) -> Tensor:
        """``clip(r + gamma (1 - terminated) Q_target(s', pi_target(s')), low, high)``, ``[*batch, 1]``."""
        next_td = tensordict.get("next")
        actor_params, q_params = self._bootstrap_params()
        next_q = self._q(next_td, self._act(next_td, actor_params, deterministic=True), q_params)
        return self._clamp(self.value_estimator.value_estimate(tensordict, next_value=next_q))

    def qvalue_loss(self, tensordict: TensorDictBase, target: Tensor) -> tuple[Tensor, Tensor]:
        """``(loss_qvalue, Q(s, a))``: the TD loss on the data action."""
        action = tensordict.get(self.tensor_keys.action)
        q = self._q(tensordict, action, self.qvalue_network_params)
        per_sample = distance_loss(q, target, loss_function=self.loss_function).squeeze(-1)
        return self._reduce_loss(per_sample, tensordict), q

    @torch.no_grad()
    def advantage(
        self,
        tensordict: TensorDictBase,
        target: Tensor,
        q_data: Tensor,
        policy_action: Tensor | None = None,
    ) -> Tensor:
        """``A = y - Q(s, pi(s))`` (``"policy"``) or ``y - Q(s, a)`` (``"data"``), detached.

        ``policy_action``: ``pi(s)`` if already computed (the regression's own forward).
        """
        if self.advantage_type == "data":
            baseline = q_data
        else:
            action = policy_action
            if action is None:
                action = self._act(tensordict, self.actor_network_params, deterministic=True)
            baseline = self._q(tensordict, action, self.qvalue_network_params)
        return (target - baseline.detach()).squeeze(-1)

    @torch.no_grad()
    def weights(self, tensordict: TensorDictBase, advantage: Tensor) -> Tensor:
        """``gamma^offset * min(exp(A), max_weight)`` (offset weight 1 where offset < 0)."""
        offset = tensordict.get(self.tensor_keys.goal_offset) if self.use_offset_weight else None
        return wgcsl_weights(advantage, offset, self._gamma(), self.max_weight)

    def actor_loss(
        self, tensordict: TensorDictBase, weight: Tensor, pred: Tensor | None = None
    ) -> Tensor:
        """Weighted regression of the actor onto the data action.

        ``pred``: a deterministic actor's ``pi(s)`` (with gradient) if already computed.
        """
        if pred is None:
            per_sample = _per_sample_actor_loss(self, tensordict, self.tensor_keys.action)
        else:
            per_sample = (pred - tensordict.get(self.tensor_keys.action)).pow(2).sum(-1)
        return self._reduce_loss(weight.reshape(per_sample.shape) * per_sample, tensordict)

    # -- forward -------------------------------------------------------------------
    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Compute ``loss_qvalue``, ``loss_actor`` and detached diagnostics."""
        _check_keys(self, tensordict, "WGCSLLoss")
        target = self.td_target(tensordict)
        loss_qvalue, q_data = self.qvalue_loss(tensordict, target)
        pred = None
        if self.advantage_type == "policy" and self.actor_loss_type == "mse":
            # pi(s) once: the regression's forward is also the "policy" baseline's action
            pred = self._act(tensordict, self.actor_network_params, deterministic=True)
        advantage = self.advantage(tensordict, target, q_data, pred)
        weight = self.weights(tensordict, advantage)
        loss_actor = self.actor_loss(tensordict, weight, pred)
        out = TensorDict(
            {
                "loss_qvalue": loss_qvalue,
                "loss_actor": loss_actor,
                "weight_mean": weight.mean(),
                "advantage_mean": advantage.mean(),
                "qvalue_mean": q_data.detach().mean(),
                "target_mean": target.mean(),
            },
            batch_size=[],
        )
        self._clear_weakrefs(
            tensordict,
            out,
            "actor_network_params",
            "qvalue_network_params",
            "target_actor_network_params",
            "target_qvalue_network_params",
        )
        return out
