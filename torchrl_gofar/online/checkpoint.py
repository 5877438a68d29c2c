"""Checkpoints of the online DDPG+HER trainer, and the policies loaded from them.

A checkpoint (format ``"torchrl_gofar.online_her"``, version 1) holds only
tensors and plain containers: the actor, normaliser and critic state dicts,
the run's ``config`` (:func:`training_config`) and an ``extra`` dict written
by the loop. :func:`load_her_policy` and :class:`HERPolicyFactory` turn one
into a TorchRL policy for :func:`~torchrl_gofar.data.collect` and
:func:`~torchrl_gofar.evaluation.evaluate`.

A run's *training state* (format ``"torchrl_gofar.online_her.state"``,
version 1; :func:`save_her_state` / :func:`load_her_state`, at
:func:`state_checkpoint_path`) is a second, larger file: networks with their
targets, Adam's moments, normaliser, the buffer's filled rows, every random
generator's state and the loop's counters and history, from which
``train_ddpg_her(..., resume=True)`` continues the run. Both load with
``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential

from torchrl_gofar._atomic import atomic_path
from torchrl_gofar.envs.registry import GoalTask
from torchrl_gofar.networks import GoalNormalizer, make_goal_actor_critic
from torchrl_gofar.online.config import DDPGHERSettings
from torchrl_gofar.online.policy import HERExploration, make_her_policy

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "HERPolicyFactory",
    "best_checkpoint_path",
    "load_her_checkpoint",
    "load_her_policy",
    "save_her_checkpoint",
    "training_config",
    "STATE_FORMAT",
    "STATE_VERSION",
    "load_her_state",
    "save_her_state",
    "state_checkpoint_path",
]

# a name written into and checked in every file (no class path: the files hold only
# tensors and plain data); it predates the torchrl_gofar.online package, files keep it
CHECKPOINT_FORMAT = "torchrl_gofar.online_her"
CHECKPOINT_VERSION = 1
#: the resumable training state (a separate file: it holds the replay buffer)
STATE_FORMAT = "torchrl_gofar.online_her.state"
STATE_VERSION = 1
#: config entries a resumed run may change (they do not change what is learned)
RESUMABLE_CHANGES = ("versions", "eval_episodes", "compile", "precision")


def training_config(
    task: GoalTask,
    settings: DDPGHERSettings,
    *,
    max_action: float,
    normalizer: GoalNormalizer,
    bounds: tuple[float, float] | None,
    buffer_size: int,
    eval_seed: int,
) -> dict[str, Any]:
    """The ``config`` a run saves in its checkpoints and history (plain values only).

    ``buffer_size`` is the buffer's actual capacity (whole episodes).
    """
    s = settings
    return {
        "task": task.name,
        "obs_dim": task.obs_dim,
        "goal_dim": task.goal_dim,
        "action_dim": task.action_dim,
        "max_action": max_action,
        "hidden": list(s.hidden),
        "clip_range": normalizer.clip_range,
        "clip_obs": normalizer.clip_obs,
        "gamma": s.gamma,
        "target_clamp": list(bounds) if bounds is not None else None,
        "batch_size": s.batch_size,
        "buffer_size": buffer_size,
        "relabel_ratio": s.relabel_ratio,
        "lr": s.lr,
        "actor_lr": s.actor_lr or s.lr,
        "tau": s.tau,
        "noise": s.noise,
        "random_eps": s.random_eps,
        "action_l2": s.action_l2,
        "updates_per_cycle": s.updates_per_cycle,
        "target_update_every": s.target_update_every or s.updates_per_cycle,
        "num_envs": s.num_envs,
        "seed": s.seed,
        "eval_seed": eval_seed,
        "eval_episodes": s.eval_episodes,
        "compile": bool(s.compile),
        "precision": s.precision,
        "versions": {"torch": str(torch.__version__), "torchrl": _version("torchrl")},
    }


def _version(name: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "unknown"


def best_checkpoint_path(path: str | os.PathLike) -> Path:
    """Where the best-so-far checkpoint of ``path`` goes: ``<stem>.best<suffix>``."""
    p = Path(path)
    return p.with_name(f"{p.stem}.best{p.suffix}")


def save_her_checkpoint(
    path: str | os.PathLike,
    *,
    actor: TensorDictModule,
    normalizer: GoalNormalizer,
    config: dict[str, Any],
    critic: TensorDictModule | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Save actor, normaliser (and critic) state with the config, atomically.

    The file holds only tensors and plain containers, so it loads with
    ``torch.load(weights_only=True)``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "config": dict(config),
        "actor": actor.module.state_dict(),
        "normalizer": normalizer.state_dict(),
        "critic": critic.module.state_dict() if critic is not None else None,
        "extra": dict(extra or {}),
    }
    with atomic_path(path) as tmp:  # a checkpoint is complete or absent
        torch.save(state, tmp)
    return path


def load_her_checkpoint(path: str | os.PathLike, *, map_location: Any = "cpu") -> dict[str, Any]:
    """The raw checkpoint dict (``config``, ``actor``, ``normalizer``, ``critic``, ``extra``)."""
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError) as err:
        raise ValueError(
            f"{path} is not a readable {CHECKPOINT_FORMAT} checkpoint: {err}"
        ) from None
    _check_format(state, path, CHECKPOINT_FORMAT, CHECKPOINT_VERSION, "checkpoint")
    return state


def _build_from_config(
    config: dict[str, Any],
) -> tuple[GoalNormalizer, TensorDictModule, TensorDictModule]:
    normalizer = GoalNormalizer(
        config["obs_dim"],
        config["goal_dim"],
        clip_range=config["clip_range"],
        clip_obs=config["clip_obs"],
    )
    actor, critic = make_goal_actor_critic(
        config["obs_dim"],
        config["goal_dim"],
        config["action_dim"],
        hidden=config["hidden"],
        max_action=config["max_action"],
    )
    return normalizer, actor, critic


def load_her_policy(
    path: str | os.PathLike,
    *,
    device: torch.device | str = "cpu",
    noise: float = 0.0,
    random_eps: float = 0.0,
    seed: int | None = None,
) -> TensorDictSequential:
    """A TorchRL policy (``observation, desired_goal -> action``) from a checkpoint.

    Deterministic by default. With ``noise`` / ``random_eps`` it appends a
    :class:`HERExploration` (seeded by ``seed``), active except under a
    deterministic exploration type, e.g. to collect noisier expert data with
    :func:`~torchrl_gofar.data.collect` while :func:`~torchrl_gofar.evaluation.evaluate`
    still sees the bare actor. For ``collect(..., num_workers > 0)`` pass a
    :class:`HERPolicyFactory` instead (it loads the checkpoint in each worker).
    """
    state = load_her_checkpoint(path)
    config = state["config"]
    normalizer, actor, _ = _build_from_config(config)
    normalizer.load_state_dict(state["normalizer"])
    actor.module.load_state_dict(state["actor"])
    exploration = None
    if noise > 0 or random_eps > 0:
        gen = torch.Generator().manual_seed(seed) if seed is not None else None
        exploration = HERExploration(
            noise, random_eps, max_action=config["max_action"], generator=gen
        )
    policy = make_her_policy(normalizer, actor, exploration).to(device)
    policy.eval()
    policy.requires_grad_(False)
    policy.her_config = config
    return policy


class HERPolicyFactory:
    """Picklable zero-argument factory of :func:`load_her_policy` for :func:`~torchrl_gofar.data.collect` workers."""

    factory = True  # collect() calls factories in each worker

    def __init__(self, path: str | os.PathLike, **kwargs: Any) -> None:
        self.path = str(path)
        self.kwargs = kwargs

    def __call__(self) -> TensorDictSequential:
        return load_her_policy(self.path, **self.kwargs)

    def __repr__(self) -> str:
        args = "".join(f", {k}={v!r}" for k, v in self.kwargs.items())
        return f"DDPG+HER expert ({self.path}{args})"


def state_checkpoint_path(path: str | os.PathLike) -> Path:
    """Where the resumable training state of ``path`` goes: ``<stem>.state<suffix>``."""
    p = Path(path)
    return p.with_name(f"{p.stem}.state{p.suffix}")


def save_her_state(path: str | os.PathLike, state: dict[str, Any]) -> Path:
    """Write a training state (plain containers of tensors and numbers) atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        torch.save({"format": STATE_FORMAT, "version": STATE_VERSION, **state}, tmp)
    return path


def load_her_state(path: str | os.PathLike, config: dict[str, Any]) -> dict[str, Any]:
    """Read a training state and check that it belongs to a run of ``config``.

    Raises ``ValueError`` for another file, another version, or a run whose
    config differs (beyond :data:`RESUMABLE_CHANGES`), naming the differences.
    """
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ValueError(f"{path} is not a readable {STATE_FORMAT} file: {first}") from None
    _check_format(state, path, STATE_FORMAT, STATE_VERSION, "training state")
    saved = state["config"]
    diff = {
        k: (saved.get(k), config.get(k))
        for k in sorted(set(saved) | set(config))
        if k not in RESUMABLE_CHANGES and saved.get(k) != config.get(k)
    }
    if diff:
        shown = ", ".join(f"{k}: saved {a!r}, now {b!r}" for k, (a, b) in diff.items())
        raise ValueError(f"{path} is the state of another run ({shown}); resume with its settings.")
    return state


def _check_format(state: Any, path: Any, fmt: str, version: int, what: str) -> None:
    """Refuse a file that is not ``fmt`` at ``version`` (one clear error naming both)."""
    if not isinstance(state, dict) or state.get("format") != fmt:
        raise ValueError(f"{path} is not a {fmt} {what}.")
    if state.get("version") != version:
        raise ValueError(
            f"{path}: {what} version {state.get('version')} is not supported "
            f"(this package reads version {version})."
        )
