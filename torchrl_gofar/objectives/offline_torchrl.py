"""TorchRL's IQL and CQL losses on goal-conditioned (relabeled) data.

Thin builders around :class:`~torchrl.objectives.IQLLoss` and
:class:`~torchrl.objectives.CQLLoss`: nothing is re-implemented. A
goal-conditioned method is the same loss with networks that also read the goal
(``desired_goal``) and a replay buffer whose
:class:`~torchrl_gofar.data.HindsightRelabel` transform writes the goals
(``desired_goal`` and ``("next", "desired_goal")``) and recomputes
``("next", "reward")``. GCIQL (Park et al., OGBench 2024) is IQL with such
networks and goals. See ``docs/baselines/iql_cql.md``.
"""

from __future__ import annotations

from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule
from torchrl.objectives import CQLLoss, IQLLoss

from torchrl_gofar.objectives._common import require_batch_keys

__all__ = ["make_cql_loss", "make_iql_loss"]


def _check_probabilistic(actor, name: str) -> None:
    if not isinstance(actor, ProbabilisticTensorDictSequential):
        raise TypeError(
            f"{name} needs a probabilistic actor (e.g. torchrl.modules.ProbabilisticActor "
            f"with a TanhNormal distribution); got {type(actor).__name__}."
        )


def make_iql_loss(
    actor: ProbabilisticTensorDictSequential,
    qvalue: TensorDictModule,
    value: TensorDictModule,
    *,
    gamma: float = 0.98,
    expectile: float = 0.7,
    temperature: float = 3.0,
    loss_function: str = "l2",
    **kwargs,
) -> IQLLoss:
    r"""TorchRL's :class:`~torchrl.objectives.IQLLoss` for goal-conditioned data.

    * ``loss_value``: expectile regression of :math:`V(s, g)` onto
      :math:`\min_k \bar Q_k(s, a, g)` (``expectile`` :math:`\tau`);
    * ``loss_qvalue``: :math:`(Q_k(s, a, g) - r - \gamma (1 - \text{terminated}) V(s', g))^2`;
    * ``loss_actor``: advantage-weighted regression,
      :math:`-\exp(\beta (\bar Q - V)) \log \pi(a \mid s, g)` (clipped by TorchRL),
      :math:`\beta` = ``temperature``.

    Args:
        actor (ProbabilisticTensorDictSequential): e.g. a
            :class:`~torchrl.modules.ProbabilisticActor` reading
            ``["observation", "desired_goal"]``.
        qvalue (TensorDictModule): ``Q(s, a, g)`` writing ``"state_action_value"``.
        value (TensorDictModule): ``V(s, g)`` writing ``"state_value"``.

    Keyword Args:
        gamma (float): discount. Defaults to 0.98 (GoFAR's table 3).
        expectile (float): defaults to 0.7 and ``temperature`` to 3.0, the IQL
            paper's locomotion values (TorchRL's own defaults are 0.5 / 1.0).
        loss_function (str): defaults to ``"l2"`` (the IQL paper).
        **kwargs: passed to :class:`~torchrl.objectives.IQLLoss`
            (``num_qvalue_nets``, ``separate_losses``, ...).

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.modules import ProbabilisticActor, TanhNormal
        >>> from tensordict.nn import NormalParamExtractor
        >>> from torchrl_gofar.objectives import make_iql_loss
        >>> class Cat(nn.Module):
        ...     def __init__(self, n_in, n_out, params=False):
        ...         super().__init__()
        ...         self.lin = nn.Linear(n_in, n_out)
        ...         self.extract = NormalParamExtractor() if params else nn.Identity()
        ...     def forward(self, *x):
        ...         return self.extract(self.lin(torch.cat(x, -1)))
        >>> actor = ProbabilisticActor(
        ...     TensorDictModule(Cat(5, 4, params=True),
        ...                      ["observation", "desired_goal"], ["loc", "scale"]),
        ...     in_keys=["loc", "scale"], distribution_class=TanhNormal)
        >>> qvalue = TensorDictModule(
        ...     Cat(7, 1), ["observation", "desired_goal", "action"], ["state_action_value"])
        >>> value = TensorDictModule(Cat(5, 1), ["observation", "desired_goal"], ["state_value"])
        >>> loss = make_iql_loss(actor, qvalue, value)
        >>> type(loss).__name__, float(loss.expectile)
        ('IQLLoss', 0.7)
    """
    _check_probabilistic(actor, "make_iql_loss")
    loss = IQLLoss(
        actor,
        qvalue,
        value,
        expectile=expectile,
        temperature=temperature,
        loss_function=loss_function,
        **kwargs,
    )
    loss.make_value_estimator(gamma=gamma)
    return require_batch_keys(loss)


def make_cql_loss(
    actor: ProbabilisticTensorDictSequential,
    qvalue: TensorDictModule,
    *,
    gamma: float = 0.98,
    **kwargs,
) -> CQLLoss:
    r"""TorchRL's :class:`~torchrl.objectives.CQLLoss` for goal-conditioned data.

    SAC-style critic and actor (entropy coefficient ``alpha`` learned) plus the
    CQL(H) regulariser ``loss_cql``: :math:`\log\sum \exp Q` over random and
    policy actions minus :math:`Q(s, a_{data}, g)`, weighted by
    ``min_q_weight``. All TorchRL defaults are kept except the discount.

    Args:
        actor (ProbabilisticTensorDictSequential): a tanh-squashed
            probabilistic actor reading ``["observation", "desired_goal"]``.
        qvalue (TensorDictModule): ``Q(s, a, g)`` writing ``"state_action_value"``.

    Keyword Args:
        gamma (float): discount. Defaults to 0.98 (GoFAR's table 3).
        **kwargs: passed to :class:`~torchrl.objectives.CQLLoss`
            (``num_random``, ``min_q_weight``, ``with_lagrange``, ``action_spec``, ...).

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.modules import ProbabilisticActor, TanhNormal
        >>> from tensordict.nn import NormalParamExtractor
        >>> from torchrl_gofar.objectives import make_cql_loss
        >>> class Cat(nn.Module):
        ...     def __init__(self, n_in, n_out, params=False):
        ...         super().__init__()
        ...         self.lin = nn.Linear(n_in, n_out)
        ...         self.extract = NormalParamExtractor() if params else nn.Identity()
        ...     def forward(self, *x):
        ...         return self.extract(self.lin(torch.cat(x, -1)))
        >>> actor = ProbabilisticActor(
        ...     TensorDictModule(Cat(5, 4, params=True),
        ...                      ["observation", "desired_goal"], ["loc", "scale"]),
        ...     in_keys=["loc", "scale"], distribution_class=TanhNormal)
        >>> qvalue = TensorDictModule(
        ...     Cat(7, 1), ["observation", "desired_goal", "action"], ["state_action_value"])
        >>> loss = make_cql_loss(actor, qvalue, action_spec=None, target_entropy=-2.0)
        >>> type(loss).__name__
        'CQLLoss'
    """
    _check_probabilistic(actor, "make_cql_loss")
    loss = CQLLoss(actor, qvalue, **kwargs)
    loss.make_value_estimator(gamma=gamma)
    return require_batch_keys(loss)
