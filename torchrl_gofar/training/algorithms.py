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

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.data import Bounded
from torchrl.objectives import LossModule

from torchrl_gofar.envs.registry import GoalTask
from torchrl_gofar.networks import (
    make_actor,
    make_qvalue,
    make_value,
    xavier_init_,
)
from torchrl_gofar.objectives import (
    ActionableModelLoss,
    GCSLLoss,
    GoalDiscriminatorLoss,
    GoalDiscriminatorReward,
    GoFARLoss,
    WGCSLLoss,
    gofar_variant,
    make_cql_loss,
    make_ddpg_her_loss,
    make_goal_discriminator,
    make_iql_loss,
)
from torchrl_gofar.training.defaults import algorithm_defaults
from torchrl_gofar.training.offline_algorithm import OfflineAlgorithm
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


def _init(params: Mapping[str, Any], *networks: nn.Module) -> None:
    # "xavier": the public code's weights_init_ (rl_modules/models.py) on every actor and
    # critic of every method; "default": torch's Kaiming-uniform
    if params.get("init", "default") == "xavier":
        for network in networks:
            xavier_init_(network)


def _build_gofar(task: GoalTask, norms, params: Mapping[str, Any]) -> OfflineAlgorithm:

    kwargs = {"divergence": params["divergence"], "relabel_ratio": params["relabel_ratio"]}
    if params["max_weight"] != "variant":
        kwargs["max_weight"] = params["max_weight"]
    variant = gofar_variant(params["variant"], **kwargs)
    actor, kw, dims = _nets(task, norms, params)
    value = make_value(*dims, **kw)
    _init(params, actor, value)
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

    actor, _, _ = _nets(task, norms, params, probabilistic=params["probabilistic"])
    _init(params, actor)
    return _assemble(params, GCSLLoss(actor), actor, targets=False)


def _build_wgcsl(task: GoalTask, norms, params: Mapping[str, Any]) -> OfflineAlgorithm:

    actor, kw, dims = _nets(task, norms, params)
    qvalue = make_qvalue(*dims, task.action_dim, **kw)
    _init(params, actor, qvalue)
    loss = WGCSLLoss(actor, qvalue, advantage=params["advantage"], max_weight=params["max_weight"])
    loss.make_value_estimator(gamma=params["gamma"])
    return _assemble(params, loss, actor, ("qvalue",))


def _build_am(task: GoalTask, norms, params: Mapping[str, Any]) -> OfflineAlgorithm:

    actor, kw, dims = _nets(task, norms, params)
    qvalue = make_qvalue(*dims, task.action_dim, **kw)
    _init(params, actor, qvalue)
    chaining = bool(params["goal_chaining"])
    chain_target = params.get("chain_target", "next_q")
    loss = ActionableModelLoss(
        actor,
        qvalue,
        num_random_actions=params["num_random_actions"],
        conservative_coeff=params["conservative_coeff"],
        goal_chaining=chaining,
        chain_target=chain_target,
    )
    loss.make_value_estimator(gamma=params["gamma"])
    # the public chaining shuffles the batch's own goals (plain "future" relabelling); the
    # paper's text draws random dataset goals for half of the relabelled rows
    relabel = relabel_options(
        params["relabel_ratio"], goal_chaining=chaining and chain_target != "public"
    )
    return _assemble(params, loss, actor, ("qvalue",), relabel=relabel)


def _build_ddpg(task: GoalTask, norms, params: Mapping[str, Any]) -> OfflineAlgorithm:

    actor, kw, dims = _nets(task, norms, params)
    qvalue = make_qvalue(*dims, task.action_dim, **kw)
    _init(params, actor, qvalue)
    loss = make_ddpg_her_loss(actor, qvalue, gamma=params["gamma"], action_l2=params["action_l2"])
    return _assemble(params, loss, actor, ("value",))


def _build_iql(task: GoalTask, norms, params: Mapping[str, Any]) -> OfflineAlgorithm:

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
# AM: ratio 1.0 on D'ClawTurn; goal chaining on everywhere, as in the public code (which
# produced the paper's numbers and has no switch); goal_chaining="paper" takes G.1's text,
# which says chaining was removed on the three tasks below
_AM_TASKS = {
    "*": {"relabel_ratio": 0.5, "goal_chaining": True},
    "DClawTurn": {"relabel_ratio": 1.0},
}
AM_UNCHAINED_IN_PAPER = ("FetchPush", "FetchPickAndPlace", "FetchSlide")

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
    if out.get("goal_chaining") == "paper":  # G.1's per-task choice, resolved here
        out["goal_chaining"] = task not in AM_UNCHAINED_IN_PAPER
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
    algo._build_spec = (name, task, resolved, build_algorithm)  # what materialize() builds again
    return algo


def display_name(name: str) -> str:
    """The table name of an algorithm (the paper's where it has one).

    >>> display_name("gofar_her"), display_name("my_method")
    ('GoFAR (HER)', 'my_method')
    """
    spec = ALGORITHMS.get(name)
    return spec.display if spec is not None else name
