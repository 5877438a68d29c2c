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


def _numpy_order_square_sum(diff: Tensor) -> Tensor:
    """``sum(diff**2, -1)`` added in the order numpy's ``add.reduce`` uses.

    numpy sums short rows left to right and rows of 8-128 elements with eight
    interleaved accumulators (its pairwise summation); matching the order makes
    the float64 result bit-identical to ``np.linalg.norm(..., axis=-1) ** 2``'s
    argument.
    """
    sq = diff * diff
    n = sq.shape[-1]
    if n < 8:
        total = sq[..., 0]
        for i in range(1, n):
            total = total + sq[..., i]
        return total
    if n > 128:
        return sq.sum(-1)  # numpy splits recursively beyond 128: not matched
    acc = [sq[..., i] for i in range(8)]
    last = n - n % 8
    for i in range(8, last, 8):
        acc = [acc[j] + sq[..., i + j] for j in range(8)]
    total = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]))
    for i in range(last, n):
        total = total + sq[..., i]
    return total


def _square_bounds(threshold: float) -> tuple[float, float]:
    """Doubles ``(hi, lo)`` with ``sqrt(s) <= t  <=>  s <= hi`` and ``sqrt(s) < t  <=>  s < lo``.

    ``sqrt`` here is the correctly rounded float64 square root numpy uses. Torch's
    vectorised float64 ``sqrt`` is not always correctly rounded on some CPUs, so
    the goal functions compare squared distances with these exact bounds.
    """
    import math

    hi = threshold * threshold
    while math.sqrt(hi) > threshold:
        hi = math.nextafter(hi, -math.inf)
    while math.sqrt(math.nextafter(hi, math.inf)) <= threshold:
        hi = math.nextafter(hi, math.inf)
    lo = threshold * threshold
    while math.sqrt(lo) < threshold:
        lo = math.nextafter(lo, math.inf)
    while math.sqrt(math.nextafter(lo, -math.inf)) >= threshold:
        lo = math.nextafter(lo, -math.inf)
    return hi, lo


def threshold_goal_fns(threshold: float):
    """``(reward_fn, success_fn, distance_fn)`` of the distance-threshold family.

    Exactly gymnasium-robotics' Fetch / HandReach rules, including their
    asymmetry at the threshold: ``reward = -(d > threshold)`` (so ``d ==
    threshold`` earns 0) while ``is_success = d < threshold`` (so ``d ==
    threshold`` is not a success), with ``d = ||achieved - desired||_2`` over
    the last axis. On float64 inputs the decisions are bit-identical to the
    simulator's numpy computation, exactly-at-threshold pairs included: the
    squared distance is summed in numpy's order and compared, in float64, with
    squared bounds derived from the correctly rounded square root.
    """
    hi, lo = _square_bounds(float(threshold))

    def distance_fn(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
        return torch.linalg.vector_norm(achieved_goal - desired_goal, dim=-1)

    def _square(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
        return _numpy_order_square_sum(achieved_goal - desired_goal).to(torch.float64)

    def reward_fn(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
        return -(_square(achieved_goal, desired_goal) > hi).to(torch.float32)

    def success_fn(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
        return _square(achieved_goal, desired_goal) < lo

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
