"""Goal-conditioned dm-control suite tasks (``DMCReacher``, ``DMCBringBall``).

Both tasks wrap a dm-control ``control.Environment`` in a small TorchRL
:class:`~torchrl.envs.EnvBase` (:class:`DMCGoalEnv`) that reads the goals
straight from the MuJoCo physics after every step, plus TorchRL's
:class:`~torchrl.envs.StepCounter` for the time limit. The suite's own
randomisation (target and initial state drawn per episode from
``task.random``) is kept untouched; only the observation, the reward and the
episode length change:

* ``observation``: the suite's own proprioceptive / object features with every
  target feature removed (the goal is given separately as ``desired_goal``);
* ``achieved_goal`` / ``desired_goal``: the positions the suite's reward
  compares (fingertip vs target for reacher, ball vs target ball for
  manipulator);
* ``reward = -(d > threshold)`` in {-1, 0}, ``is_success = d <= threshold``,
  both computed by the task's torch ``reward_fn`` / ``success_fn`` on the
  float32 goals written to the tensordict (so relabeling reproduces them
  bit for bit). The inclusive ``<=`` is dm-control's: its sparse reward is
  ``rewards.tolerance(d, (0, threshold))``, equal to 1 on the closed interval
  ``lower <= d <= upper``. This differs from gymnasium-robotics' Fetch rule
  (``success = d < threshold``, see :func:`~torchrl_gofar.envs.common.threshold_goal_fns`).
* no termination; ``truncated`` after ``max_steps`` steps.

See ``docs/environments/dm_control.md`` for the per-task specification and
measured success rates (:func:`main` re-measures them).
"""

from __future__ import annotations

import argparse
import math
import warnings
from collections.abc import Callable

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, StepCounter, TransformedEnv

from torchrl_gofar.envs.common import _numpy_order_square_sum
from torchrl_gofar.envs.registry import GoalTask, get_task, make_env, register_task

__all__ = [
    "BRING_BALL_MAX_STEPS",
    "DMCGoalEnv",
    "RAW_FACTORIES",
    "REACHER_DIFFICULTY",
    "REACHER_MAX_STEPS",
    "bring_ball_goal_fns",
    "bring_ball_task",
    "main",
    "measure_success",
    "reacher_goal_fns",
    "reacher_scripted_action",
    "reacher_scripted_policy",
    "reacher_task",
    "reacher_threshold",
]

# ---------------------------------------------------------------------------
# Constants of dm-control 1.0.44 (checked against the installed suite by
# tests/test_env_dm_control.py). They are repeated here so that registering
# the tasks does not import dm-control / MuJoCo.
# ---------------------------------------------------------------------------

#: dm_control/suite/reacher.py: ``_BIG_TARGET = .05`` (easy), ``_SMALL_TARGET = .015`` (hard).
_REACHER_TARGET_SIZE = {"easy": 0.05, "hard": 0.015}
#: dm_control/suite/reacher.xml: ``<geom name="finger" type="sphere" size=".01"/>``.
_REACHER_FINGER_RADIUS = 0.01
#: reacher.xml: ``hand`` body at ``pos=".12 0 0"`` of ``arm``, ``finger`` at ``.12`` of ``hand``.
_REACHER_LINK = 0.12
#: reacher.xml: ``<joint name="wrist" limited="true" range="-160 160"/>``.
_REACHER_WRIST_LIMIT = math.radians(160.0)
#: dm_control/suite/manipulator.py: ``_CLOSE = .01`` (used by ``Bring._is_close``).
_MANIPULATOR_CLOSE = 0.01
#: manipulator.xml: ``<body name="target_ball" pos=".4 .001 .4">``: the target
#: ghost sits 1 mm off the arm's plane (y), the ball's slide joints keep it at y = 0.
_MANIPULATOR_TARGET_Y = 0.001

#: Default reacher variant of the registered ``DMCReacher`` task.
REACHER_DIFFICULTY = "hard"
#: Default episode length of ``DMCReacher`` (control steps of 0.02 s: 1 s).
REACHER_MAX_STEPS = 50
#: Default episode length of ``DMCBringBall`` (control steps of 0.01 s: 3 s).
BRING_BALL_MAX_STEPS = 300

GoalFn = Callable[[Tensor, Tensor], Tensor]


# ---------------------------------------------------------------------------
# Goal functions
# ---------------------------------------------------------------------------


def _inclusive_threshold_fns(distance_fn: GoalFn, threshold: float):
    """``(reward_fn, success_fn)`` with dm-control's inclusive bound ``d <= threshold``.

    Distances are computed in the inputs' dtype; a float64 input reproduces
    dm-control's float64 computation exactly (:func:`_norm`: the squares summed
    in component order, then a correctly rounded square root, as
    ``np.linalg.norm`` does). :class:`DMCGoalEnv` applies the same operations to
    one distance per step.
    """

    def reward_fn(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
        return -(distance_fn(achieved_goal, desired_goal) > threshold).to(torch.float32)

    def success_fn(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
        return distance_fn(achieved_goal, desired_goal) <= threshold

    return reward_fn, success_fn


@torch.compiler.disable  # numpy on CPU tensors: a graph break, not an error, under compile
def _ieee_sqrt(x: Tensor) -> Tensor:
    """The square root rounded as IEEE 754 requires (numpy's, and CUDA's).

    torch's vectorised CPU kernels on an AVX512 machine are accurate to an ulp, not
    correctly rounded (measured with torch 2.14.1: 1.3% of float64 and 17% of float32
    results differ from ``np.sqrt`` by one ulp), which moves dm-control's inclusive
    ``distance <= radius`` boundary by an ulp; an AVX2 kernel matched. CPU tensors
    therefore take numpy's square root (no gradient: distances only decide rewards).
    """
    if x.device.type != "cpu":
        return torch.sqrt(x)
    return torch.from_numpy(np.asarray(np.sqrt(x.detach().numpy())))


def _norm(diff: Tensor) -> Tensor:
    """``np.linalg.norm(diff, axis=-1)`` bit for bit: the squares summed in numpy's order
    (the Fetch goal functions' :func:`~torchrl_gofar.envs.common._numpy_order_square_sum`),
    then a correctly rounded square root."""
    return _ieee_sqrt(_numpy_order_square_sum(diff))


def _planar_distance(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
    return _norm(achieved_goal - desired_goal)


def reacher_threshold(difficulty: str = REACHER_DIFFICULTY) -> float:
    """Success radius of reacher: target radius + finger radius (``Reacher.get_reward``)."""
    if difficulty not in _REACHER_TARGET_SIZE:
        raise ValueError(f"difficulty must be 'easy' or 'hard', got {difficulty!r}.")
    # Same float64 sum as ``geom_size[['target', 'finger'], 0].sum()``.
    return _REACHER_TARGET_SIZE[difficulty] + _REACHER_FINGER_RADIUS


def reacher_goal_fns(difficulty: str = REACHER_DIFFICULTY):
    """``(reward_fn, success_fn, distance_fn)`` of reacher-``difficulty``.

    ``d = ||fingertip_xy - target_xy||`` (``Physics.finger_to_target_dist``),
    success ``d <= target_size + 0.01`` (0.025 for hard, 0.06 for easy).
    """
    reward_fn, success_fn = _inclusive_threshold_fns(
        _planar_distance, reacher_threshold(difficulty)
    )
    return reward_fn, success_fn, _planar_distance


def _bring_ball_distance(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
    # The suite's ``site_distance('ball', 'target_ball')`` is 3-D; goals are
    # (x, z), and the y offset is the constant -0.001 (ball at y = 0, target at
    # y = 0.001). Components are kept in the suite's (x, y, z) order so that a
    # float64 input rounds exactly as ``np.linalg.norm`` does.
    diff = achieved_goal - desired_goal
    dy = torch.full_like(diff[..., :1], -_MANIPULATOR_TARGET_Y)
    return _norm(torch.cat([diff[..., :1], dy, diff[..., 1:]], dim=-1))


def bring_ball_goal_fns():
    """``(reward_fn, success_fn, distance_fn)`` of manipulator-bring_ball.

    ``d = ||ball_site - target_ball_site||`` in 3-D, i.e.
    ``sqrt(dx^2 + 0.001^2 + dz^2)`` for goals ``(x, z)``; success ``d <= _CLOSE = 0.01``
    (the in-bounds region of ``Bring._is_close``).
    """
    reward_fn, success_fn = _inclusive_threshold_fns(_bring_ball_distance, _MANIPULATOR_CLOSE)
    return reward_fn, success_fn, _bring_ball_distance


# ---------------------------------------------------------------------------
# Raw dm-control environments
# ---------------------------------------------------------------------------


def _load_suite(domain: str, task: str, seed: int | None = None):
    """``suite.load(domain, task)`` without the suite's time limit.

    The wrapper truncates with :class:`~torchrl.envs.StepCounter`; an infinite
    suite limit keeps dm-control from ending (and silently restarting) an
    episode on its own.
    """
    with warnings.catch_warnings():
        # Importing dm_control probes GLFW, which warns without a display.
        warnings.simplefilter("ignore")
        from dm_control import suite

    return suite.load(domain, task, task_kwargs={"random": seed, "time_limit": float("inf")})


#: Zero-argument factories of the raw simulators behind the tasks, for timing.
#: Each returns a dm-control ``control.Environment`` built exactly as the
#: wrapper builds it (no suite time limit, seed 0). Its raw API (``dm_env``):
#: ``env.reset() -> TimeStep`` and
#: ``env.step(action: np.ndarray) -> TimeStep``, ``action`` of shape
#: ``env.action_spec().shape`` (2 for reacher, 5 for manipulator) in [-1, 1];
#: a ``TimeStep`` has ``.reward`` (float, the suite's dense/sparse reward),
#: ``.observation`` (an ``OrderedDict`` of float64 arrays) and ``.step_type``.
#: The physics is ``env.physics``.
RAW_FACTORIES: dict[str, Callable[[], object]] = {
    "DMCReacher": lambda: _load_suite("reacher", REACHER_DIFFICULTY, 0),
    "DMCBringBall": lambda: _load_suite("manipulator", "bring_ball", 0),
}


class _ReacherReader:
    """``observation = [qpos (2), qvel (2)]``, goals = fingertip / target (x, y)."""

    obs_dim = 4
    goal_dim = 2

    def __init__(self, physics) -> None:
        self._finger = physics.model.name2id("finger", "geom")
        self._target = physics.model.name2id("target", "geom")

    def __call__(self, physics, observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # ``observation`` is the suite's: position (shoulder, wrist angles),
        # to_target (dropped: it encodes the goal), velocity.
        obs = np.concatenate([observation["position"], observation["velocity"]])
        xpos = physics.data.geom_xpos
        return obs, xpos[self._finger, :2], xpos[self._target, :2]


class _BringBallReader:
    """The suite's fully-observable features minus ``target_pos``; goals = ball / target (x, z)."""

    # arm_pos (8 joints x sin, cos) 16, arm_vel 8, touch 5, hand_pos (x, z, qw, qy) 4,
    # object_pos (x, z, qw, qy) 4, object_vel (x, z, angle) 3.
    keys = ("arm_pos", "arm_vel", "touch", "hand_pos", "object_pos", "object_vel")
    obs_dim = 40
    goal_dim = 2

    def __init__(self, physics) -> None:
        self._ball = physics.model.name2id("ball", "site")
        self._target = physics.model.name2id("target_ball", "site")

    def __call__(self, physics, observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        obs = np.concatenate([np.ravel(observation[k]) for k in self.keys])
        xpos = physics.data.site_xpos
        return obs, xpos[self._ball, ::2], xpos[self._target, ::2]


class DMCGoalEnv(EnvBase):
    """A dm-control suite env as an (unbatched) goal-conditioned TorchRL env.

    It never terminates nor truncates by itself (wrap it in
    :class:`~torchrl.envs.StepCounter`, as the task builders do). ``reward``
    and ``is_success`` are ``reward_fn`` / ``success_fn`` of the float32 goals
    of the step's next state; ``is_success`` at reset describes the initial
    state. ``physics`` gives the MuJoCo physics (dm-control ``Physics``).

    Args:
        domain, task: the dm-control suite task (``suite.load(domain, task)``).
        reader_cls: ``reader_cls(physics)`` returns a callable
            ``(physics, suite_observation) -> (observation, achieved, desired)``
            of float64 arrays, with ``obs_dim`` / ``goal_dim`` attributes.
        distance_fn, threshold: ``reward = -(d > threshold)`` and
            ``is_success = d <= threshold`` with ``d = distance_fn(ag, dg)``
            (the operations of the task's ``reward_fn`` / ``success_fn``).
        seed: seed of the suite's ``task.random`` (``None``: fresh entropy).
        device: device of the tensordicts.
    """

    def __init__(
        self,
        domain: str,
        task: str,
        reader_cls,
        distance_fn: GoalFn,
        threshold: float,
        *,
        seed: int | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__(device=device, batch_size=())
        self._dmc = _load_suite(domain, task, seed)
        self.physics = self._dmc.physics
        self._reader = reader_cls(self.physics)
        self._distance_fn = distance_fn
        self._threshold = threshold
        self._cpu = self.device is None or self.device.type == "cpu"
        action_dim = int(self._dmc.action_spec().shape[0])
        obs_dim, goal_dim = self._reader.obs_dim, self._reader.goal_dim
        f32 = torch.float32
        self.observation_spec = Composite(
            observation=Unbounded((obs_dim,), dtype=f32),
            achieved_goal=Unbounded((goal_dim,), dtype=f32),
            desired_goal=Unbounded((goal_dim,), dtype=f32),
            is_success=Categorical(2, (1,), dtype=torch.bool),
            shape=(),
        )
        self.action_spec = Bounded(-1.0, 1.0, (action_dim,), dtype=f32)
        self.reward_spec = Unbounded((1,), dtype=f32)
        self.done_spec = Composite(
            done=Categorical(2, (1,), dtype=torch.bool),
            terminated=Categorical(2, (1,), dtype=torch.bool),
            truncated=Categorical(2, (1,), dtype=torch.bool),
            shape=(),
        )

    def _pack(self, observation, with_reward: bool) -> TensorDictBase:
        obs, ag, dg = self._reader(self.physics, observation)
        achieved = torch.from_numpy(ag.astype(np.float32))
        desired = torch.from_numpy(dg.astype(np.float32))
        distance = self._distance_fn(achieved, desired).reshape(1)
        out = {
            "observation": torch.from_numpy(obs.astype(np.float32)),
            "achieved_goal": achieved,
            "desired_goal": desired,
            "is_success": distance <= self._threshold,
            "done": torch.zeros(1, dtype=torch.bool),
            "terminated": torch.zeros(1, dtype=torch.bool),
            "truncated": torch.zeros(1, dtype=torch.bool),
        }
        if with_reward:
            out["reward"] = -(distance > self._threshold).to(torch.float32)
        td = TensorDict(out, batch_size=())
        return td if self._cpu else td.to(self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        return self._pack(self._dmc.reset().observation, with_reward=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach().to("cpu", torch.float64).numpy()
        return self._pack(self._dmc.step(action).observation, with_reward=True)

    def _set_seed(self, seed: int | None) -> None:
        # The suite draws every episode's target and initial state from
        # ``task.random`` (a ``np.random.RandomState``).
        self._dmc.task.random.seed(seed)


# ---------------------------------------------------------------------------
# Builders and registration
# ---------------------------------------------------------------------------


def _build(domain, task, reader_cls, distance_fn, threshold, max_steps, seed, device):
    if not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}.")
    base = DMCGoalEnv(domain, task, reader_cls, distance_fn, threshold, device=device)
    env = TransformedEnv(base, StepCounter(max_steps=max_steps))
    if seed is not None:
        env.set_seed(seed)
    return env


def reacher_task(
    difficulty: str = REACHER_DIFFICULTY,
    max_steps: int = REACHER_MAX_STEPS,
    name: str = "DMCReacher",
) -> GoalTask:
    """The (unregistered) :class:`GoalTask` of reacher-``difficulty``.

    ``make_env(reacher_task("easy"))`` builds the easy variant with matching
    goal functions; the registered ``"DMCReacher"`` is ``reacher_task()``.
    """
    fns = reacher_goal_fns(difficulty)
    threshold = reacher_threshold(difficulty)
    fixed_difficulty = difficulty

    def make(*, seed=None, device="cpu", max_steps=max_steps, difficulty=difficulty):
        if difficulty != fixed_difficulty:
            raise ValueError(
                f"{name} is reacher-{fixed_difficulty} (its reward_fn uses that threshold); "
                f"build reacher-{difficulty} with make_env(reacher_task({difficulty!r}))."
            )
        return _build(
            "reacher", difficulty, _ReacherReader, fns[2], threshold, max_steps, seed, device
        )

    return GoalTask(
        name=name,
        make=make,
        obs_dim=_ReacherReader.obs_dim,
        goal_dim=_ReacherReader.goal_dim,
        action_dim=2,
        max_steps=max_steps,
        reward_fn=fns[0],
        success_fn=fns[1],
        distance_fn=fns[2],
        return_offset=1.0,
        source=f"dm-control 1.0.44 suite: reacher-{difficulty} (control timestep 0.02 s)",
        notes=(
            f"Goal = target (x, y), achieved = fingertip (x, y); success d <= {threshold:g} "
            f"(target radius {_REACHER_TARGET_SIZE[difficulty]} + finger radius 0.01, "
            "inclusive as dm-control's rewards.tolerance); reward -(d > threshold); "
            f"{max_steps} steps instead of the suite's 1000; observation = joint "
            "positions and velocities (no to_target)."
        ),
        tags=("dm_control", "reacher"),
    )


def bring_ball_task(max_steps: int = BRING_BALL_MAX_STEPS, name: str = "DMCBringBall") -> GoalTask:
    """The (unregistered) :class:`GoalTask` of manipulator-bring_ball."""
    fns = bring_ball_goal_fns()

    def make(*, seed=None, device="cpu", max_steps=max_steps):
        return _build(
            "manipulator",
            "bring_ball",
            _BringBallReader,
            fns[2],
            _MANIPULATOR_CLOSE,
            max_steps,
            seed,
            device,
        )

    return GoalTask(
        name=name,
        make=make,
        obs_dim=_BringBallReader.obs_dim,
        goal_dim=_BringBallReader.goal_dim,
        action_dim=5,
        max_steps=max_steps,
        reward_fn=fns[0],
        success_fn=fns[1],
        distance_fn=fns[2],
        return_offset=1.0,
        source="dm-control 1.0.44 suite: manipulator-bring_ball (control timestep 0.01 s)",
        notes=(
            "Goal = target ball (x, z), achieved = ball (x, z); success when the 3-D "
            "site distance sqrt(dx^2 + 0.001^2 + dz^2) <= _CLOSE = 0.01 (the target "
            "ghost is 1 mm off the plane); reward -(d > 0.01); "
            f"{max_steps} steps instead of the suite's 1000; observation = the suite's "
            "fully-observable features without target_pos. Hard: random actions end in "
            "success in 0 of 200 episodes (only balls that start in the target succeed, "
            "briefly)."
        ),
        tags=("dm_control", "manipulator"),
    )


# ---------------------------------------------------------------------------
# A scripted reacher controller and a success-rate meter
# ---------------------------------------------------------------------------


def _wrap_angle(x: Tensor) -> Tensor:
    return torch.remainder(x + math.pi, 2 * math.pi) - math.pi


def reacher_scripted_action(
    observation: Tensor, desired_goal: Tensor, kp: float = 5.0, kd: float = 0.5
) -> Tensor:
    """Analytic IK + joint-space PD controller for reacher (vectorised).

    Uses only ``observation = [q_shoulder, q_wrist, dq_shoulder, dq_wrist]``
    and the goal: solves the two-link inverse kinematics (links 0.12 m), picks
    the elbow branch nearest the current joints and returns
    ``clip(kp * (q* - q) - kd * dq, -1, 1)``.
    """
    q, dq = observation[..., :2], observation[..., 2:4]
    gx, gy = desired_goal[..., :1], desired_goal[..., 1:2]
    link = _REACHER_LINK
    cos2 = ((gx * gx + gy * gy - 2 * link**2) / (2 * link**2)).clamp(-1.0, 1.0)
    # both elbow branches side by side: [..., 2]
    q2 = torch.acos(cos2).clamp(max=_REACHER_WRIST_LIMIT) * _BRANCHES.to(observation)
    # atan2(L2 sin q2, L1 + L2 cos q2) with L1 = L2
    q1 = torch.atan2(gy, gx) - torch.atan2(torch.sin(q2), 1.0 + torch.cos(q2))
    err1, err2 = _wrap_angle(q1 - q[..., :1]), q2 - q[..., 1:2]
    pick = (err1.abs() + err2.abs()).argmin(dim=-1, keepdim=True)
    err = torch.cat([err1.gather(-1, pick), err2.gather(-1, pick)], dim=-1)
    return (kp * err - kd * dq).clamp(-1.0, 1.0)


_BRANCHES = torch.tensor([1.0, -1.0])


def reacher_scripted_policy(tensordict: TensorDictBase) -> TensorDictBase:
    """:func:`reacher_scripted_action` as a rollout policy (writes ``"action"``)."""
    action = reacher_scripted_action(tensordict.get("observation"), tensordict.get("desired_goal"))
    return tensordict.set("action", action)


def measure_success(
    task: str | GoalTask,
    policy: Callable[[TensorDictBase], TensorDictBase] | None = None,
    *,
    episodes: int = 50,
    seed: int = 0,
    **kwargs,
) -> dict[str, float]:
    """Success rates of ``policy`` (``None``: uniform random actions) over seeded episodes.

    Episode ``i`` uses env seed ``seed + i`` (and torch seed ``seed + i`` for
    random actions). Returns ``final`` (``is_success`` at the last step),
    ``any`` (at some step), ``initial`` (already at reset) and ``final_distance``
    (mean ``distance_fn`` at the last step).
    """
    task = get_task(task)
    env = make_env(task, **kwargs)
    final = anyhit = initial = dist = 0.0
    for i in range(episodes):
        env.set_seed(seed + i)
        torch.manual_seed(seed + i)
        td = env.rollout(10**9, policy, break_when_any_done=True)
        success = td.get(("next", "is_success")).squeeze(-1)
        final += float(success[-1])
        anyhit += float(success.any())
        initial += float(td.get("is_success")[0])
        dist += float(
            task.distance_fn(td.get(("next", "achieved_goal"))[-1], td.get("desired_goal")[-1])
        )
    env.close()
    n = float(episodes)
    return {
        "final": final / n,
        "any": anyhit / n,
        "initial": initial / n,
        "final_distance": dist / n,
    }


register_task(reacher_task())
register_task(bring_ball_task())


def main(argv: list[str] | None = None) -> None:  # pragma: no cover - measurement entry point
    """Print random / scripted success rates (``--episodes``, ``--seed``) of both tasks.

    Run it as ``python -c "from torchrl_gofar.envs.dm_control_tasks import main; main()"``.
    """
    parser = argparse.ArgumentParser(description="Measure random / scripted success rates.")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    easy = reacher_task("easy", name="DMCReacherEasy")
    rows = [
        ("DMCReacher", "random", None),
        ("DMCReacher", "scripted", reacher_scripted_policy),
        (easy, "random", None),
        (easy, "scripted", reacher_scripted_policy),
        ("DMCBringBall", "random", None),
    ]
    for task, label, policy in rows:
        stats = measure_success(task, policy, episodes=args.episodes, seed=args.seed)
        name = task if isinstance(task, str) else task.name
        print(f"{name:15s} {label:9s} " + " ".join(f"{k}={v:.3f}" for k, v in stats.items()))
