"""Every method of the comparison behind one interface: build networks + losses, then ``update``.

An :class:`OfflineAlgorithm` holds the TorchRL losses of one method, their
optimisers and target-network updater, the relabelling options the method
trains with, and the policy to evaluate. :func:`build_algorithm` makes one
from a name, a task, dataset statistics and hyper-parameters; the recipe
(``recipes/train.py``) and the throughput benchmark both use it, so what is
benchmarked is what is trained.

All methods share :mod:`torchrl_gofar.networks` (3x256 ReLU MLPs with dataset
normalisation), so a comparison differs only in the loss. The defaults are
the paper's (table 3, G.1-G.2) or, where the paper is silent, the public
GoFAR code's; they live in one place, ``torchrl_gofar/configs/algorithm/*.yaml``
(each with its source), which the recipe's Hydra front end composes too
(:mod:`torchrl_gofar.training.defaults`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn
from torchrl.objectives import LossModule, SoftUpdate

from torchrl_gofar.envs.registry import GoalTask
from torchrl_gofar.networks import (
    InputNormalizer,
    make_actor,
    make_qvalue,
    make_value,
    xavier_init_,
)
from torchrl_gofar.training.defaults import algorithm_defaults
from torchrl_gofar.training.schema import ALGORITHM_RULES, check

__all__ = [
    "ALGORITHMS",
    "AlgorithmSpec",
    "OfflineAlgorithm",
    "available_algorithms",
    "build_algorithm",
    "relabel_options",
]


@dataclass(frozen=True)
class AlgorithmSpec:
    """What distinguishes a method in the recipe.

    Attributes:
        name: the recipe name (``algorithm=<name>``).
        display: the name in tables (the paper's where it has one).
        defaults: every hyper-parameter the method accepts, with its default.
            Unknown keys given to :func:`build_algorithm` are refused.
        per_task: task-specific defaults used where the value is ``None``
            (e.g. the paper's best relabel ratio for DDPG on FetchReach);
            ``"*"`` holds the value for every task not named.
        builder: ``(task, normalizers, params) -> OfflineAlgorithm``.
    """

    name: str
    display: str
    defaults: Mapping[str, Any]
    builder: Callable[..., OfflineAlgorithm]
    per_task: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)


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
            start of every :meth:`update`, on the update's batch. An integer
            ``n``: the public code's cadence, ``n`` discriminator steps, each on
            its own batch, before every ``n`` updates; the training loop
            provides those batches (:meth:`discriminator_due`,
            :meth:`discriminator_step`) and :meth:`update` skips the step.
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
        self._last_discriminator: TensorDictBase | None = None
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
        self._build_spec: tuple[str, GoalTask, dict] | None = None  # set by build_algorithm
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
        name, task, params = self._build_spec
        norms = {m.dim: m for m in self.modules() if isinstance(m, InputNormalizer)}
        with torch.device(device):
            normalizers = tuple(
                InputNormalizer(dim, clip=norms[dim].clip, eps=norms[dim].eps)
                for dim in (task.obs_dim, task.goal_dim)
            )
            algo = build_algorithm(name, task, normalizers, params)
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

    def _apply_lr_schedule(self, step: int) -> None:
        if self.lr_schedule == "constant":
            return
        t = min(step / self.total_updates, 1.0)
        factor = (1 + math.cos(math.pi * t)) / 2 if self.lr_schedule == "cosine" else 1 - t
        for opt, bases in zip(self._optimizers(), self._base_lrs, strict=True):
            for group, base in zip(opt.param_groups, bases, strict=True):
                group["lr"] = base * factor

    # ------------------------------------------------------------------ training
    def discriminator_step(self, batch: TensorDictBase) -> TensorDictBase | None:
        """One discriminator step on ``batch`` (``None`` for methods without one)."""
        if self.discriminator_loss is None:
            return None
        out = self.discriminator_loss(batch)
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        self.discriminator_optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.discriminator_optimizer.step()
        self._last_discriminator = out.detach()
        return out

    def discriminator_due(self, step: int) -> int:
        """How many discriminator steps, on their own batches, come before update ``step``."""
        cycle = self.discriminator_cycle
        return cycle if cycle is not None and step % cycle == 0 else 0

    def main_losses(self, batch: TensorDictBase) -> tuple[Tensor, TensorDictBase]:
        if self.reward is not None:
            with torch.no_grad():
                batch = self.reward(batch)
        out = self.loss(batch)
        terms = [v for k, v in out.items() if k.startswith("loss_") and k not in self.exclude_terms]
        return sum(terms), out

    def update(self, batch: TensorDictBase, step: int) -> dict[str, Tensor]:
        """One gradient update on a relabelled batch; ``step`` counts from 0.

        Returns detached scalars (losses and the losses' diagnostics) without
        reading them on the host, so the caller decides when to sync.
        """
        self._apply_lr_schedule(step)
        if self.discriminator_cycle is None:
            self.discriminator_step(batch)
        disc = self._last_discriminator
        total, out = self.main_losses(batch)
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        if self.target_updater is not None and (step + 1) % self.target_update_every == 0:
            self.target_updater.step()
        stats = {k: v.detach() for k, v in out.items() if v.numel() == 1}
        if disc is not None:
            stats.update({f"discriminator/{k}": v.detach() for k, v in disc.items()})
        return stats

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


# --------------------------------------------------------------------------- relabelling


def relabel_options(relabel_ratio: float, *, goal_chaining: bool = False) -> dict[str, Any]:
    """:class:`~torchrl_gofar.data.HindsightRelabel` kwargs for "future" relabelling.

    With ``goal_chaining`` half of the relabelled transitions get a random
    dataset goal instead of a future one (ActionableModel, G.1).
    """
    ratio = float(relabel_ratio)
    if not 0.0 <= ratio <= 1.0:
        raise ValueError(f"relabel_ratio must lie in [0, 1], got {relabel_ratio}.")
    if goal_chaining:
        return {"strategy": {"current": 1.0 - ratio, "future": ratio / 2, "random": ratio / 2}}
    return {"strategy": "future", "relabel_ratio": ratio}


# --------------------------------------------------------------------------- builders


def _nets(task: GoalTask, norms, params, *, probabilistic: bool = False):
    obs_norm, goal_norm = norms
    kw = dict(hidden=tuple(params["hidden"]), obs_normalizer=obs_norm, goal_normalizer=goal_norm)
    dims = (task.obs_dim, task.goal_dim)
    actor = make_actor(*dims, task.action_dim, probabilistic=probabilistic, **kw)
    return actor, kw, dims


def _loss_params(loss: LossModule, prefix: str) -> list[nn.Parameter]:
    return [p for n, p in loss.named_parameters() if n.startswith(prefix) and p.requires_grad]


def _assemble(
    params: Mapping[str, Any],
    loss: LossModule,
    actor: TensorDictModuleBase,
    critics: tuple[str, ...] = (),
    *,
    relabel: Mapping[str, Any] | None = None,
    targets: bool = True,
    extra_groups: tuple[tuple[list[nn.Parameter], float], ...] = (),
    **kwargs,
) -> OfflineAlgorithm:
    """The ``OfflineAlgorithm`` of a loss whose networks are ``actor_network`` and
    ``<critic>_network`` for each name in ``critics`` (trained at ``lr_critic``)."""
    groups = [(_loss_params(loss, "actor_network_params"), params["lr_actor"])]
    groups += [(_loss_params(loss, f"{c}_network_params"), params["lr_critic"]) for c in critics]
    return OfflineAlgorithm(
        params["name"],
        loss,
        actor,
        groups + list(extra_groups),
        relabel if relabel is not None else relabel_options(params["relabel_ratio"]),
        target_tau=params["tau"] if targets else None,
        target_update_every=params.get("target_update_every", 1),
        **kwargs,
    )


_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}


def _build_gofar(task: GoalTask, norms, params: Mapping[str, Any]) -> OfflineAlgorithm:
    from torchrl_gofar.objectives import (
        GoalDiscriminatorLoss,
        GoalDiscriminatorReward,
        GoFARLoss,
        gofar_variant,
        make_goal_discriminator,
    )

    kwargs = {"divergence": params["divergence"], "relabel_ratio": params["relabel_ratio"]}
    if params["max_weight"] != "variant":
        kwargs["max_weight"] = params["max_weight"]
    variant = gofar_variant(params["variant"], **kwargs)
    actor, kw, dims = _nets(task, norms, params)
    value = make_value(*dims, **kw)
    if params["init"] == "xavier":
        xavier_init_(actor)
        xavier_init_(value)
    loss = GoFARLoss(
        actor,
        value,
        delay_value=params["delay_value"],
        dual_scale=params["dual_scale"],
        action_reduction=params["actor_action_reduction"],
        **variant["loss"],
    )
    loss.make_value_estimator(gamma=params["gamma"])
    disc_loss = reward = None
    if variant["train_discriminator"]:
        disc = make_goal_discriminator(
            task.goal_dim,
            hidden=tuple(params["discriminator_hidden"]),
            activation=_ACTIVATIONS[params["discriminator_activation"]],
        )
        # the goal normaliser of the networks, in front of both discriminator inputs
        disc_norm = norms[1] if params["discriminator_normalized"] else None
        disc_loss = GoalDiscriminatorLoss(
            disc, gradient_penalty_coeff=params["gradient_penalty"], input_normalizer=disc_norm
        )
        reward = GoalDiscriminatorReward(disc, input_normalizer=disc_norm)
    return _assemble(
        params,
        loss,
        actor,
        ("value",),
        relabel=variant["relabel"],
        targets=params["delay_value"],
        discriminator_loss=disc_loss,
        reward=reward,
        discriminator_lr=params["lr_discriminator"],
        discriminator_cycle=(
            params["target_update_every"] if params["discriminator_schedule"] == "cycle" else None
        ),
    )


def _build_gcsl(task: GoalTask, norms, params: Mapping[str, Any]) -> OfflineAlgorithm:
    from torchrl_gofar.objectives import GCSLLoss

    actor, _, _ = _nets(task, norms, params, probabilistic=params["probabilistic"])
    return _assemble(params, GCSLLoss(actor), actor, targets=False)


def _build_wgcsl(task: GoalTask, norms, params: Mapping[str, Any]) -> OfflineAlgorithm:
    from torchrl_gofar.objectives import WGCSLLoss

    actor, kw, dims = _nets(task, norms, params)
    qvalue = make_qvalue(*dims, task.action_dim, **kw)
    loss = WGCSLLoss(actor, qvalue, advantage=params["advantage"], max_weight=params["max_weight"])
    loss.make_value_estimator(gamma=params["gamma"])
    return _assemble(params, loss, actor, ("qvalue",))


def _build_am(task: GoalTask, norms, params: Mapping[str, Any]) -> OfflineAlgorithm:
    from torchrl_gofar.objectives import ActionableModelLoss

    actor, kw, dims = _nets(task, norms, params)
    qvalue = make_qvalue(*dims, task.action_dim, **kw)
    chaining = bool(params["goal_chaining"])
    loss = ActionableModelLoss(
        actor,
        qvalue,
        num_random_actions=params["num_random_actions"],
        conservative_coeff=params["conservative_coeff"],
        goal_chaining=chaining,
    )
    loss.make_value_estimator(gamma=params["gamma"])
    relabel = relabel_options(params["relabel_ratio"], goal_chaining=chaining)
    return _assemble(params, loss, actor, ("qvalue",), relabel=relabel)


def _build_ddpg(task: GoalTask, norms, params: Mapping[str, Any]) -> OfflineAlgorithm:
    from torchrl_gofar.objectives import make_ddpg_her_loss

    actor, kw, dims = _nets(task, norms, params)
    qvalue = make_qvalue(*dims, task.action_dim, **kw)
    loss = make_ddpg_her_loss(actor, qvalue, gamma=params["gamma"], action_l2=params["action_l2"])
    return _assemble(params, loss, actor, ("value",))


def _build_iql(task: GoalTask, norms, params: Mapping[str, Any]) -> OfflineAlgorithm:
    from torchrl_gofar.objectives import make_iql_loss

    actor, kw, dims = _nets(task, norms, params, probabilistic=True)
    qvalue = make_qvalue(*dims, task.action_dim, **kw)
    value = make_value(*dims, **kw)
    loss = make_iql_loss(
        actor,
        qvalue,
        value,
        gamma=params["gamma"],
        expectile=params["expectile"],
        temperature=params["temperature"],
    )
    return _assemble(params, loss, actor, ("qvalue", "value"))


def _build_cql(task: GoalTask, norms, params: Mapping[str, Any]) -> OfflineAlgorithm:
    from torchrl.data import Bounded

    from torchrl_gofar.objectives import make_cql_loss

    actor, kw, dims = _nets(task, norms, params, probabilistic=True)
    qvalue = make_qvalue(*dims, task.action_dim, **kw)
    loss = make_cql_loss(
        actor,
        qvalue,
        gamma=params["gamma"],
        min_q_weight=params["min_q_weight"],
        # the spec sets the random actions' range and the entropy target (-action_dim)
        action_spec=Bounded(-1.0, 1.0, shape=(task.action_dim,)),
    )
    alpha = [p for n, p in loss.named_parameters() if "alpha" in n and p.requires_grad]
    return _assemble(
        params,
        loss,
        actor,
        ("qvalue",),
        extra_groups=((alpha, params["lr_alpha"]),),
        # the behaviour-cloning warm-up term replaces loss_actor only when asked for
        exclude_terms=("loss_actor_bc",),
    )


# Every default lives in torchrl_gofar/configs/algorithm/<name>.yaml, with its
# source (table 3, the public code, ...) in a comment; a ``null`` there means the
# per-task value below (tables 4-6, G.1) or the variant's (gofar_variant).
# "*": every task the table does not name.
# the paper's best relabel ratio of DDPG / AM per task (tables 4-6, in parentheses)
_DDPG_TASKS = {
    "*": {"relabel_ratio": 0.5},
    "FetchReach": {"relabel_ratio": 0.2},
    "DClawTurn": {"relabel_ratio": 0.2},
}
# AM: goal chaining off for Push, PickAndPlace and Slide (G.1); ratio 1.0 on D'ClawTurn
_AM_TASKS = {
    "*": {"relabel_ratio": 0.5, "goal_chaining": True},
    "FetchPush": {"goal_chaining": False},
    "FetchPickAndPlace": {"goal_chaining": False},
    "FetchSlide": {"goal_chaining": False},
    "DClawTurn": {"relabel_ratio": 1.0},
}

ALGORITHMS: dict[str, AlgorithmSpec] = {}


def _register(name: str, display: str, builder, per_task=None) -> None:
    ALGORITHMS[name] = AlgorithmSpec(
        name, display, algorithm_defaults(name), builder, per_task=per_task or {}
    )


_register("gofar", "GoFAR", _build_gofar)
_register("gofar_her", "GoFAR (HER)", _build_gofar)
_register("gofar_binary", "GoFAR (Binary)", _build_gofar)
_register("gofar_kl", "GoFAR (KL)", _build_gofar)
_register("gofar_paper", "GoFAR (paper)", _build_gofar)
_register("wgcsl", "WGCSL", _build_wgcsl)
_register("gcsl", "GCSL", _build_gcsl)
_register("am", "AM", _build_am, per_task=_AM_TASKS)
_register("ddpg", "DDPG", _build_ddpg, per_task=_DDPG_TASKS)
# IQL / CQL: TorchRL's offline sota settings (lr 3e-4, tau 0.005 every update)
_register("iql", "IQL", _build_iql)
_register("cql", "CQL", _build_cql)


def available_algorithms() -> list[str]:
    return sorted(ALGORITHMS)


def resolve_params(name: str, task: str, params: Mapping[str, Any] | None = None) -> dict:
    """The method's full hyper-parameters for ``task``.

    Order: the method's defaults, overridden by ``params`` (``None`` values
    mean "default"); options ``params`` leaves unset (or ``None``) take the
    method's per-task default where it has one. Unknown keys raise.
    """
    if name not in ALGORITHMS:
        raise ValueError(f"Unknown algorithm {name!r}; choose from {available_algorithms()}.")
    spec = ALGORITHMS[name]
    given = dict(params or {})
    given.pop("name", None)
    unknown = sorted(set(given) - set(spec.defaults))
    if unknown:
        raise ValueError(
            f"Unknown {name} option(s) {unknown}; {name} accepts {sorted(spec.defaults)}."
        )
    out = {**spec.defaults, **{k: v for k, v in given.items() if v is not None}}
    for key, value in {**spec.per_task.get("*", {}), **spec.per_task.get(task, {})}.items():
        if given.get(key) is None:  # the task default applies unless set explicitly
            out[key] = value
    check(out, ALGORITHM_RULES, prefix=f"{name}.")  # types and ranges: training/schema.py
    out["name"] = name
    return out


def build_algorithm(
    name: str,
    task: GoalTask,
    normalizers: tuple[nn.Module, nn.Module],
    params: Mapping[str, Any] | None = None,
) -> OfflineAlgorithm:
    """Build a method by name.

    Args:
        name: one of :func:`available_algorithms`.
        task: the task (dims and goal functions).
        normalizers: ``(observation, goal)`` normalisers, e.g. from
            :func:`~torchrl_gofar.networks.normalizers_from_dataset`; shared
            by every network of the method.
        params: hyper-parameters overriding the defaults (see
            :data:`ALGORITHMS`); unknown keys raise ``ValueError``.

    Examples:
        >>> from torchrl_gofar.envs import get_task
        >>> from torchrl_gofar.networks import InputNormalizer
        >>> from torchrl_gofar.training import build_algorithm
        >>> task = get_task("FetchReach")
        >>> norms = (InputNormalizer(task.obs_dim), InputNormalizer(task.goal_dim))
        >>> algo = build_algorithm("gcsl", task, norms, {"hidden": [32]})
        >>> algo.relabel
        {'strategy': 'future', 'relabel_ratio': 1.0}
        >>> build_algorithm("ddpg", task, norms, {"hidden": [32]}).relabel["relabel_ratio"]
        0.2
    """
    resolved = resolve_params(name, task.name, params)
    algo = ALGORITHMS[name].builder(task, normalizers, resolved)
    algo._build_spec = (name, task, resolved)  # what materialize() builds again
    return algo


def display_name(name: str) -> str:
    """The table name of an algorithm (the paper's where it has one).

    >>> display_name("gofar_her"), display_name("my_method")
    ('GoFAR (HER)', 'my_method')
    """
    spec = ALGORITHMS.get(name)
    return spec.display if spec is not None else name
