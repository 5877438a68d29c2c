"""Scripted experts of the Fetch tasks Reach, Push and PickAndPlace (vectorised, stateless).

Each reads ``observation`` and ``desired_goal`` and writes ``action`` in
``[-1, 1]^4`` (``dx, dy, dz`` end-effector displacement and the gripper
command: ``+1`` opens, ``-1`` closes). The phase of each controller is
inferred from the observation alone, so the experts are stateless and run on
any batch of environments.

Fetch observation layout (gymnasium-robotics ``fetch_env._get_obs``):
``grip_pos 0:3, object_pos 3:6, object_rel_pos 6:9, gripper_state 9:11,
object_rot 11:14, object_velp 14:17, object_velr 17:20, grip_velp 20:23,
gripper_vel 23:25`` (FetchReach: ``grip_pos 0:3, gripper_state 3:5,
grip_velp 5:8, gripper_vel 8:10``).

Success rates over 200+ seeds are measured by ``benchmarks/expert_success.py``
and listed in ``docs/data.md``. FetchSlide's expert is in
:mod:`~torchrl_gofar.data.experts.fetch_slide` (it needs a calibration table).
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchrl_gofar.data.experts.base import _Expert, register_expert

__all__ = ["FetchPickAndPlaceExpert", "FetchPushExpert", "FetchReachExpert"]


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


register_expert("FetchReach", FetchReachExpert.scripted)
register_expert("FetchPush", FetchPushExpert.scripted)
register_expert("FetchPickAndPlace", FetchPickAndPlaceExpert.scripted)
