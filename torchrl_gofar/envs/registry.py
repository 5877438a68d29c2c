"""The task registry: one uniform goal-conditioned interface over every backend.

Every task returns a TorchRL env whose tensordicts carry (all float32 unless
stated, ``[*batch, dim]``)::

    observation, achieved_goal, desired_goal, action
    next: observation, achieved_goal, desired_goal,
          reward [1], done [1] bool, terminated [1] bool, truncated [1] bool,
          is_success [1] bool

and a vectorised torch ``reward_fn(achieved_goal, desired_goal)`` and
``success_fn(achieved_goal, desired_goal)`` equal to the simulator's own, so
that relabeling can recompute rewards for millions of samples at once. The
reward of a step is ``reward_fn(next achieved_goal, desired_goal)`` (as
gymnasium-robotics computes it).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import torch
from torch import Tensor
from torchrl.envs import EnvBase, ParallelEnv, SerialEnv

__all__ = [
    "GoalTask",
    "available_tasks",
    "get_task",
    "make_env",
    "register_resolver",
    "register_task",
    "unregister_task",
]

GoalFn = Callable[[Tensor, Tensor], Tensor]


@dataclass(frozen=True)
class GoalTask:
    """A registered goal-conditioned task.

    Attributes:
        name: registry name, e.g. ``"FetchReach"``.
        make: ``make(*, seed=None, device="cpu", **kwargs) -> EnvBase`` building
            one (unbatched) env that honours the key contract of this module.
            Heavy simulator imports happen inside it.
        obs_dim, goal_dim, action_dim: sizes of ``observation``, the goals
            and ``action`` (actions are bounded in ``[-1, 1]``).
        max_steps: episode length (the env truncates there).
        reward_fn: ``(achieved_goal, desired_goal) -> reward`` (``[...]``),
            vectorised, equal to the simulator's reward.
        success_fn: ``(achieved_goal, desired_goal) -> bool`` (``[...]``),
            equal to the simulator's success signal.
        distance_fn: ``(achieved_goal, desired_goal) -> float`` (``[...]``),
            the "final distance" metric of the paper's table 5.
        return_offset: the discounted-return metric is
            ``sum_t gamma^t (r_t + return_offset)``: 1 for {-1, 0} rewards
            (the public GoFAR code), 0 for {0, 1} rewards.
        source: where the simulation comes from (package, version, env id).
        notes: differences from the paper's version of the task.
    """

    name: str
    make: Callable[..., EnvBase]
    obs_dim: int
    goal_dim: int
    action_dim: int
    max_steps: int
    reward_fn: GoalFn
    success_fn: GoalFn
    distance_fn: GoalFn
    return_offset: float = 1.0
    source: str = ""
    notes: str = ""
    tags: tuple[str, ...] = field(default=())


_TASKS: dict[str, GoalTask] = {}
#: ``resolve(name) -> GoalTask | None`` for names not registered (yet), tried in order;
#: a task family adds one, so that the registry imports none of the tasks
_RESOLVERS: list[Callable[[str], GoalTask | None]] = []


def register_task(task: GoalTask, *, overwrite: bool = False) -> GoalTask:
    """Add a task to the registry (names are case-sensitive)."""
    if task.name in _TASKS and not overwrite:
        raise ValueError(f"A task named {task.name!r} is already registered.")
    _TASKS[task.name] = task
    return task


def register_resolver(
    resolve: Callable[[str], GoalTask | None],
) -> Callable[[str], GoalTask | None]:
    """Let :func:`get_task` build a task from a name that is not registered.

    ``resolve(name)`` registers and returns the task the name describes, or
    returns ``None`` for a name it does not know (the next resolver is tried);
    it may raise ``ValueError`` for a malformed name of its own family. The
    Fetch variants (:mod:`torchrl_gofar.envs.fetch_variants`) add one, so that
    worker processes and configs can name variants directly.
    """
    _RESOLVERS.append(resolve)
    return resolve


def unregister_task(name: str) -> GoalTask | None:
    """Remove a task from the registry (e.g. a test's toy task); returns it, or None."""
    return _TASKS.pop(name, None)


def available_tasks() -> list[str]:
    """Names of all registered tasks, sorted."""
    return sorted(_TASKS)


def get_task(name: str | GoalTask) -> GoalTask:
    """Look a task up by name; unknown names list the valid ones.

    A name that a resolver (:func:`register_resolver`) understands, such as
    the Fetch variant name ``"FetchPush[goal_radius=0-0.1]"``
    (:func:`~torchrl_gofar.envs.fetch_variants.fetch_variant`), is registered
    on first use.
    """
    if isinstance(name, GoalTask):
        return name
    try:
        return _TASKS[name]
    except KeyError:
        for resolve in _RESOLVERS:
            task = resolve(name)
            if task is not None:
                return task
        lowered = {k.lower(): k for k in _TASKS}
        hint = f" Did you mean {lowered[name.lower()]!r}?" if name.lower() in lowered else ""
        raise ValueError(
            f"Unknown task {name!r}.{hint} Valid tasks: {', '.join(available_tasks())}."
        ) from None


def make_env(
    name: str | GoalTask,
    *,
    num_envs: int = 1,
    seed: int | None = None,
    device: torch.device | str = "cpu",
    parallel: bool = False,
    **kwargs,
) -> EnvBase:
    """Build a task's TorchRL env.

    Args:
        name: a registered task name (see :func:`available_tasks`).
        num_envs: number of copies. ``1`` returns the plain env; more return a
            batched env (batch size ``[num_envs]``).
        seed: seeds the env (the copies of a batched env get distinct seeds
            derived from it by TorchRL's seed chaining); ``None`` leaves it
            unseeded.
        device: device of the returned tensordicts.
        parallel: run copies in worker processes (:class:`~torchrl.envs.ParallelEnv`)
            instead of in this process (:class:`~torchrl.envs.SerialEnv`, the
            default: faster on 2 CPU cores for these simulators, see
            ``docs/environments.md``).
        **kwargs: forwarded to the task's builder.
    """
    task = get_task(name)
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}.")
    factory = partial(task.make, device=device, **kwargs)
    if num_envs == 1:
        env = factory()
    else:
        batched = ParallelEnv if parallel else SerialEnv
        env = batched(num_envs, factory, device=device)
    if seed is not None:
        env.set_seed(seed)
    # lets evaluate() and data tools find the task's goal functions
    env.goal_task_name = task.name
    return env
