"""Scripted expert policies for the Fetch tasks (vectorised, stateless).

Each expert is a plain ``nn.Module``-free callable usable as a TorchRL policy:
``policy(tensordict)`` reads ``observation`` and ``desired_goal`` and writes
``action`` in ``[-1, 1]^4`` (``dx, dy, dz`` end-effector displacement and the
gripper command: ``+1`` opens, ``-1`` closes). The phase of each controller is
inferred from the observation alone, so the experts are stateless and run on
any batch of environments.

Fetch observation layout (gymnasium-robotics ``fetch_env._get_obs``):
``grip_pos 0:3, object_pos 3:6, object_rel_pos 6:9, gripper_state 9:11,
object_rot 11:14, object_velp 14:17, object_velr 17:20, grip_velp 20:23,
gripper_vel 23:25`` (FetchReach: ``grip_pos 0:3, gripper_state 3:5,
grip_velp 5:8, gripper_vel 8:10``).

Success rates over 200+ seeds are measured by ``benchmarks/expert_success.py``
and listed in ``docs/data.md``. FetchSlide's and HandReach's experts live in
:mod:`~torchrl_gofar.data.expert_fetchslide` and :mod:`~torchrl_gofar.data.expert_handreach`
(they need a calibration table and a private MuJoCo model).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import Tensor

__all__ = [
    "ActionFunctionPolicy",
    "EXPERT_TASKS",
    "FetchPickAndPlaceExpert",
    "FetchPushExpert",
    "FetchReachExpert",
    "RandomPolicy",
    "SCRIPTED_EXPERTS",
    "scripted_expert",
]


class _Expert:
    """Base: ``__call__(td)`` writes ``td["action"] = self.act(obs, goal)``."""

    def __init__(self, noise: float = 0.0, generator: torch.Generator | None = None) -> None:
        if noise < 0:
            raise ValueError(f"noise must be non-negative, got {noise}.")
        self.noise = float(noise)
        self.generator = generator

    def act(self, observation: Tensor, goal: Tensor) -> Tensor:
        raise NotImplementedError

    def action(self, observation: Tensor, goal: Tensor) -> Tensor:
        """The action :meth:`__call__` writes: :meth:`act`, plus the noise, clamped to [-1, 1]."""
        action = self.act(observation, goal)
        if self.noise:
            action = action + self.noise * torch.randn(
                action.shape, generator=self.generator, device=action.device, dtype=action.dtype
            )
        return action.clamp(-1, 1)

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self.action(tensordict.get("observation"), tensordict.get("desired_goal"))
        tensordict.set("action", action)
        return tensordict

    def __repr__(self) -> str:
        return f"{type(self).__name__}(noise={self.noise})"


def _move(delta: Tensor, gain: float) -> Tensor:
    return (gain * delta).clamp(-1, 1)


class FetchReachExpert(_Expert):
    """P-controller on the gripper position: ``a = clip(gain * (g - grip))``."""

    def __init__(self, gain: float = 10.0, **kwargs) -> None:
        super().__init__(**kwargs)
        self.gain = gain

    def act(self, observation: Tensor, goal: Tensor) -> Tensor:
        grip = observation[..., 0:3]
        move = _move(goal - grip, self.gain)
        return torch.cat([move, torch.zeros_like(move[..., :1])], -1)


class FetchPushExpert(_Expert):
    """Go behind the object (seen from the goal), then push it to the goal.

    Phases, chosen per environment from the observation:

    1. not behind the object: rise to a safe height, move above a point
       ``offset`` behind the object on the goal-object line, descend to table
       height (so the object is never knocked on the way);
    2. behind it and low (or already pushing, i.e. touching it on the line):
       move towards the point where the gripper touches the object once the
       object sits on the goal, pushing it along.
    """

    def __init__(
        self,
        gain: float = 10.0,
        offset: float = 0.075,
        lift: float = 0.08,
        tolerance: float = 0.015,
        contact: float = 0.035,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        self.gain, self.offset, self.lift = gain, offset, lift
        self.tolerance, self.contact = tolerance, contact

    def act(self, observation: Tensor, goal: Tensor) -> Tensor:
        grip, obj = observation[..., 0:3], observation[..., 3:6]
        z_obj = obj[..., 2:3]
        flat = torch.ones_like(obj)
        flat[..., 2] = 0
        to_goal = (goal - obj) * flat
        direction = to_goal / to_goal.norm(dim=-1, keepdim=True).clamp(min=1e-6)
        behind = obj - self.offset * direction
        planar_err = ((behind - grip) * flat).norm(dim=-1, keepdim=True)
        low = (grip[..., 2:3] - z_obj).abs() < self.tolerance
        # pushing: the object is just ahead of the gripper on the push line
        rel = (obj - grip) * flat
        along = (rel * direction).sum(-1, keepdim=True)
        lateral = (rel - along * direction).norm(dim=-1, keepdim=True)
        in_corridor = (along > 0) & (along < self.offset + 0.01) & (lateral < 0.02)
        pushing = low & ((planar_err < self.tolerance) | in_corridor)

        safe_z = z_obj + self.lift
        high_enough = grip[..., 2:3] > safe_z - self.tolerance
        rise = torch.cat([grip[..., :2], safe_z], -1)
        over_behind = torch.cat([behind[..., :2], safe_z], -1)
        descend = torch.cat([behind[..., :2], z_obj], -1)
        approach = torch.where(
            planar_err > self.tolerance, torch.where(high_enough, over_behind, rise), descend
        )
        push = goal - self.contact * direction
        push = torch.cat([push[..., :2], z_obj], -1)
        target = torch.where(pushing, push, approach)
        # object on the goal: back off upwards without touching it again
        arrived = to_goal.norm(dim=-1, keepdim=True) < 0.5 * self.tolerance + 0.01
        target = torch.where(arrived, rise, target)
        move = _move(target - grip, self.gain)
        return torch.cat([move, -torch.ones_like(move[..., :1])], -1)


class FetchPickAndPlaceExpert(_Expert):
    """Approach above the object, descend open, grasp, lift, carry to the goal."""

    def __init__(
        self,
        gain: float = 10.0,
        hover: float = 0.05,
        grasp_tol: float = 0.01,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        self.gain, self.hover, self.grasp_tol = gain, hover, grasp_tol

    def act(self, observation: Tensor, goal: Tensor) -> Tensor:
        grip, obj = observation[..., 0:3], observation[..., 3:6]
        finger_width = observation[..., 9:11].sum(-1, keepdim=True)
        rel = obj - grip
        planar = rel[..., :2].norm(dim=-1, keepdim=True)
        height = rel[..., 2:3]
        # the object sits between the fingers (grasp position)
        at_object = (planar < self.grasp_tol) & (height.abs() < self.grasp_tol)
        # holding: gripper closed on the object (fingers neither open nor shut)
        holding = (planar < 0.02) & (height.abs() < 0.02) & (finger_width < 0.06)
        above = obj.clone()
        above[..., 2:3] = obj[..., 2:3] + self.hover
        # far in the plane: go above the object; above it: descend
        approach = torch.where(planar > self.grasp_tol, above, obj)
        target = torch.where(holding, goal, approach)
        move = _move(target - grip, self.gain)
        close = at_object | holding
        gripper = torch.where(close, -torch.ones_like(planar), torch.ones_like(planar))
        return torch.cat([move, gripper], -1)


class RandomPolicy(_Expert):
    """Uniform actions in ``[-1, 1]^action_dim`` (the behaviour of random datasets)."""

    def __init__(self, action_dim: int, generator: torch.Generator | None = None) -> None:
        super().__init__(generator=generator)
        self.action_dim = int(action_dim)

    def act(self, observation: Tensor, goal: Tensor) -> Tensor:
        shape = (*observation.shape[:-1], self.action_dim)
        return torch.rand(shape, generator=self.generator, device=observation.device) * 2 - 1

    def __repr__(self) -> str:
        return f"RandomPolicy(action_dim={self.action_dim})"


#: task name -> scripted expert class
SCRIPTED_EXPERTS = {
    "FetchReach": FetchReachExpert,
    "FetchPush": FetchPushExpert,
    "FetchPickAndPlace": FetchPickAndPlaceExpert,
}


class ActionFunctionPolicy(_Expert):
    """Wrap ``fn(observation, desired_goal) -> action`` as a policy (picklable if fn is)."""

    def __init__(self, fn, **kwargs) -> None:
        super().__init__(**kwargs)
        self.fn = fn

    def act(self, observation: Tensor, goal: Tensor) -> Tensor:
        return self.fn(observation, goal)

    def __repr__(self) -> str:
        return f"ActionFunctionPolicy({getattr(self.fn, '__name__', self.fn)})"


#: every task with a scripted expert: the Fetch ones above; FetchSlide's calibrated
#: strike and HandReach's inverse kinematics, in their own modules (expert_fetchslide,
#: expert_handreach, which build on this one); the D'ClawTurn re-creation's and
#: dm-control reacher's, defined next to their envs
EXPERT_TASKS = (*SCRIPTED_EXPERTS, "FetchSlide", "HandReach", "DClawTurn", "DMCReacher")


def scripted_expert(task: str, noise: float = 0.0, seed: int | None = None):
    """The scripted expert policy of ``task`` (see :data:`EXPERT_TASKS`).

    ``noise``: std of i.i.d. Gaussian noise added to every action (then clipped to
    ``[-1, 1]``), drawn from a generator seeded with ``seed`` (``None``: torch's global
    RNG), e.g. to make an expert less consistent than the script (a trained agent's data
    varies more).
    """
    if noise < 0:
        raise ValueError(f"noise must be non-negative, got {noise}.")
    generator = torch.Generator().manual_seed(int(seed)) if noise and seed is not None else None
    kwargs = {"noise": noise, "generator": generator} if noise else {}
    if task in SCRIPTED_EXPERTS:
        return SCRIPTED_EXPERTS[task](**kwargs)
    if task == "FetchSlide":
        from torchrl_gofar.data.expert_fetchslide import FetchSlideExpert

        return FetchSlideExpert(**kwargs)
    if task == "HandReach":
        from torchrl_gofar.data.expert_handreach import HandReachExpert

        return HandReachExpert(**kwargs)
    if task == "DClawTurn":
        from torchrl_gofar.envs.dclaw import DClawScriptedPolicy

        return DClawScriptedPolicy(noise_std=noise, seed=seed if noise else None)
    if task == "DMCReacher":
        from torchrl_gofar.envs.dm_control_tasks import reacher_scripted_action

        if noise:
            raise ValueError("the DMCReacher scripted expert takes no action noise")
        return ActionFunctionPolicy(reacher_scripted_action)
    raise ValueError(
        f"No scripted expert for {task!r} (experts exist for {list(EXPERT_TASKS)}); "
        "train one (recipes/train_her_expert.py) and pass the policy instead."
    )
