"""The goal-space view of a dataset: a planner's MDP over achieved-goal sequences (appendix G.4).

The high-level planner of G.4, ``pi_high(g_next | g_current, g_final)``, is
GoFAR trained on "the offline data's achieved-goal sequences". This module
turns any :class:`~torchrl_gofar.data.EpisodicDataset` into that MDP, so the
planner is trained by the ordinary losses and relabeler (no copy of either):

=================================  ==========================================
planner transition at row ``t``    from the source episode (length ``L``)
=================================  ==========================================
``observation``, ``achieved_goal``  ``g_t`` (the achieved goal at step ``t``)
``action``                          ``clip((g_{t'} - g_t) / scale, -1, 1)``,
                                    ``t' = min(t + k, L)``
``next`` observation / achieved     ``g_{t'}`` (``k`` steps later, the
                                    episode's last achieved goal at the end)
``desired_goal`` (both)             the source row's desired goal
``next`` reward / is_success        the task's ``reward_fn`` / ``success_fn``
                                    of ``(g_{t'}, desired_goal)``
=================================  ==========================================

Episodes, steps and done flags are the source's, so hindsight relabeling
("future" goals: later achieved goals of the same episode) and GoFAR's
initial-state term work unchanged. The action is the subgoal's offset from
the current goal in units of ``scale`` (per goal dimension), because the
library's actors are bounded in ``[-1, 1]``: a planner's subgoal is
``g + scale * pi_high(g, g_final)``. ``scale`` defaults to the largest
``|g_{t'} - g_t|`` per dimension in the data (the 99.9th percentile, so a few
outliers do not shrink every other offset to nothing), and offsets beyond it
are clipped.

    >>> import torch
    >>> from torchrl_gofar.data import EpisodicDataset
    >>> from torchrl_gofar.data.goal_space import goal_space_view
    >>> from torchrl_gofar.envs import get_task
    >>> T = get_task("FetchPush").max_steps
    >>> ag = torch.linspace(0, 1, T + 1)[:, None].expand(T + 1, 3).contiguous()
    >>> data = EpisodicDataset.from_transitions(
    ...     observation=torch.zeros(T, 25), next_observation=torch.zeros(T, 25),
    ...     achieved_goal=ag[:-1], next_achieved_goal=ag[1:],
    ...     desired_goal=torch.ones(T, 3), action=torch.zeros(T, 4),
    ...     episode_length=[T], task="FetchPush")
    >>> view = goal_space_view(data, k=5)
    >>> view.dataset.task.name, view.dataset.obs_dim, view.dataset.action_dim
    ('FetchPush@goals', 3, 3)
    >>> round(float(view.dataset.data["next", "achieved_goal"][0, 0]), 3)  # g_5
    0.1
    >>> bool(torch.allclose(view.subgoal(view.dataset.data["observation"], view.dataset.data["action"]),
    ...                     view.dataset.data["next", "achieved_goal"], atol=1e-6))
    True
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import Tensor

from torchrl_gofar.data.dataset import DatasetError, EpisodicDataset
from torchrl_gofar.envs.registry import GoalTask, get_task, register_task

__all__ = ["GoalSpaceView", "goal_space_task", "goal_space_view"]

_QUANTILE = 0.999
_MIN_SCALE = 1e-6


def _no_simulator(**kwargs):
    raise NotImplementedError(
        "a goal-space planner task has no simulator: run its planner through "
        "torchrl_gofar.planning.HierarchicalPolicy on the original task's env."
    )


def goal_space_task(task: str | GoalTask) -> GoalTask:
    """Register (or return) the planner task of ``task``: ``"<name>@goals"``.

    Its observation and action are goal-sized; reward, success and distance
    are ``task``'s own (a planner transition is rewarded by where its subgoal
    lies). It has no simulator.
    """
    base = get_task(task)
    name = f"{base.name}@goals"
    try:
        return get_task(name)
    except ValueError:
        pass
    # same goal functions and horizon as the source; goal-sized state and action
    return register_task(
        replace(
            base,
            name=name,
            make=_no_simulator,
            obs_dim=base.goal_dim,
            action_dim=base.goal_dim,
            source=f"goal-space view of {base.name} (torchrl_gofar.data.goal_space)",
            notes="state: current achieved goal; action: scaled offset of the next subgoal.",
            tags=(*base.tags, "goal-space"),
        )
    )


@dataclass
class GoalSpaceView:
    """A goal-space dataset plus what maps its actions back to subgoals."""

    #: the planner's transitions (task ``"<task>@goals"``)
    dataset: object
    #: steps between a goal and its subgoal in the source episodes
    k: int
    #: per-dimension offset units: ``subgoal = goal + scale * action``
    scale: Tensor
    #: the source dataset's task name
    source_task: str

    def subgoal(self, goal: Tensor, action: Tensor) -> Tensor:
        """The subgoal an action in ``[-1, 1]`` stands for."""
        return goal + self.scale.to(goal) * action


def goal_space_view(dataset, k: int = 5, *, scale: Tensor | float | None = None) -> GoalSpaceView:
    """The goal-space planner dataset of ``dataset`` (see the module docstring).

    Args:
        dataset: an :class:`~torchrl_gofar.data.EpisodicDataset` whose task is
            registered here (its goal functions score the subgoals).
        k: steps from a goal to its subgoal (``>= 1``).
        scale: offset units per goal dimension (a number or a ``[goal_dim]``
            tensor); default: the 99.9th percentile of ``|g_{t+k} - g_t|`` in
            the data, per dimension.

    Returns:
        A :class:`GoalSpaceView`; ``view.dataset`` has as many rows as
        ``dataset`` (rows ``t > L - k`` of an episode all aim at its last
        achieved goal).
    """
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"k must be a positive integer, got {k!r}.")
    if dataset.task is None:
        raise DatasetError(
            f"the dataset's task {dataset.task_name!r} is not registered here; its goal "
            "functions are needed to score subgoals."
        )
    data = dataset.data
    ag = data.get("achieved_goal").to(torch.float32)
    next_ag = data.get(("next", "achieved_goal")).to(torch.float32)
    start = dataset.episode_start.to(ag.device)
    length = dataset.episode_length.to(ag.device)
    # row -> its episode's first row and length, without a loop over episodes
    episode = torch.repeat_interleave(torch.arange(len(start), device=ag.device), length)
    row = torch.arange(ag.shape[0], device=ag.device)
    offset = row - start[episode]
    # g_{t+k} is next_achieved_goal of row t+k-1, clamped to the episode's last row
    ahead = start[episode] + torch.minimum(offset + k, length[episode]) - 1
    target = next_ag[ahead]
    delta = target - ag
    if scale is None:
        sample = delta.abs()
        if sample.shape[0] > 1_000_000:  # torch.quantile's input limit
            pick = torch.randperm(sample.shape[0], generator=torch.Generator().manual_seed(0))
            sample = sample[pick[:1_000_000]]
        units = torch.quantile(sample, _QUANTILE, dim=0)
    else:
        units = torch.as_tensor(scale, dtype=torch.float32).expand(ag.shape[-1]).clone()
        if not bool(torch.isfinite(units).all()) or bool((units <= 0).any()):
            raise ValueError(f"scale must be positive and finite, got {scale!r}.")
    units = units.clamp_min(_MIN_SCALE)
    action = (delta / units).clamp(-1.0, 1.0)
    target = ag + action * units  # the clipped offset is what the planner can say
    task = goal_space_task(dataset.task)
    view = EpisodicDataset.from_transitions(
        observation=ag,
        next_observation=target,
        achieved_goal=ag,
        next_achieved_goal=target,
        desired_goal=data.get("desired_goal"),
        action=action,
        episode_length=length.cpu(),
        task=task,
        terminated=data.get(("next", "terminated")).reshape(-1),
        metadata={
            "policy": "goal-space view",
            "source_task": dataset.task_name,
            "source_checksum": dataset.checksum,
            "k": k,
            "scale": units.tolist(),
        },
    )
    return GoalSpaceView(dataset=view, k=k, scale=units.cpu(), source_task=dataset.task_name)
