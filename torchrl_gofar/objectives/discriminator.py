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

This module holds the whole discriminator: its math on plain tensors (the
classification loss, the gradient penalty, and the input gradient of an MLP
written out by the chain rule, :func:`mlp_logits_and_input_gradient`, which
makes the penalty first-order: no double backward, so the whole discriminator
step compiles and batches under ``torch.vmap``), the default network and the
calling convention of any discriminator (:func:`make_goal_discriminator`), the
reward module (:class:`GoalDiscriminatorReward`) and the loss
(:class:`GoalDiscriminatorLoss`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, TensorDictModuleBase, dispatch
from tensordict.utils import NestedKey, unravel_key
from torch import Tensor, nn
from torchrl.modules import MLP
from torchrl.objectives.common import LossModule

__all__ = [
    "GoalDiscriminatorLoss",
    "GoalDiscriminatorReward",
    "discriminator_bce",
    "gradient_penalty",
    "make_goal_discriminator",
    "mlp_layers",
    "mlp_logits_and_input_gradient",
]


# --------------------------------------------------------------------------- math on plain tensors

_ACTIVATIONS = (nn.Tanh, nn.ReLU)


def discriminator_bce(logits_positive: Tensor, logits_negative: Tensor) -> Tensor:
    """Per-pair ``-log c(g, g) - log(1 - c(ag, g))`` from the logits (numerically stable).

    Examples:
        >>> import torch
        >>> from torchrl_gofar.objectives.discriminator import discriminator_bce
        >>> discriminator_bce(torch.zeros(2), torch.zeros(2))  # 2 log 2 per pair
        tensor([1.3863, 1.3863])
    """
    return F.binary_cross_entropy_with_logits(
        logits_positive, torch.ones_like(logits_positive), reduction="none"
    ) + F.binary_cross_entropy_with_logits(
        logits_negative, torch.zeros_like(logits_negative), reduction="none"
    )


def _inside_functorch() -> bool:
    """Whether this runs inside a torch.func transform (e.g. StackedLoss's vmap)."""
    return torch._C._functorch.peek_interpreter_stack() is not None


def gradient_penalty(input_grad: Tensor, target: float = 1.0) -> Tensor:
    """Per-pair ``(||grad|| - target)^2`` (``||grad||^2`` for target 0) of ``[..., d]`` gradients.

    Examples:
        >>> import torch
        >>> from torchrl_gofar.objectives.discriminator import gradient_penalty
        >>> grad = torch.tensor([[3.0, 4.0]])
        >>> gradient_penalty(grad), gradient_penalty(grad, target=0.0)
        (tensor([16.]), tensor([25.]))
    """
    if target == 0.0:
        return input_grad.pow(2).sum(-1)
    return (torch.linalg.vector_norm(input_grad, dim=-1) - target).pow(2)


def mlp_layers(module: nn.Module) -> list[nn.Module] | None:
    """``module``'s leaf layers if it is an MLP ``Linear -> act -> ... -> Linear(out=1)``.

    ``act`` is one of ``Tanh`` / ``ReLU``, the same throughout (TorchRL's
    :class:`~torchrl.modules.MLP` and :func:`make_goal_discriminator` build
    these); ``None`` for anything else, whose input gradient then comes from
    autograd.
    """
    leaves = [m for m in module.modules() if not list(m.children())]
    if not leaves or not isinstance(leaves[-1], nn.Linear) or leaves[-1].out_features != 1:
        return None
    acts = {type(m) for m in leaves[1::2]}
    if len(acts) > 1 or not acts <= set(_ACTIVATIONS):
        return None
    if not all(isinstance(m, nn.Linear) for m in leaves[0::2]) or len(leaves) % 2 == 0:
        return None
    return leaves


def mlp_logits_and_input_gradient(
    layers: Sequence[nn.Module], x: Tensor, grad_rows: slice
) -> tuple[Tensor, Tensor]:
    """``(mlp(x), d mlp(x)[rows] / d x[rows])`` for a scalar-output MLP given as its layers.

    The input gradient is the chain rule as ordinary ops (``W_L`` back through
    each layer's activation derivative), so it is differentiable in the
    weights by first-order autograd. Rows are dim 0 of ``x`` (``[B, in]``).
    The layers' current ``weight`` / ``bias`` are read, so inside a TorchRL
    ``params.to_module(...)`` block they are the loss's functional parameters.

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from torchrl_gofar.objectives.discriminator import (
        ...     mlp_layers, mlp_logits_and_input_gradient)
        >>> mlp = nn.Sequential(nn.Linear(4, 8), nn.Tanh(), nn.Linear(8, 1))
        >>> x = torch.randn(6, 4)
        >>> out, grad = mlp_logits_and_input_gradient(mlp_layers(mlp), x, slice(2, 6))
        >>> xi = x[2:].requires_grad_()
        >>> torch.allclose(grad, torch.autograd.grad(mlp(xi).sum(), xi)[0], atol=1e-6)
        True
    """
    derivatives = []
    h = x
    for linear, act in zip(layers[0:-1:2], layers[1::2], strict=True):
        z = F.linear(h, linear.weight, linear.bias)
        if isinstance(act, nn.Tanh):
            h = torch.tanh(z)
            rows = h[grad_rows]
            derivatives.append(1 - rows * rows)
        else:
            h = torch.relu(z)
            derivatives.append((z[grad_rows] > 0).to(h.dtype))
    last = layers[-1]
    out = F.linear(h, last.weight, last.bias)
    n = len(range(*grad_rows.indices(x.shape[0])))
    grad = last.weight.to(out.dtype).expand(n, last.weight.shape[-1])
    for linear, deriv in zip(reversed(layers[0:-1:2]), reversed(derivatives), strict=True):
        grad = (grad * deriv) @ linear.weight.to(grad.dtype)
    return out, grad


# --------------------------------------------------------------------------- the network


def _discriminator_input_keys(
    discriminator: TensorDictModuleBase,
    achieved_goal_key: NestedKey,
    desired_goal_key: NestedKey,
) -> tuple[NestedKey, NestedKey]:
    """The discriminator's (achieved-goal slot, goal slot) input keys.

    If the discriminator reads exactly the two data keys, they are matched by
    name; otherwise its ``in_keys`` are taken in order (achieved goal, goal).
    """
    in_keys = [unravel_key(key) for key in discriminator.in_keys]
    if len(in_keys) != 2:
        raise ValueError(
            "The goal discriminator must read exactly two entries, ordered "
            f"(achieved goal, goal); got in_keys={list(discriminator.in_keys)}."
        )
    achieved_goal_key = unravel_key(achieved_goal_key)
    desired_goal_key = unravel_key(desired_goal_key)
    if achieved_goal_key != desired_goal_key and set(in_keys) == {
        achieved_goal_key,
        desired_goal_key,
    }:
        return achieved_goal_key, desired_goal_key
    return in_keys[0], in_keys[1]


def _flat_goal_pairs(
    achieved_goal: Tensor, goal: Tensor, normalizer: nn.Module | None
) -> tuple[Tensor, Tensor, torch.Size]:
    """``[*batch, goal_dim]`` pairs as ``[n, goal_dim]`` (normalised if given), and ``batch``.

    The loss and the reward module read their two inputs the same way.
    """
    if achieved_goal.shape != goal.shape:
        raise ValueError(
            "The achieved goal and the goal must have the same shape "
            f"[*batch, goal_dim]; got {tuple(achieved_goal.shape)} and {tuple(goal.shape)}."
        )
    batch_shape, goal_dim = achieved_goal.shape[:-1], achieved_goal.shape[-1]
    achieved_goal = achieved_goal.reshape(-1, goal_dim)
    goal = goal.reshape(-1, goal_dim)
    if normalizer is not None:
        achieved_goal, goal = normalizer(achieved_goal), normalizer(goal)
    return achieved_goal, goal, batch_shape


def _missing_key_error(owner: str, key: NestedKey, name: str, hint: str, td: TensorDictBase):
    present = sorted((str(k) for k in td.keys(True, True)), key=str)
    return KeyError(
        f"{owner}: the input tensordict has no entry {key!r} (the {name!r} key). "
        f"Entries present: {present}. {hint}"
    )


def _discriminator_logits(
    discriminator: TensorDictModuleBase,
    inputs: TensorDictBase,
    logits_key: NestedKey,
    numel: int,
    hint: str,
) -> Tensor:
    """Runs the discriminator and returns its logits as a flat [numel] tensor."""
    out = discriminator(inputs)
    logits = out.get(logits_key, None)
    if logits is None:
        raise KeyError(
            f"The goal discriminator did not write {logits_key!r}; its out_keys are "
            f"{list(discriminator.out_keys)}. {hint}"
        )
    if logits.numel() != numel:
        raise ValueError(
            "The goal discriminator must output one logit per (achieved goal, goal) "
            f"pair: expected {numel} values, got a tensor of shape {tuple(logits.shape)}."
        )
    return logits.reshape(numel)


def make_goal_discriminator(
    goal_dim: int,
    hidden: Sequence[int] = (256, 256, 256),
    activation: type[nn.Module] = nn.Tanh,
    *,
    achieved_goal_key: NestedKey = "achieved_goal",
    desired_goal_key: NestedKey = "desired_goal",
    logits_key: NestedKey = "logits",
    device: torch.device | str | None = None,
) -> TensorDictModule:
    """Builds the default GoFAR goal discriminator.

    An MLP over the concatenated pair ``[achieved_goal, goal]`` (``2 *
    goal_dim`` inputs) with one scalar output, the logit. The defaults, three
    hidden layers of 256 units with Tanh, follow the public GoFAR code (the
    paper's Table 3 lists 2 layers with ReLU; see ``docs/discriminator.md``).

    Args:
        goal_dim (int): dimension of the goal space.
        hidden (sequence of int, optional): hidden layer widths; an empty
            sequence gives a linear discriminator. Defaults to
            ``(256, 256, 256)``.
        activation (nn.Module class, optional): hidden activation. Defaults
            to :class:`torch.nn.Tanh`.

    Keyword Args:
        achieved_goal_key (NestedKey, optional): first input entry.
            Defaults to ``"achieved_goal"``.
        desired_goal_key (NestedKey, optional): second input entry.
            Defaults to ``"desired_goal"``.
        logits_key (NestedKey, optional): output entry. Defaults to
            ``"logits"``.
        device (torch.device, optional): device of the parameters.

    Returns:
        a :class:`~tensordict.nn.TensorDictModule` with
        ``in_keys=[achieved_goal_key, desired_goal_key]`` and
        ``out_keys=[logits_key]`` writing ``[*batch, 1]`` logits.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_gofar.objectives.discriminator import make_goal_discriminator
        >>> discriminator = make_goal_discriminator(goal_dim=3)
        >>> td = TensorDict(
        ...     {"achieved_goal": torch.randn(5, 3), "desired_goal": torch.randn(5, 3)}, [5])
        >>> discriminator(td)["logits"].shape
        torch.Size([5, 1])
    """
    if goal_dim <= 0:
        raise ValueError(f"goal_dim must be positive, got {goal_dim}.")
    net = MLP(
        in_features=2 * goal_dim,
        out_features=1,
        num_cells=list(hidden),
        activation_class=activation,
        device=device,
    )
    return TensorDictModule(
        net,
        in_keys=[achieved_goal_key, desired_goal_key],
        out_keys=[logits_key],
    )


# --------------------------------------------------------------------------- the reward


class GoalDiscriminatorReward(TensorDictModuleBase):
    r"""Writes the GoFAR discriminator reward :math:`R(s; g)` into a tensordict.

    The reward is the discriminator's logit for the pair (achieved goal,
    goal), :math:`R(s; g) = \log p(s; g) / d^O(s; g)`, computed under
    :func:`torch.no_grad`. It is written with a trailing singleton dimension
    (``[*batch, 1]``), TorchRL's reward convention.

    It can be used

    * directly: ``reward_module(tensordict)`` (modifies and returns it);
    * inside a :class:`~tensordict.nn.TensorDictSequential`;
    * as a replay-buffer transform: ``rb.append_transform(reward_module)``,
      which relabels every sampled batch with the current discriminator.

    The discriminator is shared, not copied: once the
    :class:`GoalDiscriminatorLoss` built on the same module updates its
    parameters, the reward follows. Calling ``.train()`` / ``.eval()`` on this
    module (``rb.append_transform`` calls ``.eval()``) does **not** change the
    mode of the shared discriminator; set it on the discriminator itself.

    Args:
        discriminator (TensorDictModule): the goal discriminator (see
            :func:`make_goal_discriminator` and :class:`GoalDiscriminatorLoss`
            for the key conventions).

    Keyword Args:
        achieved_goal_key (NestedKey, optional): entry holding the achieved
            goal. Defaults to ``"achieved_goal"``, the current state's, which
            is ``R(s_t; g)`` of Algorithm 2 and what the public code uses. Pass
            ``("next", "achieved_goal")`` to score the next state instead.
        desired_goal_key (NestedKey, optional): entry holding the goal.
            Defaults to ``"desired_goal"``.
        reward_key (NestedKey, optional): where the reward is written.
            Defaults to ``("next", "reward")`` (an existing entry is
            overwritten).
        logits_key (NestedKey, optional): the discriminator's output entry.
            Defaults to its only out_key, or ``"logits"`` if it has several.
        clip (float or (float | None, float | None), optional): bounds applied
            to the reward; a float ``c`` means ``(-c, c)``. Defaults to
            ``None`` (no clipping).
        input_normalizer (nn.Module, optional): applied to both inputs before
            the discriminator; must be the one given to
            :class:`GoalDiscriminatorLoss`. Defaults to ``None``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, ReplayBuffer
        >>> from torchrl_gofar.objectives.discriminator import (
        ...     GoalDiscriminatorReward, make_goal_discriminator)
        >>> discriminator = make_goal_discriminator(goal_dim=3)
        >>> reward = GoalDiscriminatorReward(discriminator)
        >>> data = TensorDict(
        ...     {"achieved_goal": torch.randn(10, 3), "desired_goal": torch.randn(10, 3)},
        ...     batch_size=[10],
        ... )
        >>> reward(data)["next", "reward"].shape
        torch.Size([10, 1])
        >>> rb = ReplayBuffer(storage=LazyTensorStorage(10), batch_size=4)
        >>> _ = rb.append_transform(reward)
        >>> _ = rb.extend(data.exclude("next"))
        >>> rb.sample()["next", "reward"].shape
        torch.Size([4, 1])
    """

    def __init__(
        self,
        discriminator: TensorDictModuleBase,
        *,
        achieved_goal_key: NestedKey = "achieved_goal",
        desired_goal_key: NestedKey = "desired_goal",
        reward_key: NestedKey = ("next", "reward"),
        logits_key: NestedKey | None = None,
        clip: float | tuple[float | None, float | None] | None = None,
        input_normalizer: nn.Module | None = None,
    ) -> None:
        super().__init__()
        self.input_normalizer = input_normalizer
        if len(discriminator.in_keys) != 2:
            raise ValueError(
                "The goal discriminator must read exactly two entries, ordered "
                f"(achieved goal, goal); got in_keys={list(discriminator.in_keys)}."
            )
        self.discriminator = discriminator
        self.achieved_goal_key = unravel_key(achieved_goal_key)
        self.desired_goal_key = unravel_key(desired_goal_key)
        self.reward_key = unravel_key(reward_key)
        if logits_key is None:
            out_keys = list(discriminator.out_keys)
            logits_key = out_keys[0] if len(out_keys) == 1 else "logits"
        self.logits_key = unravel_key(logits_key)
        if clip is None:
            self.clip = None
        elif isinstance(clip, (int, float)):
            if clip < 0:
                raise ValueError(f"A scalar clip must be non-negative, got {clip}.")
            self.clip = (-float(clip), float(clip))
        else:
            low, high = clip
            if low is not None and high is not None and low > high:
                raise ValueError(f"clip bounds must satisfy low <= high, got {clip}.")
            self.clip = (low, high)
        self.in_keys = [self.achieved_goal_key, self.desired_goal_key]
        self.out_keys = [self.reward_key]

    def train(self, mode: bool = True) -> GoalDiscriminatorReward:
        """Sets this module's flag only; the shared discriminator is left as is."""
        self.training = mode
        return self

    def _get_input(self, tensordict: TensorDictBase, key: NestedKey, name: str) -> Tensor:
        value = tensordict.get(key, None)
        if value is None:
            raise _missing_key_error(
                type(self).__name__,
                key,
                name,
                f"Pass {name}=<key> to the constructor to read another entry.",
                tensordict,
            )
        return value

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes ``R = logit(achieved goal, goal)`` at ``reward_key``."""
        achieved_goal, goal, leading = _flat_goal_pairs(
            self._get_input(tensordict, self.achieved_goal_key, "achieved_goal_key"),
            self._get_input(tensordict, self.desired_goal_key, "desired_goal_key"),
            self.input_normalizer,
        )
        ag_slot, goal_slot = _discriminator_input_keys(
            self.discriminator, self.achieved_goal_key, self.desired_goal_key
        )
        n = achieved_goal.shape[0]
        inputs = TensorDict({ag_slot: achieved_goal, goal_slot: goal}, batch_size=[n])
        logits = _discriminator_logits(
            self.discriminator,
            inputs,
            self.logits_key,
            n,
            "Pass logits_key=<key> to the constructor to read another entry.",
        )
        reward = logits.reshape(*leading, 1)
        if self.clip is not None:
            reward = reward.clamp(min=self.clip[0], max=self.clip[1])
        tensordict.set(self.reward_key, reward)
        return tensordict


# --------------------------------------------------------------------------- the loss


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
            (:func:`mlp_logits_and_input_gradient`),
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
