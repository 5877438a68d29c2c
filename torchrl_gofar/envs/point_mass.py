"""PointMass: a simulator-free 2-D goal task for planning tests and examples.

A point in the square ``[-1, 1]^2`` moves by ``step_size * action`` per step
(``action`` in ``[-1, 1]^2``, the position clipped to the square); the goal is
the point's position. Reset draws the start and the goal uniformly from the
square, 50 steps per episode, no termination. Reward / success follow the
Fetch rule with a 0.05 threshold: ``reward = -(d > 0.05)``, ``is_success = d <
0.05``. The task exists so that goal planning (appendix G.4) can be tested in
seconds: a controller that only reaches nearby goals is a few lines of code,
and how far a subgoal is from the point has an obvious meaning.

    >>> from torchrl_gofar.envs import make_env
    >>> env = make_env("PointMass", seed=0)
    >>> td = env.rollout(3)
    >>> td["next", "achieved_goal"].shape, bool(td["next", "achieved_goal"].abs().max() <= 1)
    (torch.Size([3, 2]), True)
"""

from __future__ import annotations

import numpy as np

from torchrl_gofar.envs.common import SuccessInfoReader, threshold_goal_fns
from torchrl_gofar.envs.registry import GoalTask, register_task

__all__ = ["POINT_MASS_THRESHOLD", "PointMassEnv", "make_point_mass"]

POINT_MASS_THRESHOLD = 0.05
_MAX_STEPS = 50


def _gym():
    import gymnasium

    return gymnasium


class PointMassEnv(_gym().Env):
    """The gymnasium env behind the ``PointMass`` task (see the module docstring).

    Args:
        step_size: largest move per step along each axis.
        max_episode_steps: truncation length.
        goal_radius: if given, ``(r_min, r_max)`` or ``r_max``: goals are drawn
            at that distance range from the start (clipped to the square).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        *,
        step_size: float = 0.05,
        max_episode_steps: int = _MAX_STEPS,
        goal_radius=None,
    ) -> None:
        spaces = _gym().spaces
        box = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = spaces.Dict(
            {"observation": box, "achieved_goal": box, "desired_goal": box}
        )
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.step_size = float(step_size)
        self.max_episode_steps = int(max_episode_steps)
        if goal_radius is not None and not isinstance(goal_radius, (int, float)):
            self.goal_radius = tuple(float(r) for r in goal_radius)
        elif goal_radius is not None:
            self.goal_radius = (0.0, float(goal_radius))
        else:
            self.goal_radius = None
        self._pos = np.zeros(2)
        self._goal = np.zeros(2)
        self._t = 0

    def _obs(self) -> dict[str, np.ndarray]:
        pos = self._pos.astype(np.float32)
        return {"observation": pos, "achieved_goal": pos.copy(), "desired_goal": self._goal}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        rng = self.np_random
        self._pos = rng.uniform(-1.0, 1.0, 2)
        if self.goal_radius is None:
            goal = rng.uniform(-1.0, 1.0, 2)
        else:
            low, high = self.goal_radius
            radius = np.sqrt(rng.uniform(low**2, high**2))
            angle = rng.uniform(0.0, 2 * np.pi)
            goal = np.clip(self._pos + radius * np.array([np.cos(angle), np.sin(angle)]), -1, 1)
        self._goal = goal.astype(np.float32)
        self._t = 0
        return self._obs(), {"is_success": False}

    def step(self, action):
        move = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0) * self.step_size
        self._pos = np.clip(self._pos + move, -1.0, 1.0)
        self._t += 1
        dist = float(np.linalg.norm(self._pos.astype(np.float32) - self._goal))
        reward = -float(dist > POINT_MASS_THRESHOLD)
        info = {"is_success": dist < POINT_MASS_THRESHOLD}
        return self._obs(), reward, False, self._t >= self.max_episode_steps, info


def make_point_mass(*, seed: int | None = None, device="cpu", **kwargs):
    """Build one TorchRL PointMass env (``kwargs`` go to :class:`PointMassEnv`)."""
    from torchrl.envs import GymWrapper

    env = GymWrapper(PointMassEnv(**kwargs), device=device)
    env.set_info_dict_reader(SuccessInfoReader())
    if seed is not None:
        env.set_seed(seed)
    return env


_reward, _success, _distance = threshold_goal_fns(POINT_MASS_THRESHOLD)
register_task(
    GoalTask(
        name="PointMass",
        make=make_point_mass,
        obs_dim=2,
        goal_dim=2,
        action_dim=2,
        max_steps=_MAX_STEPS,
        reward_fn=_reward,
        success_fn=_success,
        distance_fn=_distance,
        return_offset=1.0,
        source="torchrl_gofar.envs.point_mass (numpy, no simulator)",
        notes="A 2-D toy task for planning tests; not one of the paper's tasks.",
        tags=("toy",),
    )
)
