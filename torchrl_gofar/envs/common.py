"""Pieces shared by the task backends: goal functions, info reader, contract check."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.data import Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.gym_like import BaseInfoDictReader
from torchrl.envs.utils import check_env_specs

__all__ = [
    "GOAL_KEYS",
    "SuccessInfoReader",
    "check_goal_env",
    "threshold_goal_fns",
]

#: keys every task writes at the root and under "next".
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")
#: keys every task writes under "next" only, with their dtype (all shaped [1]).
NEXT_FLAGS = {
    "reward": torch.float32,
    "done": torch.bool,
    "terminated": torch.bool,
    "truncated": torch.bool,
    "is_success": torch.bool,
}


def threshold_goal_fns(threshold: float):
    """``(reward_fn, success_fn, distance_fn)`` of the distance-threshold family.

    Exactly gymnasium-robotics' Fetch / HandReach rules, including their
    asymmetry at the threshold: ``reward = -(d > threshold)`` (so ``d ==
    threshold`` earns 0) while ``is_success = d < threshold`` (so ``d ==
    threshold`` is not a success), with ``d = ||achieved - desired||_2`` over
    the last axis.
    """

    def distance_fn(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
        return torch.linalg.vector_norm(achieved_goal - desired_goal, dim=-1)

    def reward_fn(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
        d = distance_fn(achieved_goal, desired_goal)
        return -(d > threshold).to(torch.float32)

    def success_fn(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
        return distance_fn(achieved_goal, desired_goal) < threshold

    return reward_fn, success_fn, distance_fn


class SuccessInfoReader(BaseInfoDictReader):
    """Reads gymnasium's ``info["is_success"]`` as a ``[1]`` bool entry.

    TorchRL's default reader writes it as a float scalar; the task contract
    wants it shaped like ``done``.
    """

    def __init__(self, info_key: str = "is_success", out_key: str = "is_success") -> None:
        self.info_key = info_key
        self.out_key = out_key
        self._spec = Composite({out_key: Unbounded(shape=(1,), dtype=torch.bool)}, shape=())

    def __call__(self, info_dict: dict[str, Any], tensordict: TensorDictBase) -> TensorDictBase:
        value = info_dict.get(self.info_key, False) if isinstance(info_dict, dict) else False
        tensordict.set(self.out_key, torch.tensor([bool(value)]))
        return tensordict

    @property
    def info_spec(self) -> Composite:
        return self._spec


def check_goal_env(env: EnvBase, task, *, steps: int = 5) -> TensorDictBase:
    """Assert that ``env`` honours the goal-conditioned key contract of ``task``.

    Runs TorchRL's ``check_env_specs`` plus key / shape / dtype checks on a
    short random rollout, and returns the rollout.
    """
    check_env_specs(env)
    batch = tuple(env.batch_size)
    td = env.rollout(steps, break_when_any_done=False)
    dims = {
        "observation": task.obs_dim,
        "achieved_goal": task.goal_dim,
        "desired_goal": task.goal_dim,
    }
    for key, dim in dims.items():
        for full in (key, ("next", key)):
            value = td.get(full)
            assert value.shape == (*batch, steps, dim), (full, value.shape)
            assert value.dtype == torch.float32, (full, value.dtype)
    action = td.get("action")
    assert action.shape == (*batch, steps, task.action_dim), action.shape
    assert action.dtype == torch.float32
    for key, dtype in NEXT_FLAGS.items():
        value = td.get(("next", key))
        assert value.shape == (*batch, steps, 1), (key, value.shape)
        assert value.dtype == dtype, (key, value.dtype)
    return td
