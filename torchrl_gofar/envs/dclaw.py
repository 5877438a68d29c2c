"""D'ClawTurn: a re-creation of ROBEL's valve-turning task from MuJoCo primitives.

ROBEL itself does not install here (it is built on mujoco-py and its meshes
live in a separate repository), so this module ships its own MJCF model,
``assets/dclaw_turn.xml``: a three-finger, 9-DoF position-controlled claw
above a free-turning three-prong valve, made only of boxes, capsules,
cylinders and spheres. It is *not* the ROBEL asset; geometry, masses, gains
and the observation layout differ (see ``docs/environments/dclaw.md``).

Task (GoFAR appendix F.3): the valve starts at an angle uniform in
``[-pi/3, pi/3]``, the target is uniform in ``[-2pi/3, 2pi/3]``, episodes are
80 steps (truncated, never terminated), and a step succeeds when the wrapped
angle error ``|wrap(theta - target)| <= 0.1`` rad.

Spaces (all float32):

* ``observation`` (21): claw joint angles (9, finger-major: abd, prox, dist),
  ``cos(theta)``, ``sin(theta)``, valve angular velocity (1), previous action
  (9) -- ROBEL's ``DClawTurnFixed`` layout without its ``target_error`` entry
  (the angle to the goal follows from the goals below);
* ``achieved_goal`` (2): ``(cos(theta), sin(theta))``;
* ``desired_goal`` (2): ``(cos(target), sin(target))``;
* ``action`` (9) in ``[-1, 1]``: absolute joint position targets, mapped
  linearly onto each joint's range.

Reward: ``{-1, 0}`` (``0`` on success), i.e. the paper's indicator minus one,
so ``return_offset=1`` recovers the paper's ``{0, 1}`` returns.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from torchrl_gofar.envs.common import SuccessInfoReader
from torchrl_gofar.envs.registry import GoalTask, register_task

__all__ = [
    "ASSET_PATH",
    "DClawScriptedPolicy",
    "DClawTurnEnv",
    "GYM_ID",
    "JOINT_RANGES",
    "RAW_FACTORIES",
    "dclaw_angle_error",
    "dclaw_distance_fn",
    "dclaw_reward_fn",
    "dclaw_scripted_policy",
    "dclaw_success_fn",
    "make_dclaw_turn",
]

#: the MJCF model shipped with the package.
ASSET_PATH = Path(__file__).resolve().parent / "assets" / "dclaw_turn.xml"
#: gymnasium id registered at import (``gymnasium.make(GYM_ID)``).
GYM_ID = "torchrl_gofar/DClawTurn-v0"

#: success threshold on the wrapped valve angle error (rad), inclusive.
SUCCESS_THRESHOLD = 0.1
MAX_STEPS = 80
#: 40 physics steps of 2.5 ms: a 0.1 s control period (10 Hz), as ROBEL's
#: turn tasks use ``frame_skip=40``.
FRAME_SKIP = 40
INIT_ANGLE_RANGE = (-math.pi / 3, math.pi / 3)
TARGET_ANGLE_RANGE = (-2 * math.pi / 3, 2 * math.pi / 3)

#: per-finger joint ranges (abduction, proximal, distal), the real D'Claw's
#: documented servo limits; the model's joint and actuator ranges match.
FINGER_RANGES = (
    (-math.pi / 4, math.pi / 4),
    (-math.pi / 3, math.pi / 3),
    (-math.pi / 2, math.pi / 2),
)
JOINT_RANGES = np.array(FINGER_RANGES * 3, dtype=np.float64)  # [9, 2]
#: claw pose at reset (ROBEL's reset pose): fingers bent back, clear of the valve.
RESET_POSE = np.array([0.0, -math.pi / 3, math.pi / 3] * 3)

# Geometry of the model (metres); must match assets/dclaw_turn.xml.
FINGER_ANGLES = (math.pi / 3, math.pi, 5 * math.pi / 3)
MOUNT_RADIUS = 0.05  # abduction axes' distance from the valve axis
ABD_HEIGHT = 0.22  # height of the abduction axes
PROX_OFFSET = 0.03  # abduction axis -> proximal axis
PROX_LENGTH = 0.07  # proximal axis -> distal axis
DIST_LENGTH = 0.08  # distal axis -> fingertip centre
TIP_RADIUS = 0.009
PRONG_HEIGHT = 0.06  # height of the prongs' axes
PRONG_RADIUS = 0.007
PRONG_LENGTH = 0.075  # valve axis -> prong end-cap centre

CLAW_JOINTS = tuple(f"f{i}_{j}" for i in range(3) for j in ("abd", "prox", "dist"))
VALVE_JOINT = "valve_hinge"


def _wrap(x):
    """Wrap angles to ``[-pi, pi)`` (numpy or torch)."""
    return (x + math.pi) % (2 * math.pi) - math.pi


# --------------------------------------------------------------------------
# goal functions (vectorised torch, the env computes its own signals with them)
# --------------------------------------------------------------------------


def dclaw_angle_error(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
    """Signed wrapped angle ``achieved - desired`` in ``[-pi, pi]`` from ``(cos, sin)`` pairs.

    ``atan2(sin_a cos_g - cos_a sin_g, cos_a cos_g + sin_a sin_g)`` over the
    last axis. Works for any pair of goals (relabeled goals are achieved
    goals, so they are unit vectors too).

    Computed in float64 and returned in the inputs' (promoted) dtype: torch's
    vectorised and scalar ``atan2`` kernels differ by an ulp for some
    inputs, and the float64 detour makes the float32 result independent of
    the batch shape (the env evaluates one pair at a time, relabeling whole
    batches), so the env's signals are reproduced exactly.
    """
    dtype = torch.promote_types(achieved_goal.dtype, desired_goal.dtype)
    if not dtype.is_floating_point:
        dtype = torch.get_default_dtype()
    ca, sa = achieved_goal[..., 0].double(), achieved_goal[..., 1].double()
    cg, sg = desired_goal[..., 0].double(), desired_goal[..., 1].double()
    return torch.atan2(sa * cg - ca * sg, ca * cg + sa * sg).to(dtype)


def dclaw_distance_fn(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
    """Absolute wrapped valve angle error in radians (the paper's "final distance")."""
    return dclaw_angle_error(achieved_goal, desired_goal).abs()


def dclaw_success_fn(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
    """``|wrap(theta - target)| <= 0.1`` (inclusive, compared in the inputs' dtype)."""
    return dclaw_distance_fn(achieved_goal, desired_goal) <= SUCCESS_THRESHOLD


def dclaw_reward_fn(achieved_goal: Tensor, desired_goal: Tensor) -> Tensor:
    """``0`` on success, ``-1`` otherwise (float32)."""
    return dclaw_success_fn(achieved_goal, desired_goal).to(torch.float32) - 1.0


# --------------------------------------------------------------------------
# the gymnasium env
# --------------------------------------------------------------------------


def _gym():
    import gymnasium

    return gymnasium


class DClawTurnEnv(_gym().Env):
    """D'ClawTurn on the primitive MJCF model, driven through the ``mujoco`` bindings.

    Args:
        frame_skip: physics steps (2.5 ms each) per control step (default 40: 10 Hz).
        max_episode_steps: the episode is truncated after this many steps (80).
        render_mode: ``None`` or ``"rgb_array"`` (needs an OpenGL backend).
        width, height: size of rendered frames.

    ``reset(options=...)`` accepts ``valve_angle``, ``target_angle`` (radians)
    and ``claw_qpos`` (9 joint angles) to override the sampled start; the
    random draws happen either way, so seeded sequences do not shift.
    ``info`` carries ``is_success``, ``angle_error`` (the distance),
    ``valve_angle`` and ``target_angle``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        *,
        frame_skip: int = FRAME_SKIP,
        max_episode_steps: int = MAX_STEPS,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
    ) -> None:
        import mujoco

        gym = _gym()
        spaces = gym.spaces
        self._mj = mujoco
        self.model = mujoco.MjModel.from_xml_path(str(ASSET_PATH))
        self.data = mujoco.MjData(self.model)
        self.frame_skip = int(frame_skip)
        self.max_episode_steps = int(max_episode_steps)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}.")
        self.render_mode = render_mode
        self._width, self._height = width, height
        self._renderer = None

        m = self.model
        jid = [m.joint(name).id for name in CLAW_JOINTS]
        self._claw_qpos = np.array([m.jnt_qposadr[j] for j in jid])
        self._claw_qvel = np.array([m.jnt_dofadr[j] for j in jid])
        valve = m.joint(VALVE_JOINT).id
        self._valve_qpos = int(m.jnt_qposadr[valve])
        self._valve_qvel = int(m.jnt_dofadr[valve])
        self._target_mocap = int(m.body_mocapid[m.body("target").id])
        self._ctrl_lo = JOINT_RANGES[:, 0].copy()
        self._ctrl_hi = JOINT_RANGES[:, 1].copy()
        if not np.allclose(m.actuator_ctrlrange, JOINT_RANGES, atol=1e-6):
            raise RuntimeError("dclaw_turn.xml actuator ranges disagree with JOINT_RANGES.")

        self.action_space = spaces.Box(-1.0, 1.0, shape=(9,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(-np.inf, np.inf, shape=(21,), dtype=np.float32),
                "achieved_goal": spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32),
                "desired_goal": spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32),
            }
        )
        self._target = 0.0
        self._t = 0
        self._last_action = self.ctrl_to_action(RESET_POSE).astype(np.float32)

    # ---- helpers -------------------------------------------------------------
    def action_to_ctrl(self, action: np.ndarray) -> np.ndarray:
        """Map actions in ``[-1, 1]^9`` to joint position targets (rad)."""
        a = np.clip(np.nan_to_num(np.asarray(action, dtype=np.float64)), -1.0, 1.0)
        return self._ctrl_lo + 0.5 * (a + 1.0) * (self._ctrl_hi - self._ctrl_lo)

    def ctrl_to_action(self, ctrl: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`action_to_ctrl` (clipped to ``[-1, 1]``)."""
        a = (
            2.0
            * (np.asarray(ctrl, dtype=np.float64) - self._ctrl_lo)
            / (self._ctrl_hi - self._ctrl_lo)
        )
        return np.clip(a - 1.0, -1.0, 1.0)

    @property
    def valve_angle(self) -> float:
        """Current (unwrapped) valve angle in radians."""
        return float(self.data.qpos[self._valve_qpos])

    @property
    def target_angle(self) -> float:
        return float(self._target)

    def _get_obs(self) -> dict[str, np.ndarray]:
        theta = self.data.qpos[self._valve_qpos]
        ag = np.array([math.cos(theta), math.sin(theta)], dtype=np.float32)
        obs = np.concatenate(
            [
                self.data.qpos[self._claw_qpos],
                ag,
                [self.data.qvel[self._valve_qvel]],
                self._last_action,
            ]
        ).astype(np.float32)
        dg = np.array([math.cos(self._target), math.sin(self._target)], dtype=np.float32)
        return {"observation": obs, "achieved_goal": ag, "desired_goal": dg}

    @staticmethod
    def _evaluate(achieved_goal: np.ndarray, desired_goal: np.ndarray) -> tuple[bool, float]:
        # The very functions the task registers, on the float32 goals the env
        # returns: relabeling recomputes exactly the env's reward and success.
        ag = torch.from_numpy(achieved_goal)
        dg = torch.from_numpy(desired_goal)
        return bool(dclaw_success_fn(ag, dg)), float(dclaw_distance_fn(ag, dg))

    # ---- gymnasium API -------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        theta0 = float(self.np_random.uniform(*INIT_ANGLE_RANGE))
        target = float(self.np_random.uniform(*TARGET_ANGLE_RANGE))
        theta0 = float(options.pop("valve_angle", theta0))
        target = float(options.pop("target_angle", target))
        claw = np.asarray(options.pop("claw_qpos", RESET_POSE), dtype=np.float64)
        if options:
            raise ValueError(f"Unknown reset options: {sorted(options)}.")

        m, d = self.model, self.data
        self._mj.mj_resetData(m, d)
        d.qpos[self._claw_qpos] = claw
        d.qpos[self._valve_qpos] = theta0
        d.ctrl[:] = np.clip(claw, self._ctrl_lo, self._ctrl_hi)
        d.mocap_quat[self._target_mocap] = [math.cos(target / 2), 0.0, 0.0, math.sin(target / 2)]
        self._mj.mj_forward(m, d)
        self._target = target
        self._t = 0
        self._last_action = self.ctrl_to_action(d.ctrl).astype(np.float32)
        obs = self._get_obs()
        success, err = self._evaluate(obs["achieved_goal"], obs["desired_goal"])
        info = {
            "is_success": success,
            "angle_error": err,
            "valve_angle": theta0,
            "target_angle": target,
        }
        return obs, info

    def step(self, action):
        ctrl = self.action_to_ctrl(np.reshape(action, (9,)))
        self.data.ctrl[:] = ctrl
        self._mj.mj_step(self.model, self.data, nstep=self.frame_skip)
        self._last_action = self.ctrl_to_action(ctrl).astype(np.float32)
        self._t += 1
        obs = self._get_obs()
        success, err = self._evaluate(obs["achieved_goal"], obs["desired_goal"])
        truncated = self._t >= self.max_episode_steps
        info = {
            "is_success": success,
            "angle_error": err,
            "valve_angle": self.valve_angle,
            "target_angle": self._target,
        }
        return obs, float(success) - 1.0, False, truncated, info

    def compute_reward(self, achieved_goal, desired_goal, info=None) -> np.ndarray:
        """gymnasium-robotics style batched reward (numpy in, numpy out)."""
        ag = torch.as_tensor(np.asarray(achieved_goal, dtype=np.float32))
        dg = torch.as_tensor(np.asarray(desired_goal, dtype=np.float32))
        return dclaw_reward_fn(ag, dg).numpy()

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = self._mj.Renderer(self.model, self._height, self._width)
        self._renderer.update_scene(self.data, camera="fixed")
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


# --------------------------------------------------------------------------
# the TorchRL task
# --------------------------------------------------------------------------


def make_dclaw_turn(*, seed: int | None = None, device="cpu", **kwargs):
    """Build one TorchRL D'ClawTurn env (``kwargs`` go to :class:`DClawTurnEnv`)."""
    from torchrl.envs import GymWrapper

    env = GymWrapper(DClawTurnEnv(**kwargs), device=device)
    env.set_info_dict_reader(SuccessInfoReader())
    if seed is not None:
        env.set_seed(seed)
    return env


#: zero-argument factories of the raw gymnasium envs (for benchmarks).
RAW_FACTORIES = {"DClawTurn": DClawTurnEnv}


def _register_gym_id() -> None:
    gym = _gym()
    if GYM_ID not in gym.registry:
        gym.register(id=GYM_ID, entry_point=f"{__name__}:DClawTurnEnv")


_register_gym_id()

register_task(
    GoalTask(
        name="DClawTurn",
        make=make_dclaw_turn,
        obs_dim=21,
        goal_dim=2,
        action_dim=9,
        max_steps=MAX_STEPS,
        reward_fn=dclaw_reward_fn,
        success_fn=dclaw_success_fn,
        distance_fn=dclaw_distance_fn,
        return_offset=1.0,
        source=f"torchrl_gofar primitive MJCF re-creation (mujoco bindings), gymnasium id {GYM_ID}",
        notes=(
            "Not ROBEL's asset: geometry, masses and gains are this package's own; "
            "observation = claw qpos (9), cos/sin valve angle (2), valve velocity (1), "
            "last action (9); rewards {-1, 0} (paper: {0, 1}); 10 Hz control."
        ),
        tags=("mujoco", "dclaw", "recreation"),
    )
)


# --------------------------------------------------------------------------
# scripted expert
# --------------------------------------------------------------------------

_RHO_PUSH = 0.055  # fingertip radius while pushing (on the prongs' span)
_RHO_TRANSIT = 0.09  # fingertip radius while moving over (beyond the prong ends)
_Z_PUSH = PRONG_HEIGHT
_Z_TRANSIT = PRONG_HEIGHT + 0.025
_CONTACT = TIP_RADIUS + PRONG_RADIUS
_BETA_PUSH = _CONTACT / _RHO_PUSH  # tip-to-prong angle when touching at _RHO_PUSH
_BETA_READY = _BETA_PUSH + 0.15  # where a fingertip comes down behind a prong
_PSI_MAX = 1.45  # furthest fingertip angle from its finger's own direction
_SIG_END = _PSI_MAX + _BETA_PUSH - 0.1  # a prong further ahead cannot be pushed
_LEAD = 0.4  # most valve rotation asked per step
_TRANSIT_STEP = 0.5  # most fingertip rotation per step while moving over
_HOLD = 0.06  # inside this error, hold still


def _claw_fk(q: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Fingertip ``(u, t, z)`` per finger: radial and tangential in the finger's frame, height."""
    q0, q1, q2 = q.unbind(-1)
    a = -(PROX_LENGTH * torch.sin(q1) + DIST_LENGTH * torch.sin(q1 + q2))
    b = PROX_OFFSET + PROX_LENGTH * torch.cos(q1) + DIST_LENGTH * torch.cos(q1 + q2)
    return MOUNT_RADIUS + a, b * torch.sin(q0), ABD_HEIGHT - b * torch.cos(q0)


def _claw_ik(rho: Tensor, psi: Tensor, z: Tensor) -> Tensor:
    """Joint angles ``[..., 3]`` putting a fingertip at polar ``(rho, psi)`` (finger frame), height ``z``.

    Closed form (elbow-out branch); unreachable points give the nearest
    stretched pose. Not clipped to the joint ranges.
    """
    u, t = rho * torch.cos(psi), rho * torch.sin(psi)
    h = ABD_HEIGHT - z
    b = torch.hypot(t, h)
    q0 = torch.atan2(t, h)
    x, y = MOUNT_RADIUS - u, b - PROX_OFFSET
    l1, l2 = PROX_LENGTH, DIST_LENGTH
    cos_q2 = ((x * x + y * y - l1 * l1 - l2 * l2) / (2 * l1 * l2)).clamp(-1.0, 1.0)
    q2 = torch.acos(cos_q2)
    q1 = torch.atan2(x, y) - torch.atan2(l2 * torch.sin(q2), l1 + l2 * torch.cos(q2))
    return torch.stack([q0, q1, q2], dim=-1)


def dclaw_scripted_policy(
    observation_or_td: Tensor | TensorDictBase,
    desired_goal: Tensor | None = None,
    *,
    noise_std: float = 0.0,
    generator: torch.Generator | None = None,
) -> Tensor | TensorDictBase:
    """A scripted D'ClawTurn expert: all three fingers push the prongs towards the goal.

    Stateless and vectorised over any batch shape. Each fingertip, from the
    claw angles and the valve angle in the observation: if it sits low just
    behind a prong (in the direction of the goal) it pushes that prong on by
    up to 0.4 rad a step; otherwise it lifts (up 2.5 cm and out beyond the
    prong ends), moves over to just behind the rearmost prong it can reach,
    and comes down there. Inside 0.06 rad of the goal it holds still.
    Joint targets come from closed-form inverse kinematics of the model.

    Args:
        observation_or_td: the ``[..., 21]`` observation, or a tensordict with
            ``"observation"`` and ``"desired_goal"`` (its ``"action"`` is
            written and the tensordict returned, so it works as a rollout policy).
        desired_goal: ``[..., 2]`` ``(cos, sin)`` of the target (tensor input).
        noise_std: std of Gaussian noise added to the actions (then clipped).
        generator: torch generator for the noise.

    Returns:
        the ``[..., 9]`` float32 action in ``[-1, 1]``, or the tensordict.
    """
    td = None
    if isinstance(observation_or_td, TensorDictBase):
        td = observation_or_td
        obs, goal = td.get("observation"), td.get("desired_goal")
    else:
        obs, goal = observation_or_td, desired_goal
        if goal is None:
            raise ValueError("desired_goal is required when passing an observation tensor.")
    obs = obs.to(torch.float32)
    goal = goal.to(device=obs.device, dtype=torch.float32)
    batch = obs.shape[:-1]
    dev = obs.device

    q = obs[..., :9].reshape(*batch, 3, 3)
    theta = torch.atan2(obs[..., 10], obs[..., 9])
    err = dclaw_angle_error(goal, obs[..., 9:11])  # target - theta, wrapped
    sgn = torch.where(err >= 0, 1.0, -1.0)  # turning direction

    u, t, z = _claw_fk(q)  # [..., 3]
    rho_tip = torch.hypot(u, t)
    tip_sig = sgn[..., None] * torch.atan2(t, u)  # fingertip angle, in turning direction
    phi = torch.tensor(FINGER_ANGLES, device=dev)
    prongs = torch.arange(3, device=dev) * (2 * math.pi / 3)
    delta = _wrap(theta[..., None, None] + prongs - phi[:, None])  # [..., finger, prong]
    sig = sgn[..., None, None] * delta  # prong angles in turning direction
    gap = sig - tip_sig[..., None]  # how far each prong is ahead of the fingertip
    beta = (_CONTACT / rho_tip.clamp_min(0.03))[..., None]
    low = (z < _Z_PUSH + 0.012)[..., None]
    pushable = sig <= _SIG_END
    inf = torch.full_like(sig, math.inf)

    engaged_k = low & pushable & (gap >= 0.5 * beta) & (gap <= beta + 0.25)
    engaged = engaged_k.any(-1)
    sig_eng = torch.where(engaged_k, sig, inf).amin(-1)
    push_tau = torch.clamp(
        sig_eng.nan_to_num(0.0, posinf=0.0) + err.abs().clamp(max=_LEAD)[..., None] - _BETA_PUSH,
        max=_PSI_MAX,
    )

    ready_k = pushable & (sig - _BETA_READY >= -_PSI_MAX)
    sig_ready = torch.where(ready_k, sig, inf).amin(-1)
    tau_ready = (sig_ready - _BETA_READY).nan_to_num(0.0, posinf=0.0)
    near = (tip_sig - tau_ready).abs() < 0.12
    high = z > _Z_TRANSIT - 0.008
    tau_transit = tip_sig + (tau_ready - tip_sig).clamp(-_TRANSIT_STEP, _TRANSIT_STEP)

    rho_push = torch.full_like(z, _RHO_PUSH)
    rho_transit = torch.full_like(z, _RHO_TRANSIT)
    z_push = torch.full_like(z, _Z_PUSH)
    z_transit = torch.full_like(z, _Z_TRANSIT)
    # priority: push > come down > move over > lift
    tau = torch.where(high, tau_transit, tip_sig)
    rho = rho_transit
    zt = z_transit
    tau = torch.where(near, tau_ready, tau)
    rho = torch.where(near, rho_push, rho)
    zt = torch.where(near, z_push, zt)
    tau = torch.where(engaged, push_tau, tau)
    rho = torch.where(engaged, rho_push, rho)
    zt = torch.where(engaged, z_push, zt)

    q_target = _claw_ik(rho, sgn[..., None] * tau, zt)
    hold = (err.abs() < _HOLD)[..., None, None]
    q_target = torch.where(hold, q, q_target).reshape(*batch, 9)

    lo = torch.as_tensor(JOINT_RANGES[:, 0], dtype=torch.float32, device=dev)
    hi = torch.as_tensor(JOINT_RANGES[:, 1], dtype=torch.float32, device=dev)
    action = 2.0 * (q_target - lo) / (hi - lo) - 1.0
    if noise_std > 0:
        action = action + noise_std * torch.randn(
            action.shape, generator=generator, device=dev, dtype=action.dtype
        )
    action = action.clamp(-1.0, 1.0)
    if td is not None:
        td.set("action", action)
        return td
    return action


class DClawScriptedPolicy(TensorDictModuleBase):
    """:func:`dclaw_scripted_policy` as a TensorDict module (a rollout / collector policy).

    Reads ``"observation"`` and ``"desired_goal"``, writes ``"action"``.

    Args:
        noise_std: std of Gaussian action noise (then clipped to ``[-1, 1]``).
        seed: seeds the module's own noise generator (``None``: torch's global RNG).
    """

    in_keys = ["observation", "desired_goal"]
    out_keys = ["action"]

    def __init__(self, noise_std: float = 0.0, seed: int | None = None) -> None:
        super().__init__()
        self.noise_std = float(noise_std)
        self.generator = None
        if seed is not None:
            self.generator = torch.Generator().manual_seed(int(seed))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return dclaw_scripted_policy(tensordict, noise_std=self.noise_std, generator=self.generator)
