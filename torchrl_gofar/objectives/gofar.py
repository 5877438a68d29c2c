"""GoFAR: goal-conditioned f-advantage regression as a TorchRL loss.

The value ``V(s; g)`` solves the dual of occupancy matching (Prop. 4.3, eq. 33)::

    min_V (1 - gamma) E_{(s0, g) ~ mu0, p(g)}[V(s0; g)]
          + E_{(s, a, s', g) ~ d^O}[f*(R(s; g) + gamma V(s'; g) - V(s; g))]

and the policy regresses onto the data's actions weighted by the optimal
density ratio ``d*/d^O = f*'(residual)`` (eq. 34, Algorithm 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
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

from torchrl_gofar.divergences import FDivergence, get_divergence
from torchrl_gofar.objectives._common import (
    LazyInKeysMixin,
    TD0GammaMixin,
    TransitionKeys,
    _check_reduction,
    as_tuple,
    flat_key,
    join_key,
)

__all__ = [
    "GoFARLoss",
    "gofar_diagnostics",
    "gofar_dual_objective",
    "gofar_policy_weights",
    "squared_action_error",
]

_ACTOR_LOSSES = ("auto", "mse", "nll")
_ACTION_REDUCTIONS = ("sum", "mean")


# The math of GoFAR on plain tensors, called by GoFARLoss on what its networks return
# (and usable on any tensors: tests/test_gofar_vs_tabular.py checks them in closed form).
def gofar_dual_objective(
    value_initial: Tensor,
    residual: Tensor,
    divergence: FDivergence,
    *,
    gamma: Tensor | float,
    dual_scale: float = 1.0,
) -> Tensor:
    """``(1 - gamma) E[V(s0)] + dual_scale * E[f*(y)]`` (eq. 33 / eq. 45)."""
    return (1 - gamma) * value_initial.mean() + dual_scale * divergence.dual_term(residual)


def gofar_policy_weights(
    residual: Tensor,
    divergence: FDivergence,
    max_weight: float | None = None,
    sample_weight: Tensor | None = None,
) -> Tensor:
    """Detached ``d*/d^O = f*'(y)`` per transition, optionally clipped at ``max_weight``.

    ``sample_weight`` (e.g. a loss mask) enters the normalisation of a
    normalised divergence (KL's ``exp(y) / E[exp y]``); per-sample ratios ignore it.
    """
    weight = divergence.density_ratio(residual.detach(), sample_weight)
    if max_weight is not None:
        weight = weight.clamp(max=max_weight)
    return weight


def squared_action_error(pred: Tensor, action: Tensor, reduction: str = "sum") -> Tensor:
    """Per-transition ``(pi(s) - a)^2`` summed (Algorithm 2) or averaged (public code) over dims."""
    sq = (pred - action).pow(2)
    return sq.sum(-1) if reduction == "sum" else sq.mean(-1)


def gofar_diagnostics(
    residual: Tensor,
    value: Tensor,
    value_initial: Tensor,
    weight: Tensor,
    reward: Tensor,
    gamma: Tensor | float,
    quantile_levels: Tensor,
) -> dict[str, Tensor]:
    """GoFARLoss's detached diagnostics (see its ``out_keys``) from the loss's pieces."""
    residual, reward = residual.detach(), reward.detach().float()
    reward_mean = reward.mean()
    quantiles = torch.quantile(residual.float().flatten(), quantile_levels)
    return {
        "residual_mean": residual.mean(),
        "value_mean": value.detach().mean(),
        "value_initial_mean": value_initial.detach().mean(),
        "weight_mean": weight.mean(),
        "weight_zero_fraction": (weight == 0).to(weight.dtype).mean(),
        "reward_mean": reward_mean,
        # where V settles when every residual sits at the chi^2 optimum y = -1
        # with a target network (the s0 term aside): V = (1 + r) / (1 - gamma)
        "value_fixed_point": (1 + reward_mean) / (1 - gamma),
        "residual_q10": quantiles[0],
        "residual_q50": quantiles[1],
        "residual_q90": quantiles[2],
    }


class GoFARLoss(TD0GammaMixin, LazyInKeysMixin, LossModule):
    r"""TorchRL implementation of the GoFAR loss (Ma et al., NeurIPS 2022).

    Presented in "Offline Goal-Conditioned Reinforcement Learning via
    f-Advantage Regression", https://arxiv.org/abs/2206.03023.

    With the residual :math:`y = R + \gamma (1 - \text{terminated}) V(s'; g) - V(s; g)`:

    * ``loss_value`` :math:`= (1-\gamma)\,\mathbb{E}[V(s_0; g)] + c\,\mathbb{E}[f_\star(y)]`
      (:math:`c` = ``dual_scale``, 2 by default: the public code's ``mean (y+1)^2``)
      (for KL with ``normalized=True``: :math:`\log \mathbb{E}[e^{y}]`, eq. 47);
    * ``loss_actor`` :math:`= \mathbb{E}[w\, \ell(\pi, a)]` with the detached
      weight :math:`w = f_\star'(y)` (the density ratio :math:`d^*/d^O`) and
      :math:`\ell` the squared error of a deterministic actor to the data
      action (the public code) or the negative log-likelihood of a
      probabilistic actor (Algorithm 2).

    Args:
        actor_network (TensorDictModule or ProbabilisticTensorDictSequential):
            the goal-conditioned policy. A probabilistic actor is regressed by
            weighted log-likelihood, any other module by weighted squared error
            of the action it writes (see ``actor_loss``).
        value_network (TensorDictModule): ``V(s; g)``, reading e.g.
            ``["observation", "desired_goal"]`` and writing ``"state_value"``.

    Keyword Args:
        divergence (str or FDivergence): the f-divergence, a registered name
            (see :func:`~torchrl_gofar.divergences.available_divergences`) or an
            instance. Defaults to ``"chi2_paper"``: the unclipped
            :math:`(y+1)^2/2` loss of the paper (eq. 45) and the public code,
            with policy weights :math:`\max(0, y+1)` (eq. 46). ``"chi2"`` is the
            exact conjugate on density ratios ``x >= 0``; it is the right dual
            for tabular problems (see :mod:`torchrl_gofar.tabular`), but its flat
            region gives no gradient to residuals below -1, and with neural
            value functions V drifts upwards until nearly every weight is zero
            (measured on FetchReach: see ``docs/gofar_loss.md``).
        delay_value (bool): if ``True``, ``V(s')`` comes from a target copy of
            the value network (update it with
            :class:`~torchrl.objectives.SoftUpdate`), as the public code does
            (polyak 0.95 every 20 updates). Defaults to ``True``. ``False``: the
            gradient of the dual objective itself, which flows through ``V(s')``
            as in Algorithm 2.
        actor_loss (str): ``"auto"`` (default) picks ``"nll"`` for a
            probabilistic actor and ``"mse"`` otherwise.
        max_weight (float, optional): clip the policy weights from above (the
            public code clips the KL weights ``exp(y)`` at 10). Defaults to
            ``None`` (no clipping).
        dual_scale (float): the factor :math:`c` in front of
            :math:`\mathbb{E}[f_\star(y)]`. The paper's chi^2 loss (eq. 45) is
            ``(y+1)^2/2`` (``c = 1`` with ``"chi2_paper"``); the public code
            minimises ``(1-gamma) V(s0) + mean (y+1)^2``, i.e. ``c = 2``, which
            halves the initial-state term's weight relative to the residuals.
            Defaults to ``2.0`` (the public code).
        reduction (str, optional): ``"mean"`` (default), ``"sum"`` or ``"none"``
            (per-transition ``loss_value`` / ``loss_actor``, shape of the batch;
            refused for a normalised dual such as KL's, which is not a mean of
            per-transition terms). The TorchRL loss mask
            (``("collector", "mask")``) drops transitions from both losses (and
            from KL's normalisation). Diagnostics are always means.
        action_reduction (str): how the squared error of a deterministic actor
            is reduced over action dimensions: ``"mean"`` (default; the public
            code's ``mean(w * (pi(s) - a)^2)`` over batch and action dims) or
            ``"sum"`` (the log-likelihood of a fixed-variance Gaussian,
            Algorithm 2). Ignored with ``actor_loss="nll"``.

    **Defaults.** Every default above that is also a hyper-parameter of the
    recipe is the default profile's, ``algorithm=gofar`` (the public code,
    ``torchrl_gofar/configs/algorithm/gofar.yaml``; ``tests/test_defaults.py``
    keeps them equal). The paper's Algorithm 2 is ``delay_value=False,
    dual_scale=1.0, action_reduction="sum"``; the ``gofar_paper`` profile
    takes the appendix's ``dual_scale`` and ``action_reduction`` and keeps the
    target network.

    **Initial states.** The :math:`s_0` term reads a sub-tensordict of the
    input, under the ``initial`` key (``"initial"`` by default), holding the
    keys the value network reads: e.g. ``("initial", "observation")`` the first
    observation of the sampled transition's episode and
    ``("initial", "desired_goal")`` that transition's goal (the public code's
    choice, and what the hindsight-relabeling transform writes). Its batch
    shape starts with the transitions' and may add trailing dims, e.g.
    ``[N, K]`` for K initial states per transition; the term averages over all.

    **Reward.** ``("next", "reward")`` holds :math:`R(s_t; g)`: the
    discriminator's logit (:class:`GoalDiscriminatorReward`) for GoFAR, or the
    task reward for GoFAR (binary).

    The dual variable ``V`` is not constrained to be non-negative: the flow
    constraints it prices are equalities, so the ``V >= 0`` of eq. 33 is not
    needed (the public code does not clamp either).

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.modules import MLP
        >>> from torchrl_gofar.objectives import GoFARLoss
        >>> obs_dim, goal_dim, act_dim, batch = 5, 3, 2, 8
        >>> class GoalCat(nn.Module):
        ...     def __init__(self, out, tanh=False):
        ...         super().__init__()
        ...         self.mlp = MLP(in_features=obs_dim + goal_dim, out_features=out,
        ...                        num_cells=[32, 32])
        ...         self.tanh = tanh
        ...     def forward(self, obs, goal):
        ...         out = self.mlp(torch.cat([obs, goal], -1))
        ...         return out.tanh() if self.tanh else out
        >>> actor = TensorDictModule(
        ...     GoalCat(act_dim, tanh=True), ["observation", "desired_goal"], ["action"])
        >>> value = TensorDictModule(
        ...     GoalCat(1), ["observation", "desired_goal"], ["state_value"])
        >>> loss = GoFARLoss(actor, value, divergence="chi2_paper")
        >>> _ = loss.make_value_estimator(gamma=0.98)
        >>> data = TensorDict({
        ...     "observation": torch.randn(batch, obs_dim),
        ...     "desired_goal": torch.randn(batch, goal_dim),
        ...     "action": torch.rand(batch, act_dim) * 2 - 1,
        ...     "next": {
        ...         "observation": torch.randn(batch, obs_dim),
        ...         "desired_goal": torch.randn(batch, goal_dim),
        ...         "reward": torch.randn(batch, 1),
        ...         "done": torch.zeros(batch, 1, dtype=torch.bool),
        ...         "terminated": torch.zeros(batch, 1, dtype=torch.bool),
        ...     },
        ...     "initial": {
        ...         "observation": torch.randn(batch, obs_dim),
        ...         "desired_goal": torch.randn(batch, goal_dim),
        ...     },
        ... }, [batch])
        >>> out = loss(data)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_actor', 'loss_value']
        >>> (out["loss_value"] + out["loss_actor"]).backward()
    """

    @dataclass
    class _AcceptedKeys(TransitionKeys):
        """Maintains default values for all configurable tensordict keys.

        This class defines which tensordict keys can be set using
        ``.set_keys(key_name=key_value)`` and their default values: ``action``,
        ``reward``, ``done``, ``terminated`` (see ``TransitionKeys``) and

        Attributes:
            value (NestedKey): where the value network writes ``V(s; g)``.
                Defaults to ``"state_value"``.
            initial (NestedKey): the sub-tensordict holding initial states
                (with their goals) for the ``(1 - gamma) E[V(s0; g)]`` term.
                Defaults to ``"initial"``.
        """

        value: NestedKey = "state_value"
        initial: NestedKey = "initial"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    out_keys = [
        "loss_value",
        "loss_actor",
        "residual_mean",
        "value_mean",
        "value_initial_mean",
        "weight_mean",
        "weight_zero_fraction",
        "reward_mean",
        "value_fixed_point",
        "residual_q10",
        "residual_q50",
        "residual_q90",
    ]

    actor_network: TensorDictModule
    actor_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams | None
    value_network: TensorDictModule
    value_network_params: TensorDictParams
    target_value_network_params: TensorDictParams | None

    def __init__(
        self,
        actor_network: TensorDictModule,
        value_network: TensorDictModule,
        *,
        divergence: str | FDivergence = "chi2_paper",
        delay_value: bool = True,
        actor_loss: str = "auto",
        max_weight: float | None = None,
        dual_scale: float = 2.0,
        action_reduction: str = "mean",
        reduction: str | None = None,
    ) -> None:
        self._in_keys = None
        super().__init__()
        reduction = _check_reduction(reduction)
        self.reduction = reduction
        if actor_loss not in _ACTOR_LOSSES:
            raise ValueError(f"actor_loss must be one of {_ACTOR_LOSSES}, got {actor_loss!r}.")
        if max_weight is not None and not max_weight > 0:
            raise ValueError(f"max_weight must be positive or None, got {max_weight}.")
        if not (isinstance(dual_scale, (int, float)) and math.isfinite(dual_scale)) or not (
            dual_scale > 0
        ):
            raise ValueError(f"dual_scale must be a positive finite number, got {dual_scale!r}.")
        if action_reduction not in _ACTION_REDUCTIONS:
            raise ValueError(
                f"action_reduction must be one of {_ACTION_REDUCTIONS}, got {action_reduction!r}."
            )
        self.dual_scale = float(dual_scale)
        self.action_reduction = action_reduction
        # a buffer, not a tensor built per call: no host-to-device copy in the loop
        self.register_buffer("_quantile_levels", torch.tensor([0.1, 0.5, 0.9]), persistent=False)
        self.divergence = get_divergence(divergence)
        # a dual that is an expectation of a per-transition term f*(y) (all but the
        # normalised KL's log-mean-exp) can be returned per transition
        self._per_sample_dual = type(self.divergence).dual_term is FDivergence.dual_term
        if reduction == "none" and not self._per_sample_dual:
            self._refuse_unreduced()
        self.delay_value = bool(delay_value)
        self.max_weight = max_weight
        self.probabilistic_actor = isinstance(
            actor_network, (ProbabilisticTensorDictSequential, ProbabilisticTensorDictModule)
        )
        if actor_loss == "auto":
            actor_loss = "nll" if self.probabilistic_actor else "mse"
        if actor_loss == "nll" and not self.probabilistic_actor:
            raise ValueError(
                "actor_loss='nll' needs a probabilistic actor (e.g. torchrl.modules."
                "ProbabilisticActor); got " + type(actor_network).__name__ + "."
            )
        self.actor_loss_type = actor_loss

        self.convert_to_functional(actor_network, "actor_network", create_target_params=False)
        self.convert_to_functional(
            value_network, "value_network", create_target_params=self.delay_value
        )
        # built now, not on first use: a compiled step then sees the same keys on every call
        self._set_in_keys()

    # -- keys -----------------------------------------------------------------
    def _set_in_keys(self) -> None:
        keys = [
            self.tensor_keys.action,
            ("next", self.tensor_keys.reward),
            ("next", self.tensor_keys.done),
            ("next", self.tensor_keys.terminated),
            *self.actor_network.in_keys,
            *self.value_network.in_keys,
            *[join_key("next", key) for key in self.value_network.in_keys],
            *[join_key(self.tensor_keys.initial, key) for key in self.value_network.in_keys],
        ]
        self._in_keys = list(dict.fromkeys(flat_key(k) for k in keys))

    def _check_keys(self, tensordict: TensorDictBase) -> None:
        missing = self._missing_keys(
            tensordict, (("next", *as_tuple(self.tensor_keys.terminated)),)
        )
        if missing:
            raise KeyError(
                f"GoFARLoss: the input tensordict lacks {missing}. Rename them with "
                "loss.set_keys(...) (accepted: "
                f"{list(self._AcceptedKeys.__dataclass_fields__)}) or check the "
                "networks' in_keys. Initial states go under the "
                f"{self.tensor_keys.initial!r} sub-tensordict."
            )

    # -- value estimator ---------------------------------------------------------

    # -- pieces -------------------------------------------------------------------
    def _value(self, tensordict: TensorDictBase, params: TensorDictBase) -> Tensor:
        td = tensordict.select(*self.value_network.in_keys)
        with params.to_module(self.value_network, preserve_module_state=False):
            self.value_network(td)
        return td.get(self.tensor_keys.value)

    def _values(self, tensordict: TensorDictBase) -> tuple[Tensor, Tensor, Tensor]:
        """``(V(s), V(s'), V(s0))``, in one network call where the batches allow.

        ``V(s)``, ``V(s0)`` and (without a target network) ``V(s')`` read the same
        network: one call on the three batches concatenated makes one larger
        matmul per layer instead of three (what a user's loop would otherwise
        pay for in network calls). Initial states with extra dims (``[N, K]``)
        are evaluated on their own.
        """
        keys = self.value_network.in_keys
        initial = tensordict.get(self.tensor_keys.initial)
        parts = [tensordict, initial]
        if not self.delay_value:
            parts.append(tensordict.get("next"))
        if all(p.batch_size == tensordict.batch_size for p in parts):
            merged = torch.cat([p.select(*keys) for p in parts], 0)
            values = self._value(merged, self.value_network_params)
            chunks = values.split(tensordict.batch_size[0], 0)
            value, value_initial = chunks[0], chunks[1]
            next_value = None if self.delay_value else chunks[2]
        else:
            value = self._value(tensordict, self.value_network_params)
            value_initial = self._value(initial, self.value_network_params)
            next_value = None
            if not self.delay_value:
                next_value = self._value(tensordict.get("next"), self.value_network_params)
        if self.delay_value:
            next_value = self._value(
                tensordict.get("next"), self.target_value_network_params
            ).detach()
        return value, next_value, value_initial

    def _residual(self, tensordict: TensorDictBase, value: Tensor, next_value: Tensor) -> Tensor:
        return self.value_estimator.value_estimate(tensordict, next_value=next_value) - value

    def residual(self, tensordict: TensorDictBase) -> tuple[Tensor, Tensor]:
        """``(y, V(s))``: the dual residual ``R + gamma (1-term) V(s') - V(s)`` and ``V(s)``.

        ``V(s')`` carries gradients unless ``delay_value`` (target params).
        """
        value, next_value, _ = self._values(tensordict)
        return self._residual(tensordict, value, next_value), value

    def value_loss(
        self,
        tensordict: TensorDictBase,
        residual: Tensor | None = None,
        value_initial: Tensor | None = None,
    ) -> tuple[Tensor, dict]:
        """The dual objective ``(1 - gamma) E[V(s0)] + E[f*(y)]`` and diagnostics.

        ``residual`` and ``value_initial`` (``V(s0)``) are computed when not given.
        """
        value = None
        if residual is None:
            value, next_value, value_initial = self._values(tensordict)
            residual = self._residual(tensordict, value, next_value)
        elif value_initial is None:
            value_initial = self._value(
                tensordict.get(self.tensor_keys.initial), self.value_network_params
            )
        gamma = self.value_estimator.gamma.to(value_initial.dtype)
        mask = self._mask(tensordict, residual)
        if self.reduction == "mean" and mask is None:
            loss = gofar_dual_objective(
                value_initial, residual, self.divergence, gamma=gamma, dual_scale=self.dual_scale
            )
        else:
            # per transition: its (mean over K) initial value and its residual
            v0 = value_initial.reshape(*residual.shape[:-1], -1).mean(-1, keepdim=True)
            if mask is not None:
                # dropped transitions may hold NaN: select them out before any arithmetic,
                # so that neither the loss nor its gradient sees them
                residual = torch.where(mask, residual, torch.zeros_like(residual))
                v0 = torch.where(mask, v0, torch.zeros_like(v0))
            if self._per_sample_dual:
                terms = (1 - gamma) * v0 + self.dual_scale * self.divergence.f_star(residual)
                loss = self._reduce_loss(terms.squeeze(-1), tensordict)
            else:  # a normalised dual: the mask weights the expectation
                if self.reduction == "none":  # set after construction, which refuses it
                    self._refuse_unreduced()
                w = None if mask is None else mask.to(residual.dtype)
                v0_mean = v0.mean() if w is None else (v0 * w).sum() / w.sum().clamp_min(1)
                loss = (1 - gamma) * v0_mean + self.dual_scale * self.divergence.dual_term(
                    residual, w
                )
                if self.reduction == "sum":  # the sum over transitions of the per-transition mean
                    loss = loss * (residual.numel() if w is None else w.sum())
        metadata = {"value_initial_mean": value_initial.detach().mean()}
        if value is not None:
            metadata["value_mean"] = value.detach().mean()
        return loss, metadata

    def _refuse_unreduced(self) -> None:
        raise ValueError(
            f"reduction='none' needs a dual that is a mean of per-transition terms; "
            f"{self.divergence!r}'s is not (use 'mean' or 'sum')."
        )

    def _mask(self, tensordict: TensorDictBase, like: Tensor) -> Tensor | None:
        """The TorchRL loss mask (``("collector", "mask")`` by default) shaped like ``like``."""
        mask = None
        for key in self._loss_mask_keys():
            found = tensordict.get(key, default=None)
            if found is not None:
                found = found.reshape(like.shape).bool()
                mask = found if mask is None else mask & found
        return mask

    def policy_weights(self, residual: Tensor, tensordict: TensorDictBase | None = None) -> Tensor:
        """Detached ``d*/d^O`` for each transition (optionally clipped at ``max_weight``)."""
        mask = self._mask(tensordict, residual) if tensordict is not None else None
        sample_weight = None if mask is None else mask.to(residual.dtype)
        if mask is not None:  # dropped transitions may hold NaN (a normalised ratio sees all)
            residual = torch.where(mask, residual, torch.zeros_like(residual))
        return gofar_policy_weights(residual, self.divergence, self.max_weight, sample_weight)

    def actor_loss(self, tensordict: TensorDictBase, weight: Tensor) -> tuple[Tensor, dict]:
        """Weighted regression of the actor onto the data action."""
        action = tensordict.get(self.tensor_keys.action)
        td = tensordict.select(*self.actor_network.in_keys)
        weight = weight.reshape(tensordict.batch_size) if weight.ndim else weight
        with self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            if self.actor_loss_type == "nll":
                dist = self.actor_network.get_dist(td)
                log_prob = dist.log_prob(action)
                if log_prob.shape == action.shape and action.ndim > len(tensordict.batch_size):
                    log_prob = log_prob.sum(-1)  # factorised distribution
                per_sample = -log_prob
            else:
                pred = self.actor_network(td).get(self.tensor_keys.action)
                per_sample = squared_action_error(pred, action, self.action_reduction)
        return self._reduce_loss(weight * per_sample, tensordict), {}

    # -- forward -------------------------------------------------------------------
    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Compute ``loss_value``, ``loss_actor`` and detached diagnostics."""
        self._check_keys(tensordict)
        value, next_value, value_initial = self._values(tensordict)
        residual = self._residual(tensordict, value, next_value)
        loss_value, metadata = self.value_loss(tensordict, residual, value_initial)
        weight = self.policy_weights(residual, tensordict)
        loss_actor, _ = self.actor_loss(tensordict, weight.squeeze(-1))
        reward = tensordict.get(("next", self.tensor_keys.reward))
        gamma = self.value_estimator.gamma.to(torch.float32)
        diagnostics = gofar_diagnostics(
            residual,
            value,
            metadata["value_initial_mean"],
            weight,
            reward,
            gamma,
            self._quantile_levels.to(residual.device),
        )
        out = TensorDict(
            {"loss_value": loss_value, "loss_actor": loss_actor, **diagnostics},
            batch_size=[],
        )
        self._clear_weakrefs(
            tensordict,
            out,
            "actor_network_params",
            "value_network_params",
            "target_value_network_params",
        )
        return out
