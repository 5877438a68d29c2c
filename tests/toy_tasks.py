"""A simulator-free goal task for data-layer tests (reward: within 0.5 of the goal)."""

from __future__ import annotations

import contextlib

import torch

from torchrl_gofar.envs.registry import GoalTask, register_task, unregister_task


def _distance(ag, g):
    return torch.linalg.norm(ag - g, dim=-1)


def _reward(ag, g):
    return -(_distance(ag, g) > 0.5).to(torch.float32)


def _success(ag, g):
    return _distance(ag, g) <= 0.5


def _no_simulator(**kwargs):
    raise NotImplementedError("a test task has no simulator")


def toy_task(name: str, obs: int, goal: int, act: int, steps: int) -> GoalTask:
    return GoalTask(
        name=name,
        make=_no_simulator,
        obs_dim=obs,
        goal_dim=goal,
        action_dim=act,
        max_steps=steps,
        reward_fn=_reward,
        success_fn=_success,
        distance_fn=_distance,
    )


@contextlib.contextmanager
def registered(task: GoalTask):
    """Register ``task`` for the duration of a ``with`` block (or a fixture)."""
    register_task(task, overwrite=True)
    try:
        yield task
    finally:
        unregister_task(task.name)
