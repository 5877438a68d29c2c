"""gymnasium-robotics tasks: FetchReach, FetchPush, FetchPickAndPlace, FetchSlide, HandReach.

Importing this module registers the five tasks; ``gymnasium_robotics`` (a
heavy import) is imported only when an env is built.

Each env is ``gymnasium.make(env_id, **kwargs)`` wrapped in TorchRL's
:class:`~torchrl.envs.GymWrapper` (the Dict observation becomes the top-level
``observation`` / ``achieved_goal`` / ``desired_goal`` keys), with
:class:`~torchrl_gofar.envs.common.SuccessInfoReader` turning
``info["is_success"]`` into a ``[1]`` bool ``is_success``; the simulator's
float64 observations and goals are cast to float32 by a gymnasium
``TransformObservation`` wrapper (cheaper per step than TorchRL's
``DoubleToFloat`` transform). Episodes are truncated by gymnasium's
``TimeLimit`` (50 steps; ``max_episode_steps=...`` overrides it) and never
terminate.

The reward / success rules are the simulators' own (read from
``gymnasium_robotics/envs/fetch/fetch_env.py`` and
``gymnasium_robotics/envs/shadow_dexterous_hand/reach.py``, version 1.4.2)::

    d = ||achieved_goal - desired_goal||_2     (over the whole goal vector)
    reward     = -(d > threshold)              (d == threshold earns 0)
    is_success =  (d < threshold)              (d == threshold is not a success)

with ``threshold = 0.05`` (metres) for Fetch and ``0.01`` for HandReach.

:data:`RAW_FACTORIES` maps each task name to a zero-argument callable that
returns the bare gymnasium env (no TorchRL wrapping); the throughput benchmark
(``benchmarks/env_throughput.py``) uses it as the "raw simulator" baseline.
Other backends may add their own entries.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import torch
from torchrl.envs import EnvBase

from torchrl_gofar.envs.common import SuccessInfoReader, threshold_goal_fns
from torchrl_gofar.envs.registry import GoalTask, register_task

__all__ = [
    "FETCH_THRESHOLD",
    "GYM_ROBOTICS_VERSION",
    "HAND_REACH_THRESHOLD",
    "RAW_FACTORIES",
    "SPECS",
    "make_gym_robotics_env",
    "make_raw_env",
]

#: the gymnasium-robotics release these tasks were written and checked against.
GYM_ROBOTICS_VERSION = "1.4.2"
#: ``distance_threshold`` of every Fetch env (gymnasium_robotics/envs/fetch/*.py).
FETCH_THRESHOLD = 0.05
#: ``distance_threshold`` of HandReach (gymnasium_robotics/envs/shadow_dexterous_hand/reach.py).
HAND_REACH_THRESHOLD = 0.01

#: task name -> (gymnasium id, obs_dim, goal_dim, action_dim, threshold, what the goal is)
SPECS: dict[str, tuple[str, int, int, int, float, str]] = {
    "FetchReach": ("FetchReach-v4", 10, 3, 4, FETCH_THRESHOLD, "gripper position"),
    "FetchPush": ("FetchPush-v4", 25, 3, 4, FETCH_THRESHOLD, "object position"),
    "FetchPickAndPlace": ("FetchPickAndPlace-v4", 25, 3, 4, FETCH_THRESHOLD, "object position"),
    "FetchSlide": ("FetchSlide-v4", 25, 3, 4, FETCH_THRESHOLD, "puck position"),
    "HandReach": ("HandReach-v3", 63, 15, 20, HAND_REACH_THRESHOLD, "5 fingertip positions"),
}
_MAX_STEPS = 50

#: task name -> zero-argument callable returning the raw (unwrapped by TorchRL)
#: gymnasium env; used as the "raw simulator" baseline of
#: ``benchmarks/env_throughput.py``. Other backends may add entries; tasks
#: without one are benchmarked without a raw baseline.
RAW_FACTORIES: dict[str, Callable[[], Any]] = {}


def _register_gymnasium_robotics() -> None:
    import gymnasium

    try:  # gymnasium-robotics prints a notice about Adroit rewards on import; no task here
        # uses Adroit, and the line in every run's log hid real messages
        from farama_notifications import notifications

        notifications.pop("gymnasium_robotics", None)
    except ImportError:
        pass
    import gymnasium_robotics

    gymnasium.register_envs(gymnasium_robotics)


def make_raw_env(env_id: str, **kwargs):
    """``gymnasium.make(env_id, **kwargs)`` after registering gymnasium-robotics."""
    import gymnasium

    _register_gymnasium_robotics()
    return gymnasium.make(env_id, **kwargs)


def make_gym_robotics_env(
    env_id: str,
    *,
    seed: int | None = None,
    device: torch.device | str = "cpu",
    wrap: Callable[[Any], Any] | None = None,
    **kwargs,
) -> EnvBase:
    """Build one TorchRL env of a gymnasium-robotics goal env.

    Args:
        env_id: gymnasium id, e.g. ``"FetchReach-v4"``.
        seed: if given, the env is seeded (``env.set_seed(seed)``, which resets
            the simulator with that seed).
        device: device of the returned tensordicts.
        wrap: ``wrap(gym_env) -> gym_env``, applied to the gymnasium env before
            the TorchRL wrapping (the Fetch variants'
            :func:`~torchrl_gofar.envs.fetch_variants.wrap_fetch_variant`).
        **kwargs: forwarded to ``gymnasium.make`` (e.g. ``max_episode_steps``,
            ``render_mode="rgb_array"``, ``width``, ``height``).
    """
    from torchrl.envs import GymWrapper

    gym_env = make_raw_env(env_id, **kwargs)
    if wrap is not None:
        gym_env = wrap(gym_env)
    gym_env = _float32_observations(gym_env)
    env = GymWrapper(gym_env, device=device)
    env.set_info_dict_reader(SuccessInfoReader())
    if seed is not None:
        env.set_seed(seed)
    return env


def _float32_observations(gym_env):
    """Cast the Dict observation's float64 arrays to float32 inside gymnasium.

    Equivalent to TorchRL's ``DoubleToFloat`` transform but about 20-25% faster
    per step (measured on FetchReach): no extra TorchRL transform pass.
    """
    import gymnasium
    import numpy as np

    space = gymnasium.spaces.Dict(
        {
            key: gymnasium.spaces.Box(
                sub.low.astype(np.float32), sub.high.astype(np.float32), sub.shape, np.float32
            )
            for key, sub in gym_env.observation_space.spaces.items()
        }
    )

    def cast(obs):
        return {key: np.asarray(value, dtype=np.float32) for key, value in obs.items()}

    return gymnasium.wrappers.TransformObservation(gym_env, cast, space)


_NOTES_COMMON = (
    "The paper (and the public GoFAR code) used the mujoco-py versions (Fetch -v1, "
    "HandReach-v0; gym 0.17); these (Fetch -v4, HandReach-v3) run on the official mujoco "
    "bindings and fix reset bugs (reset did not fully restore the state; the initial state "
    "now matches the documentation), so dynamics and initial-state distributions differ "
    "slightly and the paper's offline datasets are not reproducible bit-for-bit. Reward is -(d > {thr}) in {{-1, 0}} while "
    "is_success is d < {thr} (strict): at d == {thr} exactly the reward is 0 but the step is "
    "not a success. The simulator computes both in float64; observations and goals are "
    "exposed as float32, so recomputing reward_fn on the stored float32 goals can differ from "
    "the recorded reward when d is within ~1e-7 of the threshold. The root (reset) "
    "is_success is always False (gymnasium-robotics' reset info has no is_success). "
    "Episodes never terminate; they are truncated after {steps} steps."
)
_NOTES = {
    "FetchReach": "Goal: gripper position.",
    "FetchPush": "Goal: object position.",
    "FetchPickAndPlace": (
        "Goal: object position; half of the goals are in the air (target_in_the_air). "
        "The paper calls this task FetchPick."
    ),
    "FetchSlide": "Goal: puck position, out of the arm's reach (the puck must be slid).",
    "HandReach": (
        "Goal: the 15-d concatenation of the five "
        "fingertip positions. Success / reward use the L2 norm of the full 15-d goal "
        "difference (< 0.01 / > 0.01), not the paper's 'mean fingertip distance <= 1 cm' "
        "(appendix F.2): the L2 rule is stricter (it implies a mean fingertip distance "
        "< 0.01/sqrt(5) ~ 4.5 mm). The public GoFAR code used the simulator's rule, as here."
    ),
}


def _register_all() -> None:
    for name, (env_id, obs_dim, goal_dim, action_dim, threshold, _) in SPECS.items():
        reward_fn, success_fn, distance_fn = threshold_goal_fns(threshold)
        notes = " ".join([_NOTES[name], _NOTES_COMMON.format(thr=threshold, steps=_MAX_STEPS)])
        register_task(
            GoalTask(
                name=name,
                make=partial(make_gym_robotics_env, env_id),
                obs_dim=obs_dim,
                goal_dim=goal_dim,
                action_dim=action_dim,
                max_steps=_MAX_STEPS,
                reward_fn=reward_fn,
                success_fn=success_fn,
                distance_fn=distance_fn,
                return_offset=1.0,
                source=f"gymnasium-robotics {GYM_ROBOTICS_VERSION}, {env_id}, mujoco 3.11",
                notes=notes,
                tags=("gymnasium-robotics", "fetch" if name.startswith("Fetch") else "hand"),
            )
        )
        RAW_FACTORIES[name] = partial(make_raw_env, env_id)


_register_all()
