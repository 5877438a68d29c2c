"""Settings of the online DDPG+HER loop, and the schedule they give for a task.

:class:`DDPGHERSettings` groups the keyword arguments of
:func:`~torchrl_gofar.online.loop.train_ddpg_her` (same names, same defaults)
and :func:`make_schedule` checks them and turns them into cycle counts.

The defaults of :func:`~torchrl_gofar.online.loop.train_ddpg_her` are these
settings' defaults:

>>> import dataclasses, inspect
>>> from torchrl_gofar.online.loop import train_ddpg_her
>>> params = inspect.signature(train_ddpg_her).parameters
>>> fields = dataclasses.fields(DDPGHERSettings)
>>> [f.name for f in fields] == list(params)[1:]
True
>>> all(params[f.name].default == f.default for f in fields)
True
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from torchrl_gofar.envs.registry import GoalTask

__all__ = ["DDPGHERSettings", "Schedule", "make_schedule"]


@dataclass(frozen=True)
class DDPGHERSettings:
    """The settings of one DDPG+HER run; see :func:`~torchrl_gofar.online.loop.train_ddpg_her`."""

    total_steps: int | None = None
    epochs: int | None = None
    cycles_per_epoch: int = 50
    num_envs: int = 2
    batch_size: int = 256
    buffer_size: int = 1_000_000
    relabel_ratio: float = 0.8
    gamma: float = 0.98
    lr: float = 1e-3
    actor_lr: float | None = None
    tau: float = 0.05
    noise: float = 0.2
    random_eps: float = 0.3
    action_l2: float = 1.0
    updates_per_cycle: int = 40
    target_update_every: int | None = None
    hidden: Sequence[int] = (256, 256, 256)
    clip_target: bool = True
    eval_every: int | None = 5000
    eval_episodes: int = 10
    eval_seed: int | None = None
    seed: int = 0
    checkpoint_path: str | os.PathLike | None = None
    progress: bool = True
    max_minutes: float | None = None
    device: torch.device | str = "cpu"
    compile: bool = False
    precision: str = "fp32"
    collector: str = "auto"
    resume: bool = False
    state_every: int | None = None
    init_from: str | os.PathLike | None = None


@dataclass(frozen=True)
class Schedule:
    """How long a run lasts and when it evaluates, in cycles of ``steps_per_cycle`` env steps."""

    steps_per_cycle: int
    #: cycles to run; ``None``: until ``max_minutes`` runs out
    num_cycles: int | None
    #: evaluate every this many cycles; ``None``: only at the end
    eval_cycles: int | None
    #: seed of the evaluation episodes (the same at every evaluation)
    eval_seed: int
    #: save the resumable training state every this many cycles; ``None``: only at the end
    #: (when ``state_every`` is set), or never
    state_cycles: int | None = None


def make_schedule(task: GoalTask, settings: DDPGHERSettings) -> Schedule:
    """Check the settings' limits and turn them into a :class:`Schedule` for ``task``."""
    s = settings
    if s.total_steps is not None and s.epochs is not None:
        raise ValueError("give total_steps or epochs, not both.")
    if s.total_steps is None and s.epochs is None and s.max_minutes is None:
        raise ValueError("give total_steps, epochs or max_minutes.")
    if s.num_envs < 1 or s.updates_per_cycle < 0 or s.batch_size < 1:
        raise ValueError("num_envs and batch_size must be positive, updates_per_cycle >= 0.")
    if s.target_update_every is not None and s.target_update_every < 1:
        raise ValueError(f"target_update_every must be >= 1, got {s.target_update_every}.")
    if (s.resume or s.state_every) and s.checkpoint_path is None:
        raise ValueError(
            "resume and state_every need a checkpoint_path (the state lives beside it)."
        )
    if s.state_every is not None and s.state_every < 1:
        raise ValueError(
            f"state_every must be a positive number of env steps, got {s.state_every}."
        )
    steps_per_cycle = s.num_envs * task.max_steps
    if s.total_steps is not None:
        num_cycles = max(1, math.ceil(s.total_steps / steps_per_cycle))
    elif s.epochs is not None:
        num_cycles = s.epochs * s.cycles_per_epoch
    else:
        num_cycles = None
    eval_cycles = max(1, round(s.eval_every / steps_per_cycle)) if s.eval_every else None
    eval_seed = s.seed + 1_000_003 if s.eval_seed is None else s.eval_seed
    state_cycles = max(1, round(s.state_every / steps_per_cycle)) if s.state_every else None
    return Schedule(steps_per_cycle, num_cycles, eval_cycles, eval_seed, state_cycles)
