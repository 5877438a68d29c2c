"""Exploration rollouts of the online DDPG+HER trainer: one full episode per env per call.

Two collectors give the same ``[num_envs, T]`` TensorDict (the keys and
dtypes of :func:`~torchrl_gofar.envs.make_env`'s rollouts that
:class:`~torchrl_gofar.online.EpisodeReplayBuffer` stores):

* :class:`GymGoalCollector` (``collector="gym"``), for the tasks whose env is a
  TorchRL :class:`~torchrl.envs.GymWrapper` of a gymnasium goal env (the
  gymnasium-robotics tasks and their Fetch variants): it steps the wrapped
  gymnasium envs itself, ``num_envs`` of them per batched policy call, writing
  into preallocated numpy arrays, so that a step costs the simulator plus
  ``1 / num_envs`` of a policy call and none of TorchRL's per-step TensorDict
  bookkeeping (``docs/online_her.md``, "Where the time goes"). Each env is
  reset once per episode (``env.rollout`` also resets after the last step),
  and its random state (gymnasium's ``np_random``) is part of
  :meth:`~GymGoalCollector.state_dict`, so a resumed run draws the same
  episodes.
* :class:`TorchRLCollector` (``collector="torchrl"``), for every task:
  ``env.rollout(T, policy)`` on ``make_env(task, num_envs=...)``.

``collector="auto"`` (the default) takes the gymnasium one where the task
allows it. :func:`make_collector` builds either.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictSequential
from torch import Tensor
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_gofar.envs.registry import GoalTask, make_env

__all__ = ["COLLECTORS", "GymGoalCollector", "TorchRLCollector", "make_collector"]

COLLECTORS = ("auto", "gym", "torchrl")
_GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")

#: ``act(observation [N, obs_dim], desired_goal [N, goal_dim]) -> action [N, action_dim]``
ActFn = Callable[[Tensor, Tensor], Tensor]


def _gym_env_of(env: EnvBase) -> Any | None:
    """The gymnasium env inside a TorchRL ``GymWrapper`` with a goal Dict observation, else None."""
    from torchrl.envs import GymWrapper

    if not isinstance(env, GymWrapper):
        return None
    gym_env = getattr(env, "_env", None)
    spaces = getattr(getattr(gym_env, "observation_space", None), "spaces", None)
    if spaces is None or not all(k in spaces for k in _GOAL_KEYS):
        return None
    return gym_env


class GymGoalCollector:
    """Steps ``num_envs`` gymnasium goal envs in lockstep with one batched policy call per step.

    Args:
        task: a task whose ``make()`` returns a TorchRL ``GymWrapper`` of a
            gymnasium goal env (Dict observation with ``observation`` /
            ``achieved_goal`` / ``desired_goal``), else ``ValueError``.
        num_envs: envs stepped per policy call (episodes per :meth:`rollout`).
        seed: env ``k`` is reset with a seed derived from ``(seed, k)`` at its
            first episode; later episodes continue its ``np_random``.
        act: the exploration policy on tensors (see ``ActFn``).
    """

    kind = "gym"

    def __init__(self, task: GoalTask, num_envs: int, seed: int, act: ActFn) -> None:
        self.task = task
        self.num_envs = int(num_envs)
        self.act = act
        self.wrappers = [task.make() for _ in range(self.num_envs)]
        self.envs = [_gym_env_of(w) for w in self.wrappers]
        if any(e is None for e in self.envs):
            self.close()
            raise ValueError(
                f"{task.name}'s env is not a TorchRL GymWrapper of a gymnasium goal env; "
                "use collector='torchrl'."
            )
        seeds = np.random.SeedSequence([int(seed), 0x4E5]).generate_state(self.num_envs)
        self.seeds = [int(s) for s in seeds]
        self.seeded = False  # the first reset of every env takes its seed

    def rollout(self) -> TensorDictBase:
        """One full exploration episode in each env, as a ``[num_envs, T]`` TensorDict."""
        t_max, n, task = self.task.max_steps, self.num_envs, self.task
        dims = {"observation": task.obs_dim, "achieved_goal": task.goal_dim}
        dims["desired_goal"] = task.goal_dim
        arrays = {k: np.empty((n, t_max + 1, d), dtype=np.float32) for k, d in dims.items()}
        actions = np.empty((n, t_max, task.action_dim), dtype=np.float32)
        reward = np.empty((n, t_max, 1), dtype=np.float32)
        flags = {k: np.zeros((n, t_max, 1), dtype=bool) for k in ("terminated", "truncated")}
        success = np.zeros((n, t_max, 1), dtype=bool)
        obs_arr, ag_arr, dg_arr = (arrays[k] for k in _GOAL_KEYS)
        for i, env in enumerate(self.envs):
            obs, _ = env.reset(seed=None if self.seeded else self.seeds[i])
            obs_arr[i, 0], ag_arr[i, 0], dg_arr[i, 0] = (obs[k] for k in _GOAL_KEYS)
        self.seeded = True
        term, trunc = flags["terminated"], flags["truncated"]
        for t in range(t_max):
            action = self.act(torch.from_numpy(obs_arr[:, t]), torch.from_numpy(dg_arr[:, t]))
            action = action.detach().to("cpu", torch.float32).numpy()
            actions[:, t] = action
            for i, env in enumerate(self.envs):
                obs, r, terminated, truncated, info = env.step(action[i])
                obs_arr[i, t + 1], ag_arr[i, t + 1], dg_arr[i, t + 1] = (obs[k] for k in _GOAL_KEYS)
                reward[i, t, 0] = r
                term[i, t, 0], trunc[i, t, 0] = terminated, truncated
                success[i, t, 0] = bool(info.get("is_success", False))
        as_t = torch.from_numpy
        done = as_t(term | trunc)
        nxt = {k: as_t(a[:, 1:]) for k, a in arrays.items()}
        nxt.update(
            reward=as_t(reward),
            done=done,
            terminated=as_t(term),
            truncated=as_t(trunc),
            is_success=as_t(success),
        )
        root = {k: as_t(a[:, :-1]) for k, a in arrays.items()}
        root["action"] = as_t(actions)
        root["next"] = TensorDict(nxt, batch_size=[n, t_max])
        return TensorDict(root, batch_size=[n, t_max])

    def state_dict(self) -> dict[str, Any]:
        """The envs' random states (plain values): a resumed run draws the same episodes."""
        states = [env.unwrapped.np_random.bit_generator.state for env in self.envs]
        return {"kind": self.kind, "seeded": self.seeded, "np_random": json.dumps(states)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("kind") != self.kind:
            raise ValueError(f"a {state.get('kind')!r} collector's state, not a {self.kind!r} one.")
        states = json.loads(state["np_random"])
        if len(states) != self.num_envs:
            raise ValueError(f"state of {len(states)} envs, this collector has {self.num_envs}.")
        for env, st in zip(self.envs, states, strict=True):
            env.unwrapped.np_random.bit_generator.state = st
        self.seeded = bool(state["seeded"])

    def close(self) -> None:
        for w in self.wrappers:
            w.close()


class TorchRLCollector:
    """``env.rollout(T, policy)`` on ``make_env(task, num_envs=...)``: every task.

    Its :meth:`state_dict` holds no env state: a resumed run reseeds the envs
    (from ``seed`` and the number of episodes collected so far), so it is not
    the uninterrupted run's continuation.
    """

    kind = "torchrl"

    def __init__(
        self,
        task: GoalTask,
        num_envs: int,
        seed: int,
        policy: TensorDictSequential,
        device: torch.device | str = "cpu",
    ) -> None:
        self.task = task
        self.policy = policy
        self.seed = int(seed)
        self.env = make_env(task, num_envs=num_envs, seed=self.seed, device=device)
        self.rollouts = 0

    def rollout(self) -> TensorDictBase:
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            out = self.env.rollout(self.task.max_steps, self.policy, break_when_any_done=False)
        self.rollouts += 1
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "rollouts": self.rollouts}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("kind") != self.kind:
            raise ValueError(f"a {state.get('kind')!r} collector's state, not a {self.kind!r} one.")
        self.rollouts = int(state["rollouts"])
        self.env.set_seed(self.seed + 7919 * self.rollouts)

    def close(self) -> None:
        self.env.close()


def make_collector(
    task: GoalTask,
    kind: str,
    *,
    num_envs: int,
    seed: int,
    act: ActFn,
    policy: TensorDictSequential,
    device: torch.device | str = "cpu",
) -> GymGoalCollector | TorchRLCollector:
    """The ``kind`` collector (``"auto"``: the gymnasium one where the task allows it)."""
    if kind not in COLLECTORS:
        raise ValueError(f"collector must be one of {COLLECTORS}, got {kind!r}.")
    if kind in ("auto", "gym"):
        try:
            return GymGoalCollector(task, num_envs, seed, act)
        except ValueError:
            if kind == "gym":
                raise
    return TorchRLCollector(task, num_envs, seed, policy, device)
