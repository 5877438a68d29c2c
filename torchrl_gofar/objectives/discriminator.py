"""GoFAR goal discriminator: loss, reward module and default network.

GoFAR (appendix C.1 and Algorithm 2 of Ma et al., 2022) shapes its reward with
a discriminator ``c(s; g)`` that separates two distributions over
(achieved goal, goal) pairs:

* ``p(s; g)``: the Dirac distribution at the goal, ``phi(s) == g``. Its
  samples are the pairs ``(g, g)`` built from the goals of the batch. They are
  the **positives** (label 1).
* ``d^O(s; g)``: the offline data. Its samples are the pairs
  ``(phi(s), g)`` read from the batch. They are the **negatives** (label 0).

At the optimum ``c*(s; g) = p / (p + d^O)``, so the reward

.. math::

    R(s; g) = \\log \\frac{p(s; g)}{d^O(s; g)}
            = \\log \\frac{c^*}{1 - c^*}
            = -\\log\\left(\\frac{1}{c^*} - 1\\right)

is the discriminator's **logit**. Appendix C.1 writes
``c* = d^O / (p + d^O)``, which would flip the sign of ``R``; Algorithm 2's
objective (``log(1 - c)`` on data, ``log c`` on samples of ``p``) and the
public implementation both use the convention above, and so does this module
(see ``docs/discriminator.md``).

This module holds the loss and re-exports the rest: the plain-tensor math
(:mod:`~torchrl_gofar.objectives.discriminator_math`), the default network
(:mod:`~torchrl_gofar.objectives.discriminator_network`) and the reward module
(:mod:`~torchrl_gofar.objectives.discriminator_reward`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey, unravel_key
from torch import Tensor, nn
from torchrl.modules import MLP
from torchrl.objectives.common import LossModule

from torchrl_gofar.objectives.discriminator_math import (
    _inside_functorch,
    discriminator_bce,
    gradient_penalty,
    mlp_layers,
    mlp_logits_and_input_gradient,
)
from torchrl_gofar.objectives.discriminator_network import (
    _discriminator_input_keys,
    _discriminator_logits,
    _flat_goal_pairs,
    _missing_key_error,
    make_goal_discriminator,
)
from torchrl_gofar.objectives.discriminator_reward import GoalDiscriminatorReward

__all__ = [
    "GoalDiscriminatorLoss",
    "GoalDiscriminatorReward",
    "discriminator_bce",
    "gradient_penalty",
    "make_goal_discriminator",
]


class GoalDiscriminatorLoss(LossModule):
    r"""Discriminator loss of GoFAR (appendix C.1, Algorithm 2 lines 3-9).

    Trains a binary classifier ``c(ag, g) = sigmoid(logit(ag, g))`` to separate
    pairs from ``p(s; g)``, the Dirac at the goal, from pairs from the offline
    data ``d^O``:

    * positives (label 1): ``(g, g)`` for every goal ``g`` of the batch;
    * negatives (label 0): ``(ag, g)``, the achieved goal and goal of the batch.

    The reward :math:`R(s; g) = \log p(s; g) / d^O(s; g)` is then the logit of
    the trained discriminator (see :class:`GoalDiscriminatorReward`). Note the
    sign: appendix C.1 of the paper writes ``c* = d^O / (p + d^O)``, which
    would make the reward ``log d^O / p``; here goal-reaching pairs are the
    positive class, as in Algorithm 2 and the public implementation.

    The classification loss is the sum of the two binary cross-entropies
    (mean over positives plus mean over negatives), computed from logits with
    :func:`~torch.nn.functional.binary_cross_entropy_with_logits`.

    A gradient penalty (Gulrajani et al., 2017) regularises the
    discriminator. Random interpolates
    ``x = eps * (g, g) + (1 - eps) * (ag, g)`` with ``eps ~ U[0, 1]`` drawn
    once per pair are fed to the discriminator, and

    .. math::

        \mathcal{L}_{GP} = \lambda \, \mathbb{E}_x
            \left[(\|\nabla_x \mathrm{logit}(x)\|_2 - t)^2\right],

    where the gradient is taken with respect to both inputs (achieved-goal
    and goal slots, concatenated), ``lambda = gradient_penalty_coeff`` and
    ``t = gradient_penalty_target``. ``t = 1`` is the WGAN-GP penalty used by
    GoFAR; ``t = 0`` gives a zero-centred penalty (computed as the squared
    gradient norm, smooth at zero gradient).

    Inputs are detached: gradients of the outputs reach only the
    discriminator's parameters. Any batch shape is accepted; the goal entries
    must have shape ``[*batch, goal_dim]``.

    Args:
        discriminator_network (TensorDictModule): maps an (achieved goal, goal)
            pair to a scalar logit. It must read exactly two entries: either
            the two keys named by ``tensor_keys.achieved_goal`` and
            ``tensor_keys.desired_goal`` (matched by name), or any two keys
            taken in order (achieved goal, goal). It must write one logit per
            pair (shape ``[N]`` or ``[N, 1]``) under ``tensor_keys.logits``.
            See :func:`make_goal_discriminator`.

    Keyword Args:
        gradient_penalty_coeff (float, optional): weight ``lambda`` of the
            gradient penalty. ``None`` or ``0`` disables its computation
            (``loss_gradient_penalty`` is then zero). Defaults to ``0.01``
            (paper Table 3 and public code). Registered as a buffer, so it
            can be scheduled with ``loss.gradient_penalty_coeff = value``.
        gradient_penalty_target (float, optional): target norm ``t`` of the
            logit's input-gradient. Defaults to ``1.0``.
        reduction (str, optional): ``"none"`` | ``"mean"`` | ``"sum"``,
            reduction of the per-pair losses. Diagnostics are always means.
            Defaults to ``"mean"``.
        input_normalizer (nn.Module, optional): applied to both the achieved
            goal and the goal before the discriminator, e.g. the goal
            :class:`~torchrl_gofar.networks.InputNormalizer`. The positives,
            negatives, interpolates and the gradient penalty then all live in
            normalised goal space, as in the public GoFAR code. This matters:
            the penalty pulls ``||grad logit||`` towards 1 *per input unit*, so
            on raw Fetch goals (metres, spread ~0.1) it caps the logit's range
            at well under one (measured: a ~0.75-logit span and a
            success-vs-failure AUC of 0.52 after 150 steps, against a ~6-logit
            span and AUC 0.999 on normalised inputs). Give the
            same normaliser to :class:`GoalDiscriminatorReward`. Defaults to
            ``None`` (the inputs are used as they are).
        device (torch.device, optional): device of the coefficient buffer.
        input_gradient (str, optional): how the penalty's input gradient is
            computed. ``"chain_rule"``: written out through the MLP's layers
            (:func:`~torchrl_gofar.objectives.discriminator_math.mlp_logits_and_input_gradient`),
            in the same network call as the positives and negatives; the loss
            is then first-order (no double backward), so a training step
            compiles whole and batches under ``torch.vmap``. Needs a TorchRL
            :class:`~torchrl.modules.MLP` of ``Linear`` / ``Tanh`` or ``ReLU``
            layers (what :func:`make_goal_discriminator` builds).
            ``"autograd"``: ``torch.autograd.grad(create_graph=True)`` (eager)
            or ``torch.func.grad`` (compiled / vmapped), for any network.
            ``"auto"`` (default): the chain rule where the network allows it.
            Both give the same numbers to float rounding (tested).

    Output entries (a tensordict with empty batch size):

    * ``loss_discriminator``: binary cross-entropy, with gradient.
    * ``loss_gradient_penalty``: the penalty, already multiplied by the
      coefficient, with gradient. Optimise the sum of the ``loss_*`` entries.
    * ``accuracy_positive`` / ``accuracy_negative``: fraction of positives
      with logit > 0 / negatives with logit < 0 (detached).
    * ``logits_positive`` / ``logits_negative``: mean logit of positives /
      negatives (detached).

    Validity masks (``loss_mask_key``, e.g. ``("collector", "mask")`` from a
    padded :class:`~torchrl.data.SliceSampler`) are honoured for every output.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_gofar.objectives.discriminator import (
        ...     GoalDiscriminatorLoss, make_goal_discriminator)
        >>> _ = torch.manual_seed(0)
        >>> discriminator = make_goal_discriminator(goal_dim=3)
        >>> loss = GoalDiscriminatorLoss(discriminator)
        >>> data = TensorDict(
        ...     {"achieved_goal": torch.randn(8, 3), "desired_goal": torch.randn(8, 3)},
        ...     batch_size=[8],
        ... )
        >>> out = loss(data)
        >>> sorted(out.keys())
        ['accuracy_negative', 'accuracy_positive', 'logits_negative', 'logits_positive', 'loss_discriminator', 'loss_gradient_penalty']
        >>> total = sum(v for k, v in out.items() if k.startswith("loss_"))
        >>> total.backward()

    The loss can also be called without tensordicts (see
    :func:`tensordict.nn.dispatch`); the outputs come in ``out_keys`` order:

        >>> loss_d, loss_gp, *_ = loss(
        ...     achieved_goal=torch.randn(8, 3), desired_goal=torch.randn(8, 3))
        >>> loss_d.shape
        torch.Size([])
    """

    @dataclass
    class _AcceptedKeys:
        """Maintains default values for all configurable tensordict keys.

        This class defines which tensordict keys can be set using
        '.set_keys(key_name=key_value)' and their default values.

        Attributes:
            achieved_goal (NestedKey): input entry holding the achieved goal
                ``phi(s)`` of the data. Defaults to ``"achieved_goal"``.
            desired_goal (NestedKey): input entry holding the goal ``g``.
                Defaults to ``"desired_goal"``.
            logits (NestedKey): entry the discriminator writes its logit to.
                Defaults to ``"logits"``.
        """

        achieved_goal: NestedKey = "achieved_goal"
        desired_goal: NestedKey = "desired_goal"
        logits: NestedKey = "logits"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    discriminator_network: TensorDictModule
    discriminator_network_params: TensorDictParams
    target_discriminator_network_params: TensorDictParams

    _schedulable_buffers = frozenset({"gradient_penalty_coeff"})

    _OUT_KEYS = (
        "loss_discriminator",
        "loss_gradient_penalty",
        "accuracy_positive",
        "accuracy_negative",
        "logits_positive",
        "logits_negative",
    )

    def __init__(
        self,
        discriminator_network: TensorDictModule,
        *,
        gradient_penalty_coeff: float | None = 0.01,
        gradient_penalty_target: float = 1.0,
        reduction: str | None = None,
        input_normalizer: nn.Module | None = None,
        device: torch.device | str | None = None,
        input_gradient: str = "auto",
    ) -> None:
        self._in_keys = None
        self._out_keys = None
        if reduction is None:
            reduction = "mean"
        if reduction not in ("none", "mean", "sum"):
            raise ValueError(f"reduction must be 'none', 'mean' or 'sum', got {reduction!r}.")
        super().__init__()
        if len(discriminator_network.in_keys) != 2:
            raise ValueError(
                "The goal discriminator must read exactly two entries, ordered "
                f"(achieved goal, goal); got in_keys={list(discriminator_network.in_keys)}."
            )
        self.convert_to_functional(
            discriminator_network,
            "discriminator_network",
            create_target_params=False,
        )
        if isinstance(gradient_penalty_coeff, Tensor):
            use_gp = True
        else:
            use_gp = gradient_penalty_coeff is not None and gradient_penalty_coeff != 0
        self._use_gradient_penalty = use_gp
        self.register_coeff_buffer(
            "gradient_penalty_coeff",
            0.0 if gradient_penalty_coeff is None else gradient_penalty_coeff,
            device=device,
        )
        self.gradient_penalty_target = float(gradient_penalty_target)
        self.reduction = reduction
        self.input_normalizer = input_normalizer
        if input_gradient not in ("auto", "chain_rule", "autograd"):
            raise ValueError(
                f"input_gradient must be 'auto', 'chain_rule' or 'autograd', got {input_gradient!r}."
            )
        inner = getattr(discriminator_network, "module", None)
        layers = mlp_layers(inner) if isinstance(inner, MLP) else None
        if input_gradient == "chain_rule" and layers is None:
            raise ValueError(
                "input_gradient='chain_rule' needs a TorchRL MLP of Linear and Tanh/ReLU layers "
                f"with one output (got {type(inner).__name__}); use 'autograd' for other networks."
            )
        self.input_gradient = (
            "autograd" if layers is None or input_gradient == "autograd" else ("chain_rule")
        )
        self._layers = layers
        self._set_in_keys()  # built now: a compiled step sees the same keys on every call

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        # No value estimator: only refresh the input keys.
        self._set_in_keys()

    def _set_in_keys(self):
        self._in_keys = [
            unravel_key(self.tensor_keys.achieved_goal),
            unravel_key(self.tensor_keys.desired_goal),
        ]

    @property
    def in_keys(self):
        if self._in_keys is None:
            self._set_in_keys()
        return self._in_keys

    @in_keys.setter
    def in_keys(self, values):
        self._in_keys = values

    @property
    def out_keys(self):
        if self._out_keys is None:
            self._out_keys = list(self._OUT_KEYS)
        return self._out_keys

    @out_keys.setter
    def out_keys(self, values):
        self._out_keys = values

    def _get_input(self, tensordict: TensorDictBase, name: str) -> Tensor:
        key = getattr(self.tensor_keys, name)
        value = tensordict.get(key, None)
        if value is None:
            raise _missing_key_error(
                type(self).__name__,
                key,
                name,
                f"Point the loss at the right entry with loss.set_keys({name}=<key>).",
                tensordict,
            )
        return value

    def _mean(self, value: Tensor, tensordict: TensorDictBase) -> Tensor:
        return self._reduce_loss(value, tensordict=tensordict, reduction="mean")

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Computes the discriminator loss, gradient penalty and diagnostics.

        Reads ``tensor_keys.achieved_goal`` and ``tensor_keys.desired_goal``
        (both ``[*batch, goal_dim]``) and returns the entries listed in
        :attr:`out_keys`.
        """
        achieved_goal, goal, batch_shape = _flat_goal_pairs(
            self._get_input(tensordict, "achieved_goal").detach(),
            self._get_input(tensordict, "desired_goal").detach(),
            self.input_normalizer,
        )
        n = achieved_goal.shape[0]
        ag_slot, goal_slot = _discriminator_input_keys(
            self.discriminator_network,
            self.tensor_keys.achieved_goal,
            self.tensor_keys.desired_goal,
        )
        logits_key = self.tensor_keys.logits
        hint = "Use loss.set_keys(logits=<key>) to read another entry."

        with self.discriminator_network_params.to_module(
            self.discriminator_network, preserve_module_state=False
        ):
            if self._use_gradient_penalty and self.input_gradient == "chain_rule":
                out_keys = [unravel_key(k) for k in self.discriminator_network.out_keys]
                if unravel_key(logits_key) not in out_keys:
                    raise KeyError(
                        f"The goal discriminator did not write {logits_key!r}; its out_keys "
                        f"are {list(self.discriminator_network.out_keys)}. {hint}"
                    )
                logits, penalty = self._logits_and_penalty(achieved_goal, goal, ag_slot)
            else:
                # Positives (g, g) then negatives (ag, g), in a single forward pass.
                inputs = TensorDict(
                    {
                        ag_slot: torch.cat([goal, achieved_goal], 0),
                        goal_slot: torch.cat([goal, goal], 0),
                    },
                    batch_size=[2 * n],
                )
                logits = _discriminator_logits(
                    self.discriminator_network, inputs, logits_key, 2 * n, hint
                )
                if self._use_gradient_penalty:
                    penalty = self._gradient_penalty(
                        achieved_goal, goal, ag_slot, goal_slot, logits_key, hint
                    )
        logits_pos, logits_neg = logits[:n], logits[n:]
        bce = discriminator_bce(logits_pos, logits_neg)
        loss_discriminator = self._reduce_loss(bce.reshape(batch_shape), tensordict=tensordict)
        if self._use_gradient_penalty:
            loss_gp = self.gradient_penalty_coeff * self._reduce_loss(
                penalty.reshape(batch_shape), tensordict=tensordict
            )
        else:
            loss_gp = torch.zeros_like(loss_discriminator)

        logits_pos = logits_pos.detach().reshape(batch_shape)
        logits_neg = logits_neg.detach().reshape(batch_shape)
        dtype = logits_pos.dtype
        td_out = TensorDict(
            {
                "loss_discriminator": loss_discriminator,
                "loss_gradient_penalty": loss_gp,
                "accuracy_positive": self._mean((logits_pos > 0).to(dtype), tensordict),
                "accuracy_negative": self._mean((logits_neg < 0).to(dtype), tensordict),
                "logits_positive": self._mean(logits_pos, tensordict),
                "logits_negative": self._mean(logits_neg, tensordict),
            },
            batch_size=[],
        )
        self._clear_weakrefs(tensordict, td_out, "discriminator_network_params")
        return td_out

    def _logits_and_penalty(
        self, achieved_goal: Tensor, goal: Tensor, ag_slot: NestedKey
    ) -> tuple[Tensor, Tensor]:
        """Positive, negative and interpolated pairs in one call; the penalty by the chain rule.

        Must be called with the functional parameters loaded in the module.
        """
        n = achieved_goal.shape[0]
        eps = torch.rand(n, 1, device=achieved_goal.device, dtype=achieved_goal.dtype)
        x_ag = eps * goal + (1 - eps) * achieved_goal
        first = torch.cat([goal, achieved_goal, x_ag], 0)
        second = torch.cat([goal, goal, goal], 0)
        # the MLP concatenates its inputs in in_keys order
        ag_first = unravel_key(self.discriminator_network.in_keys[0]) == unravel_key(ag_slot)
        x = torch.cat([first, second] if ag_first else [second, first], -1)
        out, grad = mlp_logits_and_input_gradient(self._layers, x, slice(2 * n, 3 * n))
        logits = out.reshape(3 * n)[: 2 * n]
        return logits, gradient_penalty(grad, self.gradient_penalty_target)

    def _gradient_penalty(
        self,
        achieved_goal: Tensor,
        goal: Tensor,
        ag_slot: NestedKey,
        goal_slot: NestedKey,
        logits_key: NestedKey,
        hint: str,
    ) -> Tensor:
        """Per-pair ``(||grad_x logit(x)|| - t)^2`` on random interpolates.

        Must be called with the functional parameters loaded in the module.
        """
        n = achieved_goal.shape[0]
        eps = torch.rand(n, 1, device=achieved_goal.device, dtype=achieved_goal.dtype)
        # eps * (g, g) + (1 - eps) * (ag, g): the goal slot stays g.
        x_ag = eps * goal + (1 - eps) * achieved_goal

        def summed_logits(x_ag: Tensor, x_goal: Tensor) -> Tensor:
            inputs = TensorDict({ag_slot: x_ag, goal_slot: x_goal}, batch_size=[n])
            return _discriminator_logits(
                self.discriminator_network, inputs, logits_key, n, hint
            ).sum()

        if torch.compiler.is_compiling() or _inside_functorch():
            # torch.func.grad: the input-gradient is an ordinary differentiable
            # function of the parameters, which torch.compile can trace
            # (aot_autograd does not support double backward through a graph)
            # and torch.vmap can batch (StackedLoss; autograd.grad cannot run there)
            grads = torch.func.grad(summed_logits, argnums=(0, 1))(x_ag, goal)
        else:
            # eager: autograd.grad(create_graph=True) is ~30% faster on CPU
            # (under no_grad the penalty is still computed, just not differentiable)
            create_graph = torch.is_grad_enabled()
            with torch.enable_grad():
                inputs = (x_ag.detach().requires_grad_(), goal.detach().requires_grad_())
                grads = torch.autograd.grad(
                    summed_logits(*inputs), inputs, create_graph=create_graph
                )
        return gradient_penalty(torch.cat(grads, -1), self.gradient_penalty_target)
