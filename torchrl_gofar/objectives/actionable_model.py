"""ActionableModel (AM) as a TorchRL loss: goal-conditioned DDPG + conservative term + goal chaining.

Actionable Models (Chebotar et al., ICML 2021) as the GoFAR paper implements
it (appendix G.1): DDPG's critic (eq. 57) and actor (eq. 58) objectives, plus
the conservative term of eq. 59 in the critic update,

.. math::

    \\mathbb{E}_{(s, g) \\sim d^{\\tilde O},\\; a \\sim \\exp(Q)}[Q(s, a, g)],

approximated with 10 uniformly random actions, and *goal chaining*: half of
the relabeled transitions get random dataset goals whose target is the
current Q estimate (the relabel transform's ``"random"`` source). See
``docs/baselines/actionable_model.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import (
    distance_loss,
)

from torchrl_gofar.goal_sources import RANDOM_GOAL_SOURCE
from torchrl_gofar.objectives._common import (
    ActorCriticMixin,
    LazyInKeysMixin,
    TD0GammaMixin,
    TransitionKeys,
    _check_reduction,
    as_tuple,
    flat_key,
    join_key,
)

__all__ = ["ActionableModelLoss"]

_CHAIN_TARGETS = ("next_q", "td", "public")


def public_chain_index(
    n: int, generator: torch.Generator | None = None, device: torch.device | str | None = None
) -> Tensor:
    """``[n]``: the row whose goal each row of a batch of ``n`` trains on under the public
    code's chaining: rows ``< n//2`` their own, the rest a random permutation of that half
    (one ``randperm`` from ``generator``, drawn on ``device``: no host-to-device copy)."""
    perm = torch.randperm(n - n // 2, generator=generator, device=device) + n // 2
    return torch.cat([torch.arange(n // 2, device=device), perm])


class ActionableModelLoss(ActorCriticMixin, TD0GammaMixin, LazyInKeysMixin, LossModule):
    r"""TorchRL implementation of the ActionableModel baseline of the GoFAR paper.

    Actionable Models: Chebotar et al., "Actionable Models: Unsupervised Offline
    Reinforcement Learning of Robotic Skills", https://arxiv.org/abs/2104.07749;
    the variant here is the one of GoFAR's appendix G.1 (DDPG + eq. 59 + goal
    chaining), https://arxiv.org/abs/2206.03023.

    With the target networks :math:`\bar Q, \bar\pi` and the clamp
    :math:`[\cdot]` to ``target_bounds``:

    * TD target :math:`y = [r + \gamma (1 - \text{terminated}) \bar Q(s', \bar\pi(s', g), g)]`;
      for *chained* rows (``goal_source == "random"`` when ``goal_chaining``)
      :math:`y = [\bar Q(s', \bar\pi(s', g), g)]` (``chain_target="next_q"``,
      default) or the ordinary TD target (``chain_target="td"``);
    * ``loss_qvalue`` :math:`= \mathbb{E}[(Q(s, a, g) - y)^2]`;
    * ``loss_conservative`` :math:`= \alpha\, \mathbb{E}_{s,g}[\sum_i w_i Q(s, a_i, g)]`
      with :math:`a_1..a_N \sim U(\text{action\_low}, \text{action\_high})` and
      the *detached* self-normalised importance weights
      :math:`w = \mathrm{softmax}_i(Q(s, a_i, g))`: the Monte-Carlo estimate of
      eq. 59's :math:`\mathbb{E}_{a \sim \exp(Q)/Z}[Q]` from a uniform proposal.
      Its gradient, :math:`\sum_i w_i \nabla Q(s, a_i, g)`, equals that of
      :math:`\log\sum_i \exp Q(s, a_i, g)` (CQL(H) over uniform actions);
      with ``subtract_data_q=True`` the data action's :math:`Q(s, a, g)` is
      subtracted as in CQL (not in eq. 59, off by default);
    * ``loss_actor`` :math:`= -\mathbb{E}[Q(s, \pi(s, g), g)]` (DDPG, eq. 58),
      the critic's parameters detached.

    The objective is the sum of the ``loss_*`` entries. Update the target
    networks with :class:`~torchrl.objectives.SoftUpdate`.

    Args:
        actor_network (TensorDictModule): deterministic goal-conditioned actor,
            e.g. reading ``["observation", "desired_goal"]`` and writing
            ``"action"``.
        qvalue_network (TensorDictModule): ``Q(s, a, g)``, reading e.g.
            ``["observation", "desired_goal", "action"]`` and writing
            ``"state_action_value"``.

    Keyword Args:
        num_random_actions (int): uniformly random actions per state for the
            conservative term. Defaults to 10 (G.1).
        conservative_coeff (float): :math:`\alpha`. Defaults to 1.0 (eq. 59
            is added with no coefficient).
        subtract_data_q (bool): subtract :math:`Q(s, a_{data}, g)` from the
            conservative term (CQL's form). Defaults to ``False`` (eq. 59).
        goal_chaining (bool): give rows whose ``goal_source`` is
            ``"random"`` the chained target. Needs the ``goal_source`` entry
            written by :class:`~torchrl_gofar.data.HindsightRelabel` (set the
            share of random goals on the transform, e.g.
            ``{"current": 0.5, "future": 0.25, "random": 0.25}``). Defaults
            to ``True``; the paper switches it off for Push, PickAndPlace and
            Slide. With ``False`` random-goal rows are ordinary TD rows.
        chain_target (str): ``"public"`` (default, the recipe's ``algorithm=am``
            default: ``configs/algorithm/am.yaml``, see ``tests/test_defaults.py``;
            described last) or ``"next_q"``: the chained target is the
            clamped target-network estimate :math:`\bar Q(s', \bar\pi(s', g), g)`
            (the reward and discount of the unreached random goal are not
            used); ``"td"``: the ordinary TD target on the random goal;
            ``"public"``: the public GoFAR code's chaining
            (``rl_modules/actionablemodel_agent.py``), which does not read
            ``goal_source``: the second half of the batch (rows ``B//2..B-1``)
            gets the goals of those rows shuffled among them, :math:`g_c`, and
            the target :math:`[Q(s, a, g_c) + \gamma \bar Q(s', \bar\pi(s', g), g)]`
            with the online critic's :math:`Q(s, a, g_c)` (detached) in place of
            the reward and the bootstrap on the row's own, unshuffled goal
            :math:`g` (the public code's ``g_next``); the critic, conservative
            and actor terms then see :math:`g_c`. The shuffle is drawn from
            ``generator`` before the random actions, or read from
            ``tensor_keys.chain_index`` when given.
        target_bounds (tuple, None or "auto"): clamp of every target.
            ``"auto"`` (default): :math:`[-1/(1-\gamma), 0]`, the range of
            returns of {-1, 0} rewards, from the estimator's gamma; ``None``:
            no clamp.
        delay_actor (bool): use a target actor for :math:`\bar\pi`. Defaults to ``True``.
        delay_qvalue (bool): use a target critic for :math:`\bar Q`. Defaults to ``True``.
        action_low, action_high (float or Tensor): bounds of the random actions.
            Default to -1 and 1.
        loss_function (str): ``"l2"`` (default), ``"l1"`` or ``"smooth_l1"``
            for the TD term.
        generator (torch.Generator, optional): for the random actions.
        reduction (str, optional): ``"mean"`` (default), ``"sum"`` or ``"none"``
            (per-transition ``[*B]`` losses) over the batch; the TorchRL loss mask
            (``("collector", "mask")``) drops masked transitions from every loss.

    The random actions can also be given in the input under
    ``tensor_keys.random_action`` (shape ``[*B, N, action_dim]``); they are
    then used as they are (for tests and reproducibility).

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.objectives import SoftUpdate
        >>> from torchrl_gofar.objectives import ActionableModelLoss
        >>> obs_dim, goal_dim, act_dim, batch = 4, 2, 2, 8
        >>> class Cat(nn.Module):
        ...     def __init__(self, n_in, n_out, tanh=False):
        ...         super().__init__()
        ...         self.lin, self.tanh = nn.Linear(n_in, n_out), tanh
        ...     def forward(self, *x):
        ...         out = self.lin(torch.cat(x, -1))
        ...         return out.tanh() if self.tanh else out
        >>> actor = TensorDictModule(Cat(obs_dim + goal_dim, act_dim, tanh=True),
        ...     ["observation", "desired_goal"], ["action"])
        >>> qvalue = TensorDictModule(Cat(obs_dim + goal_dim + act_dim, 1),
        ...     ["observation", "desired_goal", "action"], ["state_action_value"])
        >>> loss = ActionableModelLoss(actor, qvalue)
        >>> _ = loss.make_value_estimator(gamma=0.98)
        >>> updater = SoftUpdate(loss, tau=0.05)
        >>> data = TensorDict({
        ...     "observation": torch.randn(batch, obs_dim),
        ...     "desired_goal": torch.randn(batch, goal_dim),
        ...     "action": torch.rand(batch, act_dim) * 2 - 1,
        ...     "goal_source": torch.randint(0, 5, (batch,)),
        ...     "next": {
        ...         "observation": torch.randn(batch, obs_dim),
        ...         "desired_goal": torch.randn(batch, goal_dim),
        ...         "reward": -torch.ones(batch, 1),
        ...         "done": torch.zeros(batch, 1, dtype=torch.bool),
        ...         "terminated": torch.zeros(batch, 1, dtype=torch.bool),
        ...     },
        ... }, [batch])
        >>> out = loss(data)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_actor', 'loss_conservative', 'loss_qvalue']
        >>> sum(out[k] for k in out.keys() if k.startswith("loss_")).backward()
        >>> updater.step()
    """

    @dataclass
    class _AcceptedKeys(TransitionKeys):
        """Maintains default values for all configurable tensordict keys.

        This class defines which tensordict keys can be set using
        ``.set_keys(key_name=key_value)`` and their default values: ``action``,
        ``reward``, ``done``, ``terminated`` (see ``TransitionKeys``) and

        Attributes:
            state_action_value (NestedKey): where the critic writes
                ``Q(s, a, g)``. Defaults to ``"state_action_value"``.
            goal_source (NestedKey): int64 ``[*B]`` index into
                :data:`~torchrl_gofar.goal_sources.STRATEGIES`, written by the
                relabel transform; read when ``goal_chaining``.
                Defaults to ``"goal_source"``.
            random_action (NestedKey): optional ``[*B, N, action_dim]`` random
                actions for the conservative term (sampled when absent).
                Defaults to ``"random_action"``.
            desired_goal (NestedKey): the goal the networks read, shuffled by
                ``chain_target="public"``. Defaults to ``"desired_goal"``.
            chain_index (NestedKey): optional int64 ``[B]``: the row whose goal
                each row trains on with ``chain_target="public"`` (itself in the
                first half, a permutation of the second half there; drawn when
                absent). Defaults to ``"chain_index"``.
            priority (NestedKey): where the TD error is written for
                prioritized replay. Defaults to ``"td_error"``.
        """

        state_action_value: NestedKey = "state_action_value"
        goal_source: NestedKey = "goal_source"
        random_action: NestedKey = "random_action"
        desired_goal: NestedKey = "desired_goal"
        chain_index: NestedKey = "chain_index"
        priority: NestedKey = "td_error"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    out_keys = [
        "loss_qvalue",
        "loss_conservative",
        "loss_actor",
        "pred_value",
        "target_value",
        "conservative_q",
        "random_q_mean",
        "chain_fraction",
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
        num_random_actions: int = 10,
        conservative_coeff: float = 1.0,
        subtract_data_q: bool = False,
        goal_chaining: bool = True,
        chain_target: str = "public",
        target_bounds: tuple[float | None, float | None] | str | None = "auto",
        delay_actor: bool = True,
        delay_qvalue: bool = True,
        action_low: float | Tensor = -1.0,
        action_high: float | Tensor = 1.0,
        loss_function: str = "l2",
        generator: torch.Generator | None = None,
        reduction: str | None = None,
    ) -> None:
        self._in_keys = None
        super().__init__()
        self.reduction = _check_reduction(reduction)
        if int(num_random_actions) < 1:
            raise ValueError(f"num_random_actions must be >= 1, got {num_random_actions}.")
        if chain_target not in _CHAIN_TARGETS:
            raise ValueError(f"chain_target must be one of {_CHAIN_TARGETS}, got {chain_target!r}.")
        if isinstance(target_bounds, str) and target_bounds != "auto":
            raise ValueError(
                f"target_bounds must be 'auto', None or (low, high), got {target_bounds!r}."
            )
        if isinstance(target_bounds, (tuple, list)):
            low, high = target_bounds
            if low is not None and high is not None and low > high:
                raise ValueError(f"target_bounds low {low} > high {high}.")
            target_bounds = (low, high)
        self.num_random_actions = int(num_random_actions)
        self.conservative_coeff = float(conservative_coeff)
        self.subtract_data_q = bool(subtract_data_q)
        self.goal_chaining = bool(goal_chaining)
        self.chain_target = chain_target
        self.target_bounds = target_bounds
        self.delay_actor = bool(delay_actor)
        self.delay_qvalue = bool(delay_qvalue)
        self.loss_function = loss_function
        self.generator = generator
        self.register_buffer("action_low", torch.as_tensor(action_low, dtype=torch.float32))
        self.register_buffer("action_high", torch.as_tensor(action_high, dtype=torch.float32))
        # a build on the meta device has no values to compare
        on_meta = self.action_low.is_meta or self.action_high.is_meta
        if not on_meta and bool((self.action_low > self.action_high).any()):
            raise ValueError("action_low must not exceed action_high.")

        self.convert_to_functional(
            actor_network, "actor_network", create_target_params=self.delay_actor
        )
        self.convert_to_functional(
            qvalue_network, "qvalue_network", create_target_params=self.delay_qvalue
        )
        # built now, not on first use: a compiled step then sees the same keys on every call
        self._set_in_keys()

    # -- keys ---------------------------------------------------------------------
    def _estimator_value_key(self) -> NestedKey:
        return self.tensor_keys.state_action_value

    def _set_in_keys(self) -> None:
        obs_keys = [*self.actor_network.in_keys, *self._critic_state_keys()]
        keys = [
            self.tensor_keys.action,
            ("next", self.tensor_keys.reward),
            ("next", self.tensor_keys.done),
            ("next", self.tensor_keys.terminated),
            *obs_keys,
            *[join_key("next", key) for key in obs_keys],
        ]
        if self.goal_chaining and self.chain_target != "public":
            keys.append(self.tensor_keys.goal_source)
        self._in_keys = list(dict.fromkeys(flat_key(k) for k in keys))

    def _check_keys(self, tensordict: TensorDictBase) -> None:
        missing = self._missing_keys(
            tensordict, (("next", *as_tuple(self.tensor_keys.terminated)),)
        )
        if missing:
            hint = ""
            if any(as_tuple(k) == as_tuple(self.tensor_keys.goal_source) for k in missing):
                hint = (
                    " goal_source is written by HindsightRelabel; pass goal_chaining=False "
                    "to train without goal chaining."
                )
            raise KeyError(
                f"ActionableModelLoss: the input tensordict lacks {missing}. Rename them with "
                "loss.set_keys(...) (accepted: "
                f"{list(self._AcceptedKeys.__dataclass_fields__)}) or check the "
                "networks' in_keys." + hint
            )

    # -- pieces -----------------------------------------------------------------------
    def chain_mask(self, tensordict: TensorDictBase) -> Tensor | None:
        """``[*B, 1]`` bool: rows given the chained target (``None`` without goal chaining)."""
        if not self.goal_chaining:
            return None
        if self.chain_target == "public":  # the second half of the (flat) batch
            rows = torch.arange(tensordict.numel(), device=tensordict.device)
            return (rows >= tensordict.numel() // 2).reshape(*tensordict.batch_size, 1)
        source = tensordict.get(self.tensor_keys.goal_source)
        return (source == RANDOM_GOAL_SOURCE).reshape(*tensordict.batch_size, 1)

    def chain_index(self, tensordict: TensorDictBase) -> Tensor:
        """``[B]``: the row whose goal each row gets (given, or drawn: the first half keeps
        its own, the second half a random permutation of that half's)."""
        given = tensordict.get(self.tensor_keys.chain_index, None)
        if given is not None:
            return given
        device = self.generator.device if self.generator is not None else tensordict.device
        return public_chain_index(tensordict.numel(), self.generator, device).to(tensordict.device)

    @torch.no_grad()
    def public_chain(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The batch as the public code's goal chaining trains on it (``chain_target="public"``).

        A shallow copy: the second half's goals shuffled among those rows, and
        their reward replaced by the online critic's ``Q(s, a, g_c)``; the next
        state's goal stays the row's own.
        """
        if tensordict.batch_dims != 1:
            raise ValueError(
                "chain_target='public' chains the second half of a flat batch; got batch size "
                f"{tuple(tensordict.batch_size)}."
            )
        index = self.chain_index(tensordict).to(tensordict.device)
        goal = tensordict.get(self.tensor_keys.desired_goal)
        out = tensordict.clone(False)
        out.set(self.tensor_keys.desired_goal, goal[index])
        q = self._q(out, out.get(self.tensor_keys.action), self.qvalue_network_params)
        next_td = out.get("next").clone(False)
        reward = next_td.get(self.tensor_keys.reward)
        rows = self.chain_mask(tensordict).reshape(reward.shape[0], *[1] * (reward.ndim - 1))
        next_td.set(self.tensor_keys.reward, torch.where(rows, q.to(reward.dtype), reward))
        out.set("next", next_td)
        return out

    @torch.no_grad()
    def target_value(self, tensordict: TensorDictBase) -> Tensor:
        """``[*B, 1]`` clamped targets (TD target, chained target on chained rows)."""
        next_td = tensordict.get("next")
        actor_params, q_params = self._bootstrap_params()
        next_action = self._act(next_td, actor_params)
        next_q = self._q(next_td, next_action, q_params)
        td_target = self.value_estimator.value_estimate(tensordict, next_value=next_q)
        chain = self.chain_mask(tensordict)
        if chain is not None and self.chain_target == "next_q":
            td_target = torch.where(chain, next_q.to(td_target.dtype), td_target)
        return self._clamp(td_target)

    def random_actions(self, tensordict: TensorDictBase, action: Tensor) -> Tensor:
        """``[*B, N, action_dim]`` actions for the conservative term."""
        given = tensordict.get(self.tensor_keys.random_action, None)
        if given is not None:
            return given.to(action.dtype)
        shape = (*tensordict.batch_size, self.num_random_actions, action.shape[-1])
        u = torch.rand(shape, device=action.device, dtype=action.dtype, generator=self.generator)
        low = self.action_low.to(device=action.device, dtype=action.dtype)
        high = self.action_high.to(device=action.device, dtype=action.dtype)
        return low + (high - low) * u

    def conservative_term(
        self, tensordict: TensorDictBase, data_q: Tensor | None = None
    ) -> tuple[Tensor, dict]:
        """Eq. 59 estimate ``E_s[sum_i softmax(Q_i).detach() Q_i]`` (minus ``Q(s, a)`` if asked)."""
        action = tensordict.get(self.tensor_keys.action)
        rand = self.random_actions(tensordict, action)
        num = rand.shape[-2]
        state = tensordict.select(*self._critic_state_keys())
        state = state.unsqueeze(-1).expand(*tensordict.batch_size, num)
        q_rand = self._q(state, rand, self.qvalue_network_params).squeeze(-1)  # [*B, N]
        weight = torch.softmax(q_rand.detach(), dim=-1)
        per_state = (weight * q_rand).sum(-1)
        if self.subtract_data_q:
            if data_q is None:
                data_q = self._q(tensordict, action, self.qvalue_network_params)
            per_state = per_state - data_q.reshape(per_state.shape)
        return self._reduce_loss(per_state, tensordict), {"random_q_mean": q_rand.detach().mean()}

    def qvalue_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, Tensor, dict]:
        """``(loss_qvalue, loss_conservative, metadata)``; the TD error goes to ``priority``."""
        action = tensordict.get(self.tensor_keys.action)
        pred = self._q(tensordict, action, self.qvalue_network_params)
        target = self.target_value(tensordict)
        per_sample = distance_loss(pred, target, loss_function=self.loss_function)
        loss = self._reduce_loss(per_sample.reshape(tensordict.batch_size), tensordict)
        conservative, meta = self.conservative_term(tensordict, pred)
        chain = self.chain_mask(tensordict)
        td_error = (pred - target).detach().abs()
        metadata = {
            "td_error": td_error,
            "pred_value": pred.detach().mean(),
            "target_value": target.mean(),
            "conservative_q": conservative.detach(),
            "chain_fraction": (
                torch.zeros((), device=pred.device)
                if chain is None
                else chain.to(pred.dtype).mean()
            ),
            **meta,
        }
        return loss, self.conservative_coeff * conservative, metadata

    def actor_loss(self, tensordict: TensorDictBase) -> Tensor:
        """DDPG's ``-E[Q(s, pi(s, g), g)]``, the critic's parameters detached."""
        action = self._act(tensordict, self.actor_network_params)
        q = self._q(tensordict, action, self.qvalue_network_params.detach())
        return self._reduce_loss(-q.reshape(tensordict.batch_size), tensordict)

    # -- forward ----------------------------------------------------------------------
    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Compute ``loss_qvalue``, ``loss_conservative``, ``loss_actor`` and diagnostics."""
        self._check_keys(tensordict)
        batch = tensordict
        if self.goal_chaining and self.chain_target == "public":
            batch = self.public_chain(tensordict)
        loss_q, loss_cons, metadata = self.qvalue_loss(batch)
        loss_actor = self.actor_loss(batch)
        td_error = metadata.pop("td_error")
        tensordict.set(
            self.tensor_keys.priority, td_error.reshape(tensordict.batch_size), inplace=True
        )
        out = TensorDict(
            {
                "loss_qvalue": loss_q,
                "loss_conservative": loss_cons,
                "loss_actor": loss_actor,
                **metadata,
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
