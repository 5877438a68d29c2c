"""Scripted FetchSlide expert: one calibrated strike (stateless, vectorised).

FetchSlide's goal lies out of the arm's reach, so the puck must be struck
and left to slide. Everything below was measured in FetchSlide-v4
(gymnasium-robotics 1.4.2, mujoco 3.11). ``benchmarks/fetchslide_calibration.py``
re-measures the numbers.

**Env facts.** An action moves the mocap target by ``0.05 * a`` metres per
step (``dt = 0.04`` s). ``object_velp`` in the observation is the puck's
velocity *relative to the gripper* times ``dt``, so the puck's own velocity is
``(obs[14:16] + obs[20:22]) / dt``. The gripper trails the mocap by about
0.03 s of its own velocity. A PD law ``a = 20 (target - grip - 0.3 grip_velp)``,
tuned on step responses, settles within 3 mm in about 5 steps. From rest, the
gripper's first step covers about 60 % of the mocap's: 0.65-0.76 m/s for a
unit command. The clip is per component, so a ``(1, 1)`` command reaches
1.0 m/s. The gripper slows near the edge of its reach (x > 1.15 m).

**Sliding law.** MuJoCo's default friction cone is pyramidal, so the friction
force of the table (``mu = 0.1``) on the puck lies in a diamond, not a disc:
``u = vx + vy`` and ``w = vx - vy`` each slow down at the same rate
``decel = mu g = 0.98`` m/s^2 until they reach zero. Measured: while
``|vx| > |vy|`` only ``vx`` falls (by 0.039 m/s per step) and ``vy`` stays
constant; after that both fall at half that rate. So a puck released
at ``v`` stops after ``stop_displacement(v)``, and
:func:`release_velocity` inverts it. The release direction therefore
differs from the puck-to-goal direction, except along the axes and the
diagonals.

**Controller.** Each step it picks one of these branches from the observation
alone:

1. *hold*: if the puck is sliding (faster than 0.03 m/s and not being
   struck), or lies within ``done_radius`` of the goal, the gripper stops and
   rises to ``safe_z``;
2. *approach*: otherwise it goes to the strike start pose. That pose is
   behind the puck along the release direction ``n``, with the leading
   corner of the closed fingers ``gap`` (2 cm) short of the puck's rim, so
   the contact normal is ``n``. The gripper goes straight there at table
   height when that path clears the puck, and otherwise circles the puck at
   7.5 cm;
3. *strike*: once it is settled at the start pose (within 1.5 mm, slower than
   3 cm/s), it moves along ``n`` with the command that gives the required
   release speed. It keeps a 1.5 mm lateral correction and goes on until the
   puck leaves faster than the gripper. Then branch 1 takes over. If the puck
   stops short within reach, the same branches strike it again.

**Calibration** (command -> release speed, :data:`SPEED_TABLE`). The
command is the action's planar norm during the strike. The release speed is
the one whose slide matches the measured rest displacement. The table came
from 64 strikes per command, seeds 400-463. Per command, the release speed
spreads by 1-3 % (std). The release direction is off by 0.1 +- 0.9 degrees,
and by up to 4 degrees (std) at commands >= 0.8 because of a few outliers.
The same slides give a deceleration of 0.988 m/s^2. At full command the
fastest release is about 1.11 m/s, i.e. a slide of about 0.63 m along an
axis. The farthest goals (16 % of them) need up to 1.24 m/s. The expert
falls short on those; a 200-seed check won about a quarter of them, against
98 % of the goals within its speed.

**Measured success** (200 episodes, 9 minutes on 2 busy cores)::

    evaluate(FetchSlideExpert(), "FetchSlide", episodes=200, seed=0, num_envs=2)
    # success_rate 0.865, final_distance 0.029 +- 0.033 m
    # RandomPolicy(4) on the same episodes: success_rate 0.005, final_distance 0.491 m

Example:

>>> import torch
>>> from torchrl_gofar.data.experts.fetch_slide import (
...     FetchSlideExpert, release_velocity, stop_displacement)
>>> expert = FetchSlideExpert()
>>> obs = torch.zeros(2, 25)
>>> obs[:, 0:3] = torch.tensor([1.0, 0.75, 0.42])  # gripper
>>> obs[:, 3:6] = torch.tensor([1.1, 0.75, 0.42])  # puck, at rest
>>> goal = torch.tensor([[1.6, 0.75, 0.42], [1.5, 0.95, 0.42]])
>>> action = expert.act(obs, goal)
>>> action.shape, bool(action.abs().max() <= 1)
(torch.Size([2, 4]), True)
>>> v = release_velocity(torch.tensor([0.4, 0.1]), decel=0.98)
>>> torch.allclose(stop_displacement(v, decel=0.98), torch.tensor([0.4, 0.1]))
True
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchrl_gofar.data.experts.base import _Expert, register_expert

__all__ = ["FetchSlideExpert", "SPEED_TABLE", "release_velocity", "stop_displacement"]

#: seconds per env step (20 substeps of 2 ms)
DT = 0.04
#: puck radius (m), ``slide.xml``
PUCK_RADIUS = 0.025
#: planar box of the closed fingers around ``grip_pos`` (x-, x+, y-, y+), metres: the
#: finger geoms' extent, with the three leading faces refitted from strike directions
FINGERS = (-0.0165, 0.0130, -0.0153, 0.0154)
#: strike command (planar action norm) -> puck release speed (m/s), measured
SPEED_TABLE = (
    (0.2, 0.229),
    (0.3, 0.337),
    (0.35, 0.406),
    (0.4, 0.531),
    (0.45, 0.565),
    (0.5, 0.586),
    (0.6, 0.630),
    (0.65, 0.679),
    (0.7, 0.747),
    (0.75, 0.821),
    (0.8, 0.888),
    (0.85, 0.950),
    (0.9, 1.018),
    (0.95, 1.069),
    (1.0, 1.115),
)


def stop_displacement(velocity: Tensor, decel: float = 0.98) -> Tensor:
    """Planar displacement of a puck sliding from ``velocity`` (m/s, ``[..., 2]``) to rest.

    Pyramidal friction: ``vx + vy`` and ``vx - vy`` each decay at ``decel``.
    """
    u = velocity[..., 0] + velocity[..., 1]
    w = velocity[..., 0] - velocity[..., 1]
    su, sw = u * u.abs() / (2 * decel), w * w.abs() / (2 * decel)
    return torch.stack([(su + sw) / 2, (su - sw) / 2], -1)


def release_velocity(displacement: Tensor, decel: float = 0.98) -> Tensor:
    """Inverse of :func:`stop_displacement`: the velocity that slides ``displacement``."""
    su = displacement[..., 0] + displacement[..., 1]
    sw = displacement[..., 0] - displacement[..., 1]
    u = su.sign() * (2 * decel * su.abs()).sqrt()
    w = sw.sign() * (2 * decel * sw.abs()).sqrt()
    return torch.stack([(u + w) / 2, (u - w) / 2], -1)


def _interp(x: Tensor, xs: Tensor, ys: Tensor) -> Tensor:
    """Piecewise-linear interpolation of the points ``(xs, ys)`` at ``x`` (clamped)."""
    x = x.clamp(float(xs[0]), float(xs[-1])).contiguous()
    i = torch.searchsorted(xs, x).clamp(1, len(xs) - 1)
    x0, x1, y0, y1 = xs[i - 1], xs[i], ys[i - 1], ys[i]
    return y0 + (y1 - y0) * (x - x0) / (x1 - x0)


def _box_distance(point: Tensor) -> Tensor:
    """Planar distance from ``point`` (relative to ``grip_pos``) to the finger box."""
    x_lo, x_hi, y_lo, y_hi = FINGERS
    dx = (x_lo - point[..., 0:1]).clamp(min=0) + (point[..., 0:1] - x_hi).clamp(min=0)
    dy = (y_lo - point[..., 1:2]).clamp(min=0) + (point[..., 1:2] - y_hi).clamp(min=0)
    return (dx * dx + dy * dy).sqrt()


def _cross(a: Tensor, b: Tensor) -> Tensor:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


class FetchSlideExpert(_Expert):
    """Strike the puck at the speed and direction that slide it onto the goal.

    See the module docstring for the branches and the measured calibration.

    Args:
        decel: deceleration of the sliding puck (m/s^2) for the pyramidal law.
        gap: run-up from the strike start pose to contact (m). 2 cm gives the
            fastest strikes, and :data:`SPEED_TABLE` was measured with it.
        tolerance: how close the gripper must be to the start pose before it strikes (m).
        done_radius: the puck is left alone once it is this close to the goal (m).
        speed_scale: multiplies the required release speed before the table look-up.
        fixed_command: strike with this command whatever the distance; used
            for calibration (``benchmarks/fetchslide_calibration.py``).
        table_z: gripper height while approaching and striking (m).
        safe_z: gripper height while it holds or passes over the puck (m).
        **kwargs: ``noise`` / ``generator`` of the expert base.
    """

    def __init__(
        self,
        decel: float = 0.98,
        gap: float = 0.02,
        tolerance: float = 0.0015,
        done_radius: float = 0.045,
        speed_scale: float = 1.0,
        fixed_command: float | None = None,
        table_z: float = 0.425,
        safe_z: float = 0.49,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        self.decel, self.gap, self.tolerance = float(decel), float(gap), float(tolerance)
        self.done_radius, self.speed_scale = float(done_radius), float(speed_scale)
        self.fixed_command = fixed_command
        self.table_z, self.safe_z = float(table_z), float(safe_z)
        # PD gains on the gripper, circling radius / step, clearance of a straight path
        self.gain, self.lag = 20.0, 0.3
        self.orbit_radius, self.orbit_step, self.clear_radius = 0.075, 0.06, 0.052

    def plan(self, observation: Tensor, goal: Tensor) -> dict[str, Tensor]:
        """The strike for the puck where it lies.

        It returns ``direction`` (unit, ``[..., 2]``), ``speed`` (the release
        speed it needs), ``command`` (the action norm for that speed),
        ``start`` (the gripper's start pose), ``contact`` (puck minus gripper
        at contact) and ``displacement`` (goal minus puck).
        """
        puck = observation[..., 3:5]
        disp = goal[..., :2] - puck
        v = release_velocity(disp, self.decel)
        speed = v.norm(dim=-1, keepdim=True)
        n = v / speed.clamp(min=1e-6)
        x_lo, x_hi, y_lo, y_hi = FINGERS
        corner = torch.stack(
            [
                torch.where(n[..., 0] >= 0, x_hi, x_lo).to(n.dtype),
                torch.where(n[..., 1] >= 0, y_hi, y_lo).to(n.dtype),
            ],
            -1,
        )
        # the leading finger corner meets the rim where the rim's normal is n
        contact = PUCK_RADIUS * n + corner
        if self.fixed_command is None:
            table = torch.tensor(SPEED_TABLE, dtype=speed.dtype, device=speed.device)
            xs, ys = table[:, 1].contiguous(), table[:, 0].contiguous()
            command = _interp(speed * self.speed_scale, xs, ys)
        else:
            command = torch.full_like(speed, float(self.fixed_command))
        return {
            "direction": n,
            "speed": speed,
            "command": command,
            "start": puck - contact - self.gap * n,
            "contact": contact,
            "displacement": disp,
        }

    def act(self, observation: Tensor, goal: Tensor) -> Tensor:
        """Actions ``[..., 4]`` in ``[-1, 1]`` for observations ``[..., 25]``, goals ``[..., 3]``."""
        grip, grip_z, puck = observation[..., 0:2], observation[..., 2:3], observation[..., 3:5]
        v_puck = (observation[..., 14:16] + observation[..., 20:22]) / DT
        plan = self.plan(observation, goal)
        n = plan["direction"]
        striking = self._striking(observation, plan, v_puck)
        moving = v_puck.norm(dim=-1, keepdim=True) > 0.03
        done = plan["displacement"].norm(dim=-1, keepdim=True) < self.done_radius
        table, safe = torch.full_like(grip_z, self.table_z), torch.full_like(grip_z, self.safe_z)
        # approach: straight to the start pose if that path clears the puck, else circle it
        start = plan["start"]
        seg = start - grip
        t = ((puck - grip) * seg).sum(-1, keepdim=True) / (seg * seg).sum(-1, keepdim=True)
        t = t.nan_to_num(1.0).clamp(0, 1)
        clearance = (grip + t * seg - puck).norm(dim=-1, keepdim=True)
        blocked = (clearance < self.clear_radius) & (t < 0.999)
        target = torch.where(blocked, puck + self._orbit(grip - puck, -n), start)
        over = _box_distance(puck - grip) < PUCK_RADIUS + 0.004
        approach = self._pd(torch.cat([target, torch.where(over, safe, table)], -1), observation)
        perp = torch.stack([-n[..., 1], n[..., 0]], -1)
        lateral = ((puck - grip - plan["contact"]) * perp).sum(-1, keepdim=True)
        strike_xy = plan["command"] * n + self.gain * lateral * perp
        strike = torch.cat([strike_xy, self.gain * (table - grip_z)], -1)
        hold = self._pd(torch.cat([grip, safe], -1), observation)
        move = torch.where(striking, strike, approach)
        move = torch.where((moving & ~striking) | done, hold, move).clamp(-1, 1)
        return torch.cat([move, torch.zeros_like(grip_z)], -1)

    def _striking(self, observation: Tensor, plan: dict[str, Tensor], v_puck: Tensor) -> Tensor:
        """Settled at the start pose, or swinging towards the puck that has not left yet."""
        grip, grip_z, vel = observation[..., 0:2], observation[..., 2:3], observation[..., 20:22]
        n = plan["direction"]
        perp = torch.stack([-n[..., 1], n[..., 0]], -1)
        q = observation[..., 3:5] - grip - plan["contact"]
        along = (q * n).sum(-1, keepdim=True)
        lateral = (q * perp).sum(-1, keepdim=True).abs()
        v_grip = (vel * n).sum(-1, keepdim=True) / DT
        at_rest = (vel.norm(dim=-1, keepdim=True) / DT < 0.03) & (
            v_puck.norm(dim=-1, keepdim=True) < 0.03
        )
        at_start = ((along - self.gap).abs() < self.tolerance) & (lateral < self.tolerance)
        # (an approach that reaches the start pose while moving is no strike)
        swinging = (
            (v_grip > 0.44 * plan["command"])
            & ((v_puck * n).sum(-1, keepdim=True) < v_grip + 0.05)
            & (along > -0.01)
            & (along < self.gap + self.tolerance)
            & (lateral < 0.006)
        )
        low = (grip_z - self.table_z).abs() < 0.01
        return low & ((at_start & at_rest) | swinging)

    def _pd(self, target: Tensor, observation: Tensor) -> Tensor:
        """Move the gripper to ``target`` (PD law: the gripper lags the mocap)."""
        return self.gain * (target - observation[..., 0:3] - self.lag * observation[..., 20:23])

    def _orbit(self, rel: Tensor, behind: Tensor) -> Tensor:
        """The point ``orbit_step`` further round the puck towards ``behind`` (relative)."""
        phi = torch.atan2(_cross(behind, rel), (rel * behind).sum(-1))
        step = self.orbit_step / self.orbit_radius
        phi = phi - phi.sign() * phi.abs().clamp(max=step)
        c, s = phi.cos(), phi.sin()
        x = behind[..., 0] * c - behind[..., 1] * s
        y = behind[..., 0] * s + behind[..., 1] * c
        return self.orbit_radius * torch.stack([x, y], -1)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(noise={self.noise}, fixed_command={self.fixed_command})"


register_expert("FetchSlide", FetchSlideExpert.scripted)
