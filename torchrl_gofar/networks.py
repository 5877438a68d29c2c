"""Shared goal-conditioned networks: one factory for every method.

GoFAR, WGCSL, GCSL, ActionableModel, DDPG+HER and IQL/CQL all build their
actor / critic / value here, so a comparison differs only in the loss.

Defaults and their sources:

* 3 hidden layers of 256 units with ReLU for actor, critic and value: the
  public GoFAR / WGCSL code (``hidden=256``, ``n_hidden=3``). Table 3 of the
  paper lists "hidden layers 2"; we follow the code that produced the numbers
  (pass ``hidden=(256, 256)`` for the table's value).
* Deterministic actor ``max_action * tanh(MLP([obs, goal]))`` and critic
  ``MLP([obs, goal, action / max_action])``: the public code.
* Inputs normalised by mean / std and clipped to ``[-5, 5]``, with
  ``std = sqrt(max(eps^2, var))`` and ``eps = 0.01``: the public HER / GoFAR
  normaliser (``clip_range=5``, ``eps=0.01``). The public code updates the
  statistics from every sampled batch; offline, :func:`normalizers_from_dataset`
  computes them once from the whole dataset (:meth:`InputNormalizer.update`
  gives the running form).

The normalisers live *inside* the networks (as buffers), so the TorchRL
losses' functional copies and target copies carry the same statistics.
:class:`GoalNormalizer` is the running normalisation of the online DDPG+HER
trainer, a TensorDict module *outside* the networks.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, TanhNormal

__all__ = [
    "DEFAULT_HIDDEN",
    "GOAL_STATISTICS",
    "GoalConditionedActor",
    "GoalConditionedCritic",
    "GoalConditionedMLP",
    "GoalNormalizer",
    "InputNormalizer",
    "NormalizedInputs",
    "goal_mlp",
    "make_actor",
    "make_goal_actor_critic",
    "make_qvalue",
    "make_value",
    "normalizers_from_dataset",
    "xavier_init_",
]

#: public GoFAR / WGCSL code: 3 hidden layers of 256 units (ReLU)
DEFAULT_HIDDEN = (256, 256, 256)


# --------------------------------------------------------------------------- normalisers


class InputNormalizer(nn.Module):
    """Per-feature ``clamp((x - mean) / std, -clip, clip)``.

    Args:
        dim (int): the number of features.

    Keyword Args:
        mean (Tensor, optional): initial mean ``[dim]``. Defaults to zeros.
        std (Tensor, optional): initial std ``[dim]`` (floored at ``eps``).
            Defaults to ones.
        clip (float): the output bound. Defaults to 5.0 (public code).
        eps (float): the smallest std. Defaults to 0.01 (public code).

    ``mean`` and ``std`` are buffers (saved in ``state_dict()``), as are the
    float64 running sums that :meth:`update` accumulates.

    Examples:
        >>> import torch
        >>> from torchrl_gofar.networks import InputNormalizer
        >>> x = torch.tensor([[0.0, 10.0], [2.0, 10.0]])
        >>> norm = InputNormalizer.from_data(x)
        >>> norm.mean, norm.std  # the constant feature gets std = eps
        (tensor([ 1., 10.]), tensor([1.0000, 0.0100]))
        >>> norm(torch.tensor([[3.0, 10.5]]))
        tensor([[2., 5.]])
    """

    mean: Tensor
    std: Tensor

    def __init__(
        self,
        dim: int,
        *,
        mean: Tensor | None = None,
        std: Tensor | None = None,
        clip: float = 5.0,
        eps: float = 0.01,
    ) -> None:
        super().__init__()
        if not clip > 0 or not eps > 0:
            raise ValueError(f"clip and eps must be positive, got clip={clip}, eps={eps}.")
        self.dim = int(dim)
        self.clip = float(clip)
        self.eps = float(eps)
        mean = torch.zeros(dim) if mean is None else torch.as_tensor(mean, dtype=torch.float32)
        std = torch.ones(dim) if std is None else torch.as_tensor(std, dtype=torch.float32)
        if mean.shape != (dim,) or std.shape != (dim,):
            raise ValueError(
                f"mean and std must have shape [{dim}], got {mean.shape}, {std.shape}."
            )
        self.register_buffer("mean", mean.clone())
        self.register_buffer("std", std.clamp_min(self.eps).clone())
        # int64, not float64: a 0-dim float64 buffer read through TorchRL's functional
        # parameters makes every compiled call guard on its value (a host read per call)
        self.register_buffer("count", torch.zeros((), dtype=torch.int64))
        self.register_buffer("running_sum", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("running_sumsq", torch.zeros(dim, dtype=torch.float64))

    @classmethod
    def from_data(cls, x: Tensor, *, clip: float = 5.0, eps: float = 0.01) -> InputNormalizer:
        """A normaliser with the mean / (population) std of the samples ``x`` ``[..., dim]``."""
        norm = cls(x.shape[-1], clip=clip, eps=eps)
        norm.update(x)
        return norm

    @torch.no_grad()
    def update(self, x: Tensor, buffers: Mapping[str, Tensor] | None = None) -> None:
        """Add samples ``[..., dim]`` to the running statistics and refresh mean / std in place.

        In-place, so the copies a TorchRL loss holds (which share the
        buffers' storage) see the new statistics too. ``buffers``: another copy
        of this module's buffers to update instead (by name: ``mean``, ``std``,
        ``count``, ``running_sum``, ``running_sumsq``), e.g. a loss's own.
        """
        b = dict(self.named_buffers(recurse=False)) if buffers is None else buffers
        x = x.detach().reshape(-1, x.shape[-1]).to(b["running_sum"])
        if x.shape[-1] != self.dim:
            raise ValueError(f"expected {self.dim} features, got {x.shape[-1]}.")
        b["running_sum"].add_(x.sum(0))
        b["running_sumsq"].add_(x.pow(2).sum(0))
        b["count"].add_(x.shape[0])
        count = b["count"].clamp_min(1)
        mean = b["running_sum"] / count
        var = (b["running_sumsq"] / count - mean.pow(2)).clamp_min(self.eps**2)
        b["mean"].copy_(mean)
        b["std"].copy_(var.sqrt())

    def forward(self, x: Tensor) -> Tensor:
        return ((x - self.mean) / self.std).clamp(-self.clip, self.clip)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, clip={self.clip}, eps={self.eps}"


GOAL_STATISTICS = ("all", "desired")


def normalizers_from_dataset(
    dataset, *, clip: float = 5.0, eps: float = 0.01, goals: str = "all"
) -> tuple[InputNormalizer, InputNormalizer]:
    """``(obs_normalizer, goal_normalizer)`` from an :class:`~torchrl_gofar.data.EpisodicDataset`.

    Observations: ``dataset.data["observation"]``. Goals, by ``goals``:

    * ``"all"`` (default): the achieved goals (``"achieved_goal"`` and, when
      present, ``("next", "achieved_goal")``, where relabeled goals come from)
      together with the ``"desired_goal"`` column, so relabeled and commanded
      goals share one scale;
    * ``"desired"``: the ``"desired_goal"`` column only, which is what the
      public GoFAR code's goal normaliser converges to (running statistics of
      the sampled batches' goals; GoFAR does not relabel).

    Share the two normalisers between all networks of a method.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_gofar.networks import normalizers_from_dataset
        >>> data = TensorDict({"observation": torch.zeros(4, 2),
        ...                    "achieved_goal": torch.zeros(4, 1),
        ...                    "desired_goal": torch.tensor([[1.0], [3.0], [1.0], [3.0]])}, [4])
        >>> normalizers_from_dataset(data, goals="desired")[1].mean
        tensor([2.])
        >>> normalizers_from_dataset(data)[1].mean
        tensor([1.])
    """
    if goals not in GOAL_STATISTICS:
        raise ValueError(f"goals must be one of {GOAL_STATISTICS}, got {goals!r}.")
    data = dataset.data if hasattr(dataset, "data") else dataset
    obs = data.get("observation")
    desired = data.get("desired_goal")
    goal_list = [desired]
    if goals == "all":
        goal_list = [data.get("achieved_goal"), desired]
        next_ag = data.get(("next", "achieved_goal"), None)
        if next_ag is not None:
            goal_list.insert(1, next_ag)
    goal_dim = desired.shape[-1]
    goal_data = torch.cat([g.reshape(-1, goal_dim) for g in goal_list], 0)
    return (
        InputNormalizer.from_data(obs.float(), clip=clip, eps=eps),
        InputNormalizer.from_data(goal_data.float(), clip=clip, eps=eps),
    )


class GoalNormalizer(TensorDictModuleBase):
    """Running normalisation of ``observation`` and ``desired_goal`` as a TensorDict module.

    Used by :mod:`torchrl_gofar.online`, where the normaliser sits
    *outside* the networks and writes ``observation_norm`` /
    ``desired_goal_norm``::

        clamp((clamp(x, -clip_obs, clip_obs) - mean) / std, -clip_range, clip_range)

    with ``std = sqrt(max(eps^2, E[x^2] - mean^2))`` over every sample passed
    to :meth:`update` (float64 sums). Defaults (``clip_range=5``,
    ``clip_obs=200``, ``eps=0.01``) follow the public HER / GoFAR code.
    Offline methods use :class:`InputNormalizer` inside the networks instead.
    """

    def __init__(
        self,
        obs_dim: int,
        goal_dim: int,
        *,
        clip_range: float = 5.0,
        clip_obs: float = 200.0,
        eps: float = 0.01,
        observation_key: str = "observation",
        goal_key: str = "desired_goal",
        out_keys: Sequence[str] = ("observation_norm", "desired_goal_norm"),
    ) -> None:
        super().__init__()
        self.in_keys = [observation_key, goal_key]
        self.out_keys = list(out_keys)
        self.clip_range = float(clip_range)
        self.clip_obs = float(clip_obs)
        self.eps = float(eps)
        for name, dim in (("obs", obs_dim), ("goal", goal_dim)):
            self.register_buffer(f"{name}_sum", torch.zeros(dim, dtype=torch.float64))
            self.register_buffer(f"{name}_sumsq", torch.zeros(dim, dtype=torch.float64))
            self.register_buffer(f"{name}_count", torch.zeros((), dtype=torch.int64))  # see above
            self.register_buffer(f"{name}_mean", torch.zeros(dim))
            self.register_buffer(f"{name}_std", torch.ones(dim))

    @torch.no_grad()
    def update(self, observation: Tensor, goal: Tensor) -> None:
        """Add samples (``[..., dim]``) to the statistics and refresh mean / std."""
        for name, x in (("obs", observation), ("goal", goal)):
            x = x.detach().reshape(-1, x.shape[-1]).to(torch.float64)
            x = x.clamp(-self.clip_obs, self.clip_obs)
            total = getattr(self, f"{name}_sum").add_(x.sum(0))
            total_sq = getattr(self, f"{name}_sumsq").add_(x.pow(2).sum(0))
            count = getattr(self, f"{name}_count").add_(x.shape[0])
            mean = total / count.clamp_min(1)
            var = (total_sq / count.clamp_min(1) - mean.pow(2)).clamp_min(self.eps**2)
            getattr(self, f"{name}_mean").copy_(mean)
            getattr(self, f"{name}_std").copy_(var.sqrt())

    def normalize(self, x: Tensor, which: str) -> Tensor:
        mean = getattr(self, f"{which}_mean")
        std = getattr(self, f"{which}_std")
        x = x.clamp(-self.clip_obs, self.clip_obs)
        return ((x - mean) / std).clamp(-self.clip_range, self.clip_range)

    def forward(self, tensordict):
        obs_key, goal_key = self.in_keys
        tensordict.set(self.out_keys[0], self.normalize(tensordict.get(obs_key), "obs"))
        tensordict.set(self.out_keys[1], self.normalize(tensordict.get(goal_key), "goal"))
        return tensordict


# --------------------------------------------------------------------------- MLPs


@torch.no_grad()
def xavier_init_(module: nn.Module) -> nn.Module:
    """Xavier-uniform weights (gain 1) and zero biases for every ``nn.Linear`` in ``module``.

    The public GoFAR code initialises its actor, critic and value networks
    this way (``weights_init_`` in ``rl_modules/models.py``); torch's default
    is Kaiming-uniform with ``a=sqrt(5)``. Returns ``module``.

    Examples:
        >>> import torch
        >>> from torchrl_gofar.networks import make_value, xavier_init_
        >>> value = xavier_init_(make_value(5, 3, hidden=(16,)))
        >>> all(bool((m.bias == 0).all())
        ...     for m in value.modules() if isinstance(m, torch.nn.Linear))
        True
    """
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.xavier_uniform_(m.weight, gain=1.0)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
    return module


def goal_mlp(
    in_dim: int,
    out_dim: int,
    hidden: Sequence[int] = DEFAULT_HIDDEN,
    activation: type[nn.Module] = nn.ReLU,
    out_activation: type[nn.Module] | None = None,
) -> nn.Module:
    """A plain MLP ``in_dim -> hidden... -> out_dim`` (a :class:`torchrl.modules.MLP`).

    Several inputs passed to its ``forward`` are concatenated on the last dim.
    ``out_activation`` (a class, e.g. ``nn.Tanh``) follows the last layer.
    """
    mlp = MLP(
        in_features=in_dim,
        out_features=out_dim,
        num_cells=list(hidden),
        activation_class=activation,
    )
    if out_activation is None:
        return mlp
    return nn.Sequential(mlp, out_activation())


class GoalConditionedMLP(nn.Module):
    """``MLP([norm_obs(obs), norm_goal(goal), *extra])`` with optional normalisers.

    ``extra`` inputs (e.g. the action) are divided by ``extra_scale`` and not
    normalised. ``out_scale * tanh`` is applied when ``tanh_output``.
    """

    def __init__(
        self,
        obs_dim: int,
        goal_dim: int,
        out_dim: int,
        *,
        extra_dim: int = 0,
        hidden: Sequence[int] = DEFAULT_HIDDEN,
        activation: type[nn.Module] = nn.ReLU,
        obs_normalizer: nn.Module | None = None,
        goal_normalizer: nn.Module | None = None,
        extra_scale: float = 1.0,
        tanh_output: bool = False,
        out_scale: float = 1.0,
    ) -> None:
        super().__init__()
        self.obs_normalizer = obs_normalizer
        self.goal_normalizer = goal_normalizer
        self.extra_scale = float(extra_scale)
        self.tanh_output = bool(tanh_output)
        self.out_scale = float(out_scale)
        self.mlp = goal_mlp(obs_dim + goal_dim + extra_dim, out_dim, hidden, activation)

    def forward(self, observation: Tensor, goal: Tensor, *extra: Tensor) -> Tensor:
        if self.obs_normalizer is not None:
            observation = self.obs_normalizer(observation)
        if self.goal_normalizer is not None:
            goal = self.goal_normalizer(goal)
        if self.extra_scale != 1.0:
            extra = tuple(e / self.extra_scale for e in extra)
        out = self.mlp(observation, goal, *extra)
        if self.tanh_output:
            out = self.out_scale * torch.tanh(out)
        return out


class NormalizedInputs(nn.Module):
    """Any network (e.g. a TorchRL :class:`~torchrl.modules.MLP`) behind per-input normalisers.

    TorchRL's modules take no input normaliser; this wraps one so that
    ``forward(x_1, ..., x_n)`` calls ``module(norm_1(x_1), ..., norm_n(x_n))``
    (``None``: that input as it is). The normalisers are sub-modules, so their
    statistics travel with ``state_dict`` and the wrapped network drops into a
    :class:`~tensordict.nn.TensorDictModule` and any loss of this package
    (a TorchRL ``MLP`` concatenates its inputs itself).

    Args:
        module: the network, called with the normalised inputs.
        normalizers: one per input, e.g. ``(obs_norm, goal_norm)`` from
            :func:`normalizers_from_dataset`; ``None`` entries pass their input through.

    Examples:
        >>> import torch
        >>> from torchrl.modules import MLP
        >>> from torchrl_gofar.networks import InputNormalizer, NormalizedInputs
        >>> obs_norm = InputNormalizer(4, mean=torch.ones(4), std=2 * torch.ones(4))
        >>> net = NormalizedInputs(MLP(in_features=6, out_features=1, num_cells=[8]),
        ...                        (obs_norm, None))
        >>> net(torch.ones(5, 4), torch.zeros(5, 2)).shape
        torch.Size([5, 1])
        >>> sorted(net.state_dict())[:2]  # the statistics travel with the network
        ['module.0.bias', 'module.0.weight']
    """

    def __init__(self, module: nn.Module, normalizers: Sequence[nn.Module | None]) -> None:
        super().__init__()
        self.module = module
        self.normalizers = nn.ModuleList([nn.Identity() if n is None else n for n in normalizers])

    def forward(self, *inputs: Tensor) -> Tensor:
        if len(inputs) != len(self.normalizers):
            raise ValueError(
                f"NormalizedInputs got {len(inputs)} inputs for {len(self.normalizers)} "
                "normalisers (one per input; None for an input used as it is)."
            )
        return self.module(*(norm(x) for norm, x in zip(self.normalizers, inputs, strict=True)))


class GoalConditionedActor(GoalConditionedMLP):
    """Deterministic actor ``max_action * tanh(MLP([obs, goal]))`` (3x256 ReLU by default)."""

    def __init__(
        self,
        obs_dim: int,
        goal_dim: int,
        action_dim: int,
        *,
        hidden: Sequence[int] = DEFAULT_HIDDEN,
        max_action: float = 1.0,
        obs_normalizer: nn.Module | None = None,
        goal_normalizer: nn.Module | None = None,
    ) -> None:
        super().__init__(
            obs_dim,
            goal_dim,
            action_dim,
            hidden=hidden,
            obs_normalizer=obs_normalizer,
            goal_normalizer=goal_normalizer,
            tanh_output=True,
            out_scale=max_action,
        )
        self.max_action = float(max_action)


class GoalConditionedCritic(GoalConditionedMLP):
    """``Q(s, g, a) = MLP([obs, goal, a / max_action])`` (3x256 ReLU by default)."""

    def __init__(
        self,
        obs_dim: int,
        goal_dim: int,
        action_dim: int,
        *,
        hidden: Sequence[int] = DEFAULT_HIDDEN,
        max_action: float = 1.0,
        obs_normalizer: nn.Module | None = None,
        goal_normalizer: nn.Module | None = None,
    ) -> None:
        super().__init__(
            obs_dim,
            goal_dim,
            1,
            extra_dim=action_dim,
            hidden=hidden,
            obs_normalizer=obs_normalizer,
            goal_normalizer=goal_normalizer,
            extra_scale=max_action,
        )
        self.max_action = float(max_action)


# --------------------------------------------------------------------------- factories


def make_actor(
    obs_dim: int,
    goal_dim: int,
    action_dim: int,
    *,
    hidden: Sequence[int] = DEFAULT_HIDDEN,
    probabilistic: bool = False,
    obs_normalizer: nn.Module | None = None,
    goal_normalizer: nn.Module | None = None,
    max_action: float = 1.0,
    obs_key: NestedKey = "observation",
    goal_key: NestedKey = "desired_goal",
    action_key: NestedKey = "action",
    return_log_prob: bool = False,
) -> TensorDictModule:
    """The goal-conditioned policy ``pi(a | s, g)``.

    * ``probabilistic=False`` (default, the public code): a
      :class:`~tensordict.nn.TensorDictModule` writing
      ``action = max_action * tanh(MLP([norm(obs), norm(goal)]))``.
    * ``probabilistic=True``: a :class:`~torchrl.modules.ProbabilisticActor`
      with a :class:`~torchrl.modules.TanhNormal` on ``[-max_action,
      max_action]``, its ``loc`` / ``scale`` from the MLP's ``2 * action_dim``
      outputs through :class:`~torchrl.modules.NormalParamExtractor`. It writes
      ``loc``, ``scale`` and ``action`` (and ``action_log_prob`` with
      ``return_log_prob=True``); losses call ``actor.get_dist(td)``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_gofar.networks import make_actor
        >>> td = TensorDict({"observation": torch.randn(4, 5),
        ...                  "desired_goal": torch.randn(4, 3)}, [4])
        >>> actor = make_actor(5, 3, 2, hidden=(16, 16), max_action=2.0)
        >>> actor(td)["action"].shape, bool(td["action"].abs().max() <= 2.0)
        (torch.Size([4, 2]), True)
        >>> stoch = make_actor(5, 3, 2, hidden=(16, 16), probabilistic=True)
        >>> stoch.get_dist(td).log_prob(torch.zeros(4, 2)).shape
        torch.Size([4])
    """
    in_keys = [obs_key, goal_key]
    if not probabilistic:
        net = GoalConditionedActor(
            obs_dim,
            goal_dim,
            action_dim,
            hidden=hidden,
            max_action=max_action,
            obs_normalizer=obs_normalizer,
            goal_normalizer=goal_normalizer,
        )
        return TensorDictModule(net, in_keys=in_keys, out_keys=[action_key])
    body = GoalConditionedMLP(
        obs_dim,
        goal_dim,
        2 * action_dim,
        hidden=hidden,
        obs_normalizer=obs_normalizer,
        goal_normalizer=goal_normalizer,
    )
    module = TensorDictModule(
        _ParamHead(body, _normal_param_extractor()), in_keys=in_keys, out_keys=["loc", "scale"]
    )
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        out_keys=[action_key],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -float(max_action), "high": float(max_action)},
        return_log_prob=return_log_prob,
    )


def _normal_param_extractor() -> NormalParamExtractor:
    # its scale mapping computes a float bias with .item() at construction, which a
    # tensor on the meta device cannot give; it holds no parameter, so build it on CPU
    with torch.device("cpu"):
        return NormalParamExtractor()


class _ParamHead(nn.Module):
    def __init__(self, body: nn.Module, head: nn.Module) -> None:
        super().__init__()
        self.body = body
        self.head = head

    def forward(self, observation: Tensor, goal: Tensor) -> tuple[Tensor, Tensor]:
        return self.head(self.body(observation, goal))


def make_qvalue(
    obs_dim: int,
    goal_dim: int,
    action_dim: int,
    *,
    hidden: Sequence[int] = DEFAULT_HIDDEN,
    obs_normalizer: nn.Module | None = None,
    goal_normalizer: nn.Module | None = None,
    max_action: float = 1.0,
    obs_key: NestedKey = "observation",
    goal_key: NestedKey = "desired_goal",
    action_key: NestedKey = "action",
    out_key: NestedKey = "state_action_value",
) -> TensorDictModule:
    """``Q(s, a; g) = MLP([norm(obs), norm(goal), action / max_action])`` -> ``state_action_value`` ``[..., 1]``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_gofar.networks import make_qvalue
        >>> td = TensorDict({"observation": torch.randn(4, 5), "desired_goal": torch.randn(4, 3),
        ...                  "action": torch.rand(4, 2)}, [4])
        >>> make_qvalue(5, 3, 2, hidden=(16,))(td)["state_action_value"].shape
        torch.Size([4, 1])
    """
    net = GoalConditionedCritic(
        obs_dim,
        goal_dim,
        action_dim,
        hidden=hidden,
        max_action=max_action,
        obs_normalizer=obs_normalizer,
        goal_normalizer=goal_normalizer,
    )
    return TensorDictModule(net, in_keys=[obs_key, goal_key, action_key], out_keys=[out_key])


def make_value(
    obs_dim: int,
    goal_dim: int,
    *,
    hidden: Sequence[int] = DEFAULT_HIDDEN,
    obs_normalizer: nn.Module | None = None,
    goal_normalizer: nn.Module | None = None,
    obs_key: NestedKey = "observation",
    goal_key: NestedKey = "desired_goal",
    out_key: NestedKey = "state_value",
) -> TensorDictModule:
    """``V(s; g) = MLP([norm(obs), norm(goal)])`` -> ``state_value`` ``[..., 1]``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_gofar.networks import make_value
        >>> td = TensorDict({"observation": torch.randn(4, 5), "desired_goal": torch.randn(4, 3)}, [4])
        >>> make_value(5, 3, hidden=(16,))(td)["state_value"].shape
        torch.Size([4, 1])
    """
    net = GoalConditionedMLP(
        obs_dim,
        goal_dim,
        1,
        hidden=hidden,
        obs_normalizer=obs_normalizer,
        goal_normalizer=goal_normalizer,
    )
    return TensorDictModule(net, in_keys=[obs_key, goal_key], out_keys=[out_key])


def make_goal_actor_critic(
    obs_dim: int,
    goal_dim: int,
    action_dim: int,
    *,
    hidden: Sequence[int] = DEFAULT_HIDDEN,
    max_action: float = 1.0,
) -> tuple[TensorDictModule, TensorDictModule]:
    """Online DDPG+HER networks: the actor (``observation_norm, desired_goal_norm -> action``)
    and critic (``observation_norm, desired_goal_norm, action -> state_action_value``),
    reading the keys :class:`GoalNormalizer` writes (normalisation outside the networks)."""
    actor = make_actor(
        obs_dim,
        goal_dim,
        action_dim,
        hidden=hidden,
        max_action=max_action,
        obs_key="observation_norm",
        goal_key="desired_goal_norm",
    )
    critic = make_qvalue(
        obs_dim,
        goal_dim,
        action_dim,
        hidden=hidden,
        max_action=max_action,
        obs_key="observation_norm",
        goal_key="desired_goal_norm",
    )
    return actor, critic
