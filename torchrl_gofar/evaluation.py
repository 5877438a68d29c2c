"""Evaluation with the paper's three metrics (tables 4-6).

For each episode:

* **discounted return** ``sum_t gamma^t (r_t + return_offset)``: with the
  {-1, 0} rewards of Fetch / HandReach the offset is 1, as in the public GoFAR
  code, so the return counts discounted steps spent at the goal; tasks with
  {0, 1} rewards use offset 0 (``GoalTask.return_offset`` documents it per task);
* **final distance** ``distance_fn(achieved_goal, desired_goal)`` after the
  last step (``||achieved - desired||`` for the distance-threshold tasks);
* **success** ``is_success`` after the last step.

Episodes run batched across ``num_envs`` copies; the policy acts
deterministically (``ExplorationType.DETERMINISTIC``).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_gofar.envs.registry import GoalTask, get_task, make_env

__all__ = ["EvaluationResult", "evaluate"]

#: the paper's three metrics (tables 4-6), in its order
METRICS = ("discounted_return", "final_distance", "success_rate")


@dataclass
class EvaluationResult:
    """Per-episode metrics and their mean / std over episodes."""

    discounted_return: Tensor
    final_distance: Tensor
    success: Tensor
    episode_length: Tensor
    task: str
    gamma: float
    seed: int
    extra: dict = field(default_factory=dict)

    @property
    def episodes(self) -> int:
        return int(self.success.numel())

    def summary(self) -> dict[str, float]:
        """``{metric: mean, metric_std: std}`` for the three paper metrics."""
        values = {
            "discounted_return": self.discounted_return,
            "final_distance": self.final_distance,
            "success_rate": self.success.to(torch.float64),
        }
        out: dict[str, float] = {}
        for name, v in values.items():
            v = v.to(torch.float64)
            out[name] = float(v.mean())
            out[f"{name}_std"] = float(v.std(unbiased=False)) if v.numel() > 1 else 0.0
        out["episodes"] = self.episodes
        return out

    def __str__(self) -> str:
        s = self.summary()
        cells = ", ".join(f"{m} {s[m]:.3f} ± {s[m + '_std']:.3f}" for m in METRICS)
        return f"{self.task} ({self.episodes} episodes, gamma={self.gamma}): {cells}"


def _task_of(env: EnvBase, task: str | GoalTask | None) -> GoalTask:
    if task is not None:
        return get_task(task)
    name = getattr(env, "goal_task_name", None)
    if name is None:
        raise ValueError(
            "Cannot tell which task this env runs: pass task=<name>, or build the env "
            "with torchrl_gofar.envs.make_env (which records it)."
        )
    return get_task(name)


@torch.no_grad()
def evaluate(
    policy: Callable[[TensorDictBase], TensorDictBase],
    env: str | EnvBase,
    *,
    episodes: int = 10,
    seed: int = 0,
    gamma: float = 0.98,
    num_envs: int = 2,
    max_steps: int | None = None,
    task: str | GoalTask | None = None,
    device: torch.device | str = "cpu",
    nonfinite_actions: str = "error",
    progress: bool = False,
    **env_kwargs,
) -> EvaluationResult:
    """Roll out ``policy`` and compute the paper's metrics.

    Args:
        policy: a TorchRL policy (e.g. a ``TensorDictModule`` writing
            ``"action"`` from ``observation`` and ``desired_goal``).
        env: a registered task name (a batched env with ``num_envs`` copies is
            built and closed here) or an env from
            :func:`~torchrl_gofar.envs.make_env` (used as is; its batch size
            sets the episodes per round).
        episodes: number of evaluation episodes (the paper's code uses 10).
        seed: round ``k`` of batched episodes seeds the env with ``seed + k``,
            so a given ``(seed, num_envs)`` reproduces the same episodes.
        gamma: discount of the return metric.
        num_envs: copies run side by side when ``env`` is a name.
        max_steps: episode length; defaults to the task's.
        task: the task, when ``env`` is an env not built by ``make_env``.
        device: device of the env built from a name.
        nonfinite_actions: ``"error"`` (default) raises ``ValueError`` when the
            policy emits a NaN / inf action (the metrics of such a rollout
            mean nothing: the simulator silently clips or propagates it),
            ``"warn"`` warns and evaluates anyway.
        progress: show a tqdm bar over the episodes.
        **env_kwargs: forwarded to ``make_env`` when ``env`` is a name.

    Returns:
        An :class:`EvaluationResult`; ``result.summary()`` gives means and
        stds of ``discounted_return``, ``final_distance`` and ``success_rate``.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be positive, got {episodes}.")
    if nonfinite_actions not in ("error", "warn"):
        raise ValueError(f"nonfinite_actions must be 'error' or 'warn', got {nonfinite_actions!r}.")
    if not 0 <= gamma <= 1:
        raise ValueError(f"gamma must lie in [0, 1], got {gamma}.")
    owns_env = isinstance(env, str)
    if owns_env:
        goal_task = get_task(env)
        env = make_env(goal_task, num_envs=min(num_envs, episodes), device=device, **env_kwargs)
    else:
        goal_task = _task_of(env, task)
    steps = max_steps or goal_task.max_steps
    copies = max(1, env.batch_size.numel())
    rounds = math.ceil(episodes / copies)

    returns, distances, successes, lengths = [], [], [], []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=episodes, desc=f"evaluate {goal_task.name}", unit="ep", leave=False)
    try:
        for k in range(rounds):
            env.set_seed(seed + k)
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                td = env.rollout(steps, policy, break_when_any_done=False, auto_reset=True)
            td = td.reshape(-1, td.shape[-1]) if td.ndim > 1 else td.unsqueeze(0)
            _check_actions(td.get("action"), nonfinite_actions)
            r, d, s, n = _episode_metrics(td, goal_task, gamma)
            returns.append(r)
            distances.append(d)
            successes.append(s)
            lengths.append(n)
            if bar is not None:
                bar.update(min(copies, episodes - k * copies))
    finally:
        if bar is not None:
            bar.close()
        if owns_env:
            threads = torch.get_num_threads()
            env.close()
            # TorchRL's batched envs raise torch's thread count on close (by their
            # worker count); a training loop evaluating every N updates would end
            # up oversubscribing the cores
            torch.set_num_threads(threads)
    return EvaluationResult(
        discounted_return=torch.cat(returns)[:episodes],
        final_distance=torch.cat(distances)[:episodes],
        success=torch.cat(successes)[:episodes],
        episode_length=torch.cat(lengths)[:episodes],
        task=goal_task.name,
        gamma=gamma,
        seed=seed,
    )


def _check_actions(action: torch.Tensor, mode: str) -> None:
    bad = ~torch.isfinite(action)
    if not bool(bad.any()):
        return
    steps = int(bad.reshape(-1, action.shape[-1]).any(-1).sum())
    message = (
        f"the policy produced non-finite (NaN / inf) actions in {steps} of "
        f"{action[..., 0].numel()} steps; its weights are probably NaN"
    )
    if mode == "error":
        raise ValueError(message + " (pass nonfinite_actions='warn' to evaluate anyway).")
    warnings.warn(message, RuntimeWarning, stacklevel=3)


def _episode_metrics(td: TensorDictBase, task: GoalTask, gamma: float):
    """Metrics of ``[E, T]`` rollouts, each cut at its first ``done``."""
    nxt = td.get("next")
    done = nxt.get("done").squeeze(-1)  # [E, T]
    num_steps = done.shape[-1]
    t = torch.arange(num_steps, device=done.device)
    # the first done step ends the episode; an env that never signals done
    # (shouldn't happen: tasks truncate) ends at the last step collected
    any_done = done.any(-1)
    last = torch.where(any_done, done.to(torch.int64).argmax(-1), num_steps - 1)
    valid = t[None] <= last[:, None]
    reward = nxt.get("reward").squeeze(-1).to(torch.float64)
    discount = gamma ** t.to(torch.float64)
    ret = ((reward + task.return_offset) * discount * valid).sum(-1)
    idx = last[:, None, None]
    ag = nxt.get("achieved_goal").gather(1, idx.expand(-1, 1, nxt.get("achieved_goal").shape[-1]))
    g = nxt.get("desired_goal").gather(1, idx.expand(-1, 1, nxt.get("desired_goal").shape[-1]))
    dist = task.distance_fn(ag.squeeze(1), g.squeeze(1)).to(torch.float64)
    success = nxt.get("is_success").squeeze(-1).gather(1, last[:, None]).squeeze(1)
    return ret.cpu(), dist.cpu(), success.cpu(), (last + 1).cpu()
