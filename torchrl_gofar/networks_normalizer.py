"""Input normalisers shared by the goal-conditioned networks.

* :class:`InputNormalizer`: per-feature ``clamp((x - mean) / std, -clip, clip)``,
  the offline methods' normaliser, which lives *inside* the networks (as
  buffers) so the TorchRL losses' functional and target copies carry the same
  statistics; :func:`normalizers_from_dataset` builds the observation and goal
  normalisers from a whole dataset.
* :class:`GoalNormalizer`: the running normalisation of the online DDPG+HER
  trainer, a TensorDict module *outside* the networks.

The defaults (``clip=5``, ``eps=0.01``) follow the public HER / GoFAR code (see
:mod:`torchrl_gofar.networks`, which re-exports every name here).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn

__all__ = [
    "GOAL_STATISTICS",
    "GoalNormalizer",
    "InputNormalizer",
    "normalizers_from_dataset",
]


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
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("running_sum", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("running_sumsq", torch.zeros(dim, dtype=torch.float64))

    @classmethod
    def from_data(cls, x: Tensor, *, clip: float = 5.0, eps: float = 0.01) -> InputNormalizer:
        """A normaliser with the mean / (population) std of the samples ``x`` ``[..., dim]``."""
        norm = cls(x.shape[-1], clip=clip, eps=eps)
        norm.update(x)
        return norm

    @torch.no_grad()
    def update(self, x: Tensor) -> None:
        """Add samples ``[..., dim]`` to the running statistics and refresh mean / std in place.

        In-place, so the copies a TorchRL loss holds (which share the
        buffers' storage) see the new statistics too.
        """
        x = x.detach().reshape(-1, x.shape[-1]).to(self.running_sum)
        if x.shape[-1] != self.dim:
            raise ValueError(f"expected {self.dim} features, got {x.shape[-1]}.")
        self.running_sum.add_(x.sum(0))
        self.running_sumsq.add_(x.pow(2).sum(0))
        self.count.add_(x.shape[0])
        count = self.count.clamp_min(1)
        mean = self.running_sum / count
        var = (self.running_sumsq / count - mean.pow(2)).clamp_min(self.eps**2)
        self.mean.copy_(mean)
        self.std.copy_(var.sqrt())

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

    Used by :mod:`torchrl_gofar.online_her`, where the normaliser sits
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
            self.register_buffer(f"{name}_count", torch.zeros((), dtype=torch.float64))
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
