"""One collection shard: the policy a spec names, its seeded episodes, the shard file.

:func:`_collect_shard` is the unit of work of :func:`~torchrl_gofar.data.collection.collect`:
the local process pool runs it in its workers and the Ray backend
(:mod:`~torchrl_gofar.data.ray_collect`) in its tasks, so that both give the same
episodes. Shard ``k`` seeds its environment and its policy with
``seed * 100003 + k``; its episodes are written atomically (a shard file is
complete or absent).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.envs import GymWrapper

from torchrl_gofar._atomic import atomic_path, write_failure_hint
from torchrl_gofar.data.experts.base import RandomPolicy, _Expert, scripted_expert
from torchrl_gofar.envs import get_task, make_env

__all__ = ["PolicySpec", "expert_noise", "make_policy"]

PolicySpec = str | Callable[[TensorDictBase], TensorDictBase]


def expert_noise(spec: str) -> float | None:
    """The action-noise std of an expert spec (``"expert"``: 0, ``"expert:noise=0.2"``:
    0.2), or ``None`` if ``spec`` names no scripted expert.

    >>> expert_noise("expert"), expert_noise("expert:noise=0.2"), expert_noise("random")
    (0.0, 0.2, None)
    """
    if spec == "expert":
        return 0.0
    name, sep, option = spec.partition(":")
    key, eq, value = option.partition("=")
    if name != "expert" or not sep or key != "noise" or not eq:
        return None
    try:
        noise = float(value)
    except ValueError:
        return None
    return noise if noise >= 0 and noise == noise else None


def make_policy(spec: PolicySpec, task: str, seed: int):
    """Resolve a policy spec: ``"random"``, ``"expert"`` (the task's scripted
    expert), ``"expert:noise=SIGMA"`` (the same with Gaussian action noise of std SIGMA,
    seeded by ``seed``), a zero-argument factory marked with ``factory=True`` attribute,
    or a policy callable used as is."""
    if isinstance(spec, str):
        if spec == "random":
            return RandomPolicy(
                get_task(task).action_dim, generator=torch.Generator().manual_seed(seed)
            )
        noise = expert_noise(spec)
        if noise is not None:
            return scripted_expert(task, noise=noise, seed=seed)
        raise ValueError(
            f"Unknown policy {spec!r}: use 'random', 'expert', 'expert:noise=SIGMA' or a "
            "policy object."
        )
    if getattr(spec, "factory", False):
        return spec()
    return spec


def _shard_seed(seed: int, shard: int) -> int:
    return seed * 100003 + shard


def _torchrl_episode(env, actor, steps: int) -> dict[str, Tensor]:
    """One episode through TorchRL's ``env.rollout`` (any env, any TensorDict policy)."""
    td = env.rollout(steps, actor, break_when_any_done=True)
    nxt = td.get("next")
    return {
        "obs": torch.cat([td["observation"], nxt["observation"][-1:]]),
        "ag": torch.cat([td["achieved_goal"], nxt["achieved_goal"][-1:]]),
        "g": td["desired_goal"],
        "actions": td["action"],
        "reward": nxt["reward"].reshape(-1),
        "is_success": nxt["is_success"].reshape(-1),
        "terminated": nxt["terminated"].reshape(-1),
    }


def _direct_gym(env, actor):
    """The bare gymnasium env under ``env`` when an episode may bypass TorchRL, else ``None``.

    TorchRL's per-step TensorDict work costs about as much as the simulator
    (measured on FetchSlide under load: 4.9 ms per step through ``env.rollout``,
    2.7 ms for the bare env). For a plain ``GymWrapper`` (no TorchRL
    transforms) of a Dict-observation goal env and a scripted or random policy
    (plain-tensor :meth:`~torchrl_gofar.data.experts.base._Expert.action`),
    :func:`_gym_episode` makes the same calls on the simulator with the same
    values, so a shard is bit for bit what ``env.rollout`` records
    (``tests/test_collect.py``).
    """
    if type(env) is not GymWrapper or not isinstance(actor, _Expert):
        return None
    gym_env = env._env
    keys = getattr(gym_env.observation_space, "spaces", {})
    if not {"observation", "achieved_goal", "desired_goal"} <= set(keys):
        return None
    return gym_env


def _gym_episode(gym_env, actor, steps: int) -> dict[str, Tensor]:
    """One episode on the bare gymnasium env: what :func:`_torchrl_episode` records, faster.

    As ``env.rollout(steps, actor, break_when_any_done=True)``: an unseeded
    reset, the policy on the float32 observation and goal, the float32 action
    as numpy, the reward summed onto 0 (TorchRL's frame-skip sum, which turns
    the simulator's ``-0.0`` into ``+0.0``) as float32, ``info["is_success"]``
    as the success flag, and a stop after the step that terminates or truncates.
    """
    obs, _ = gym_env.reset()
    observations, goals_achieved, goals = [obs["observation"]], [obs["achieved_goal"]], []
    actions, rewards, successes, terminals = [], [], [], []
    for _ in range(steps):
        goals.append(obs["desired_goal"])
        action = actor.action(torch.from_numpy(obs["observation"]), torch.from_numpy(goals[-1]))
        actions.append(action)
        obs, reward, terminated, truncated, info = gym_env.step(action.numpy())
        observations.append(obs["observation"])
        goals_achieved.append(obs["achieved_goal"])
        rewards.append(0 + reward)  # as GymLikeEnv sums it: 0 + (-0.0) is +0.0, bit for bit
        successes.append(bool(info.get("is_success", False)) if isinstance(info, dict) else False)
        terminals.append(bool(terminated))
        if terminated or truncated:
            break
    return {
        "obs": torch.from_numpy(np.stack(observations)),
        "ag": torch.from_numpy(np.stack(goals_achieved)),
        "g": torch.from_numpy(np.stack(goals)),
        "actions": torch.stack(actions),
        "reward": torch.tensor(rewards, dtype=torch.float32),
        "is_success": torch.tensor(successes, dtype=torch.bool),
        "terminated": torch.tensor(terminals, dtype=torch.bool),
    }


def _collect_shard(
    task: str,
    policy: PolicySpec,
    seed: int,
    shard: int,
    episodes: int,
    out: str,
    direct: bool = True,
):
    """Worker: roll out ``episodes`` episodes and save them to ``out`` atomically.

    ``direct=False`` keeps every episode on TorchRL's ``env.rollout`` (the
    reference :func:`_gym_episode` is tested against).
    """
    torch.set_num_threads(1)
    shard_seed = _shard_seed(seed, shard)
    torch.manual_seed(shard_seed)
    env = make_env(task, seed=shard_seed)
    actor = make_policy(policy, task, shard_seed)
    steps = get_task(task).max_steps
    gym_env = _direct_gym(env, actor) if direct else None
    records = []
    with torch.no_grad():
        for _ in range(episodes):
            if gym_env is not None:
                records.append(_gym_episode(gym_env, actor, steps))
            else:
                records.append(_torchrl_episode(env, actor, steps))
    env.close()
    try:
        with atomic_path(out) as tmp:  # a shard file is complete or absent
            torch.save(records, tmp)
    except (OSError, RuntimeError) as err:  # a full disk or a file-size limit: either
        raise OSError(
            f"could not write the shard {out} ({err}); {write_failure_hint(err)}"
        ) from None
    return shard, sum(int(r["actions"].shape[0]) for r in records)
