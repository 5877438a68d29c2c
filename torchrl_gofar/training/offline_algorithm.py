"""``OfflineAlgorithm``: one method's losses, optimisers and target updates as one module.

:func:`~torchrl_gofar.training.algorithms.build_algorithm` makes one from a
method's name; :meth:`UpdateStep.from_algorithm <torchrl_gofar.training.UpdateStep.from_algorithm>`
trains it (its losses, optimisers, target updater, discriminator cadence and schedule).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping
from typing import Any

import torch
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn
from torchrl.objectives import LossModule, SoftUpdate

from torchrl_gofar.envs.registry import GoalTask
from torchrl_gofar.networks import InputNormalizer

__all__ = ["OfflineAlgorithm"]


class OfflineAlgorithm(nn.Module):
    """Losses, optimisers and target updates of one method, as one ``nn.Module``.

    Args:
        name: the method's name.
        loss: the main TorchRL loss; every ``loss_*`` output it returns is
            summed (each term's gradient reaches only its own networks, so one
            optimiser with a parameter group per network is the same as one
            optimiser per network) except those in ``exclude_terms``.
        policy: the module to evaluate (its deterministic mode).
        param_groups: ``[(parameters, lr), ...]`` for the main optimiser.
        relabel: :class:`~torchrl_gofar.data.HindsightRelabel` keyword arguments.
        discriminator_loss: optional goal discriminator loss (GoFAR); trained
            one step per update on the same batch, before the main loss, as
            the public code does.
        reward: optional module that rewrites ``("next", "reward")`` before
            the main loss (GoFAR's discriminator reward).
        discriminator_lr: learning rate of the discriminator's optimiser.
        discriminator_cycle: ``None`` (default): one discriminator step at the
            start of every update, on the update's batch. An integer
            ``n``: the public code's cadence, ``n`` discriminator steps, each on
            its own batch, before every ``n`` updates (see
            :class:`~torchrl_gofar.training.UpdateStep`).
        target_tau: SoftUpdate's ``tau`` (``1 - polyak``); ``None`` for no
            target networks.
        target_update_every: apply the soft update once every this many updates.
        exclude_terms: ``loss_*`` outputs that are reported but not optimised.
    """

    def __init__(
        self,
        name: str,
        loss: LossModule,
        policy: TensorDictModuleBase,
        param_groups: list[tuple[list[nn.Parameter], float]],
        relabel: Mapping[str, Any],
        *,
        discriminator_loss: LossModule | None = None,
        reward: nn.Module | None = None,
        discriminator_lr: float = 5e-4,
        discriminator_cycle: int | None = None,
        target_tau: float | None = None,
        target_update_every: int = 1,
        exclude_terms: tuple[str, ...] = (),
    ) -> None:
        super().__init__()
        self.name = name
        self.loss = loss
        self.policy = policy
        self.relabel = dict(relabel)
        self.discriminator_loss = discriminator_loss
        self.reward = reward
        self.exclude_terms = tuple(exclude_terms)
        if discriminator_cycle is not None and int(discriminator_cycle) < 1:
            raise ValueError(f"discriminator_cycle must be >= 1, got {discriminator_cycle}.")
        self.discriminator_cycle = (
            int(discriminator_cycle)
            if discriminator_cycle is not None and discriminator_loss is not None
            else None
        )
        groups = [{"params": list(p), "lr": lr} for p, lr in param_groups]
        groups = [g for g in groups if g["params"]]
        covered = {id(p) for g in groups for p in g["params"]}
        trainable = [p for p in loss.parameters() if p.requires_grad]
        missing = [p for p in trainable if id(p) not in covered]
        if missing:  # never train a network silently at a default rate
            raise ValueError(f"{name}: {len(missing)} loss parameters are in no optimiser group.")
        self.optimizer = _adam(groups)
        self.discriminator_optimizer = (
            _adam([{"params": list(discriminator_loss.parameters()), "lr": discriminator_lr}])
            if discriminator_loss is not None
            else None
        )
        self._target_tau = target_tau
        # (name, task, params, builder), set by build_algorithm: what materialize() builds
        # again (the builder is passed in because it lives in the layer above this class)
        self._build_spec: tuple[str, GoalTask, dict, Callable[..., OfflineAlgorithm]] | None = None
        self.target_updater: SoftUpdate | None = None
        # TorchRL's SoftUpdate reads the parameters' storages when built, which a
        # build on the meta device has not got: there it comes with materialize()
        if target_tau is not None and not self.is_meta:
            self.target_updater = SoftUpdate(loss, tau=target_tau)
        self.target_update_every = int(target_update_every)
        self.set_lr_schedule("constant")

    @property
    def is_meta(self) -> bool:
        """Whether the method was built on the ``meta`` device (shapes only, no storage)."""
        return any(t.is_meta for t in itertools.chain(self.parameters(), self.buffers()))

    def materialize(
        self, device: torch.device | str = "cpu", state_dict: Mapping[str, Tensor] | None = None
    ) -> OfflineAlgorithm:
        """The same method, built again on ``device``, from a build on the ``meta`` device.

        A meta build has every shape and no storage (to count parameters or plan
        memory before allocating). This builds the method again from the same
        name, task and hyper-parameters with fresh (identity) normalisers and,
        with ``state_dict`` (e.g. a checkpoint's ``"algorithm"`` entry), loads
        it. A new object: TorchRL's functional parameters cannot be moved off
        ``meta`` in place (``to_empty`` fails inside ``TensorDictParams``, and
        the policy and the loss would stop sharing storage).

        Examples:
            >>> import torch
            >>> from torchrl_gofar.envs import get_task
            >>> from torchrl_gofar.networks import InputNormalizer
            >>> from torchrl_gofar.training import build_algorithm
            >>> task = get_task("FetchReach")
            >>> with torch.device("meta"):
            ...     norms = (InputNormalizer(task.obs_dim), InputNormalizer(task.goal_dim))
            ...     algo = build_algorithm("gofar", task, norms, {"hidden": [32]})
            >>> algo.is_meta, algo.target_updater is None
            (True, True)
            >>> real = algo.materialize("cpu")
            >>> real.is_meta, real.target_updater is not None
            (False, True)
        """
        if not self.is_meta:
            raise ValueError("materialize() is for a method built on the meta device.")
        if self._build_spec is None:
            raise ValueError("materialize() needs a method made by build_algorithm().")
        name, task, params, build = self._build_spec
        norms = {m.dim: m for m in self.modules() if isinstance(m, InputNormalizer)}
        with torch.device(device):
            normalizers = tuple(
                InputNormalizer(dim, clip=norms[dim].clip, eps=norms[dim].eps)
                for dim in (task.obs_dim, task.goal_dim)
            )
            algo = build(name, task, normalizers, params)
        if state_dict is not None:
            algo.load_state_dict(state_dict)
        return algo

    # ------------------------------------------------------------------ schedule
    def _optimizers(self) -> list[torch.optim.Optimizer]:
        return [o for o in (self.optimizer, self.discriminator_optimizer) if o is not None]

    def set_lr_schedule(self, kind: str = "constant", total_updates: int | None = None) -> None:
        """Scale every optimiser's learning rates by ``factor(step / total_updates)``.

        ``"constant"`` (1), ``"cosine"`` (``(1 + cos(pi t)) / 2``) or ``"linear"``
        (``1 - t``): both decay to 0 at ``total_updates``. The rate is a
        function of the step alone, so a resumed run follows the same schedule.
        """
        if kind not in ("constant", "cosine", "linear"):
            raise ValueError(f"unknown lr schedule {kind!r}")
        if kind != "constant" and not (total_updates and total_updates > 0):
            raise ValueError(f"lr schedule {kind!r} needs total_updates > 0")
        self.lr_schedule, self.total_updates = kind, total_updates
        self._base_lrs = [[g["lr"] for g in o.param_groups] for o in self._optimizers()]

    def apply_lr_schedule(self, step: int) -> None:
        """Set every optimiser's learning rates for update ``step`` (see :meth:`set_lr_schedule`)."""
        if self.lr_schedule == "constant":
            return
        t = min(step / self.total_updates, 1.0)
        factor = (1 + math.cos(math.pi * t)) / 2 if self.lr_schedule == "cosine" else 1 - t
        for opt, bases in zip(self._optimizers(), self._base_lrs, strict=True):
            for group, base in zip(opt.param_groups, bases, strict=True):
                group["lr"] = base * factor

    # ------------------------------------------------------------------ state
    def training_state(self) -> dict[str, Any]:
        """Everything :meth:`load_training_state` needs to continue bit for bit."""
        state = {"modules": self.state_dict(), "optimizer": self.optimizer.state_dict()}
        if self.discriminator_optimizer is not None:
            state["discriminator_optimizer"] = self.discriminator_optimizer.state_dict()
        return state

    def load_training_state(self, state: Mapping[str, Any]) -> None:
        self.load_state_dict(state["modules"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.discriminator_optimizer is not None:
            self.discriminator_optimizer.load_state_dict(state["discriminator_optimizer"])


def _adam(groups: list[dict[str, Any]]) -> torch.optim.Adam:
    """Adam with the fused kernel: one call for all tensors and no ``.item()`` per step.

    Same update as the for-loop Adam to float rounding; measured on FetchPush
    shapes (1 CPU thread): 0.52 ms per step vs 1.30 ms (for-loop) and 1.38 ms
    (foreach). The fused kernel needs float parameters on CPU / CUDA; it is
    also what a captured CUDA graph needs (no host sync in the step).
    """
    return torch.optim.Adam(groups, fused=True)
