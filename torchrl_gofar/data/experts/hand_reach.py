"""Scripted HandReach expert: contact-aware inverse kinematics on a private MuJoCo model.

The paper collected its HandReach expert data with a trained DDPG+HER agent;
:class:`HandReachExpert` is a non-learned replacement. It is stateless (all it
needs is read from the observation) and vectorised over any batch of envs.

**What the task is** (gymnasium-robotics 1.4.2, ``HandReach-v3``, mujoco 3.11,
read from ``envs/shadow_dexterous_hand/{reach,hand_env}.py`` and
``envs/assets/hand/{reach,shared}.xml``):

* observation (63): the 24 hand joint positions (model ``qpos`` order, the
  joints are the model's only ones), their 24 velocities, the 5 fingertip
  positions (sites ``robot0:S_{ff,mf,rf,lf,th}tip``, also the achieved goal);
* action (20) in ``[-1, 1]``: absolute position-servo targets,
  ``ctrl = center + action * half_range`` of each actuator's ``ctrlrange``
  (then clipped to it); the servos are joint transmissions (gear 1) with
  ``kp = 1`` (``kp = 5`` at the wrist) and no derivative term;
* the 4 distal (DIP) finger joints are not actuated: a fixed tendon
  (``T_{FF,MF,RF,LF}J1c``, range +-0.001) keeps ``0.00705 q_DIP - 0.00805 q_PIP``
  within +-0.001, i.e. the DIP follows the PIP (factor 1.142) within a window
  of +-0.142 rad;
* joint limits have ``margin = 0.01``: a limit pushes back from 0.01 rad inside
  the range, so the joints settle about 0.0096 rad inside when driven to the edge;
* success: ``||achieved - desired||_2 < 0.01`` over the whole 15-d vector
  (stricter than a 1 cm mean fingertip distance). The goal moves the thumb and
  one other fingertip to 5 mm on either side of a meeting point (or, 10% of the
  time, keeps the initial fingertips); episodes last 50 steps.

**The controller**, per environment and step:

1. set the private model's ``qpos`` to the observed joints and plan, in the
   20-d space ``z`` of actuator lengths, with ``dq = S dz``. ``S`` solves
   ``[actuator moment; coupling-tendon Jacobian] dq = [dz; 0]``: each actuator
   moves its own coordinate and the coupled DIP joints follow their PIP
   (keeping their observed offset in the window);
2. up to ``iterations`` damped Gauss-Newton steps on the 15 fingertip errors
   (stacked ``mj_jacSite`` Jacobians times ``S``), with bounds on ``z`` (the
   servo ranges shrunk by the limit margin) handled by an active set, a
   ``max_step`` clamp, and one extra row per fingertip contact pair closer
   than ``clearance`` (the model's explicit contact pairs, found by
   ``mj_collision``; the row asks the pair's distance to grow back to
   ``clearance``, so the plan never presses the thumb into the finger it
   meets);
3. command the converged plan ``z*`` directly (the servos track it), plus the
   gravity offset ``S^T qfrc_bias(q*) / kp`` (the servos have no integral term:
   without it the wrist sags 0.08 rad and success drops to 0).

It is a plan to the final joint configuration, re-solved every step from the
observed state (closed loop). Its linear algebra (numpy's ``@`` and
``np.linalg.solve``) runs in OpenBLAS, whose kernels differ per CPU family, and
the closed loop amplifies their rounding: the same seed gives other episodes
under ``OPENBLAS_CORETYPE=Haswell`` than under ``SkylakeX``. The committed
``HandReach-mix-1M`` is the ``SkylakeX`` kernels' (``docs/data.md``).
Measured with one torch thread by::

    python benchmarks/handreach_expert.py --episodes 200 --seed 0 --num-envs 2

i.e. ``evaluate(HandReachExpert(), "HandReach", episodes=200, seed=0,
num_envs=2)``: success rate 0.94, mean final distance 0.0063 (random actions:
0.0 and 0.130); the policy takes about 1.6 ms of CPU time per env step. Every
failure (12 here; 16 over seeds 0-199 of the raw env) is a goal for the ring
finger whose best fit within the margin-shrunk joint limits misses by more
than 0.01 (the planned fingertips miss by 0.010-0.015; a multi-start bounded
least-squares fit found nothing better on the five such seeds checked).
Ablations (first 100 of those
episodes, default 0.93): no gravity offset 0.0, no contact rows 0.88, 3 or 1
Gauss-Newton iterations per step 0.93 / 0.92.

Example:
    >>> import torch
    >>> expert = HandReachExpert(iterations=2)
    >>> obs, goal = torch.zeros(3, 63), torch.zeros(3, 15)
    >>> expert.act(obs, goal).shape
    torch.Size([3, 20])
"""

from __future__ import annotations

import importlib.util
import os

import numpy as np
import torch
from torch import Tensor

from torchrl_gofar.data.experts.base import _Expert, register_expert

__all__ = ["FINGERTIP_SITES", "HandReachExpert", "hand_reach_xml_path"]

#: the fingertip sites of the achieved goal, in goal order (reach.py FINGERTIP_SITE_NAMES)
FINGERTIP_SITES = (
    "robot0:S_fftip",
    "robot0:S_mftip",
    "robot0:S_rftip",
    "robot0:S_lftip",
    "robot0:S_thtip",
)
OBS_DIM, GOAL_DIM, ACTION_DIM, NUM_JOINTS = 63, 15, 20, 24
#: fixed tendons coupling each unactuated DIP joint to its PIP joint (shared.xml)
_COUPLING_TENDONS = tuple(f"robot0:T_{f}J1c" for f in ("FF", "MF", "RF", "LF"))


def hand_reach_xml_path() -> str:
    """The XML file HandReach loads (``gymnasium_robotics/envs/assets/hand/reach.xml``).

    Found without importing gymnasium_robotics (whose import is slow and noisy).
    """
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError(
            "HandReachExpert needs gymnasium-robotics (pip install gymnasium-robotics)."
        )
    root = list(spec.submodule_search_locations)[0]
    return os.path.join(root, "envs", "assets", "hand", "reach.xml")


class _HandModel:
    """A private MjModel / MjData of the hand and the constant maps the planner needs."""

    def __init__(self, xml_path: str, contact_margin: float) -> None:
        import mujoco

        self.mj = mujoco
        m = self.model = mujoco.MjModel.from_xml_path(xml_path)
        d = self.data = mujoco.MjData(m)
        if m.nq != NUM_JOINTS or m.nv != NUM_JOINTS or m.nu != ACTION_DIM:
            raise ValueError(f"unexpected hand model: nq={m.nq}, nv={m.nv}, nu={m.nu}")
        if np.any(m.actuator_trntype != mujoco.mjtTrn.mjTRN_JOINT):
            raise ValueError("the planner assumes joint-transmission actuators")
        self.sites = np.array([m.site(name).id for name in FINGERTIP_SITES])
        mujoco.mj_forward(m, d)
        moment = np.zeros((m.nu, m.nv))
        mujoco.mju_sparse2dense(
            moment, d.actuator_moment, d.moment_rownnz, d.moment_rowadr, d.moment_colind
        )
        tendon_jac = np.zeros((m.ntendon, m.nv))
        mujoco.mju_sparse2dense(tendon_jac, d.ten_J, m.ten_J_rownnz, m.ten_J_rowadr, m.ten_J_colind)
        coupling = tendon_jac[[m.tendon(name).id for name in _COUPLING_TENDONS]]
        # dq = S dz: actuator lengths change by dz, coupling tendon lengths stay put
        self.moment = moment
        self.S = np.linalg.inv(np.vstack([moment, coupling]))[:, : m.nu]
        margin = m.jnt_margin
        self.q_lo, self.q_hi = m.jnt_range[:, 0] + margin, m.jnt_range[:, 1] - margin
        ctrl = m.actuator_ctrlrange
        self.ctrl_center, self.ctrl_half = ctrl.mean(1), (ctrl[:, 1] - ctrl[:, 0]) / 2
        # servo targets within the ranges the joints can settle in (gears are positive)
        self.z_lo = np.maximum(ctrl[:, 0], moment @ self.q_lo)
        self.z_hi = np.minimum(ctrl[:, 1], moment @ self.q_hi)
        self.kp = m.actuator_gainprm[:, 0].copy()
        # only the explicit contact pairs, detected within contact_margin
        m.pair_margin[:] = contact_margin
        m.pair_gap[:] = 0.0
        m.geom_contype[:] = 0
        m.geom_conaffinity[:] = 0
        self._jac = np.zeros((3, m.nv))
        self._jac2 = np.zeros((3, m.nv))
        self._bias = np.zeros(m.nv)

    def set_qpos(self, q: np.ndarray) -> None:
        """Kinematics (positions, frames, COM quantities, tendons, transmissions) at ``q``."""
        m, d, mj = self.model, self.data, self.mj
        d.qpos[:] = q
        mj.mj_kinematics(m, d)
        mj.mj_comPos(m, d)
        mj.mj_tendon(m, d)
        mj.mj_transmission(m, d)

    def fingertips(self) -> tuple[np.ndarray, np.ndarray]:
        """Fingertip positions (15,) and their stacked Jacobian (15, nv) at the current qpos."""
        jac = np.empty((GOAL_DIM, self.model.nv))
        for i, site in enumerate(self.sites):
            self.mj.mj_jacSite(self.model, self.data, self._jac, None, site)
            jac[3 * i : 3 * i + 3] = self._jac
        return self.data.site_xpos[self.sites].ravel(), jac

    def contact_rows(self, clearance: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Rows ``(grad dist, clearance - dist)`` of the contact pairs closer than ``clearance``."""
        m, d, mj = self.model, self.data, self.mj
        mj.mj_collision(m, d)
        rows, gaps = [], []
        for k in range(d.ncon):
            contact = d.contact[k]
            if contact.dist >= clearance:
                continue
            normal = contact.frame[:3]  # from geom1 to geom2
            mj.mj_jac(m, d, self._jac, None, contact.pos, m.geom_bodyid[contact.geom1])
            mj.mj_jac(m, d, self._jac2, None, contact.pos, m.geom_bodyid[contact.geom2])
            rows.append(normal @ (self._jac2 - self._jac))
            gaps.append(clearance - contact.dist)
        if not rows:
            return None
        return np.array(rows), np.array(gaps)

    def gravity(self) -> np.ndarray:
        """Generalized gravity force at the current qpos (zero velocity): ``qfrc_bias``."""
        self.mj.mj_rne(self.model, self.data, 0, self._bias)
        return self._bias


class HandReachExpert(_Expert):
    """Scripted HandReach expert: contact-aware damped least-squares IK to the goal fingertips.

    Args:
        iterations: Gauss-Newton iterations per call (the plan restarts from the
            observed joints each step, so a few suffice once the hand is close).
        damping: Levenberg-Marquardt damping of the normal equations.
        max_step: largest change of one actuator coordinate per iteration (rad).
        tol: stop iterating when no coordinate moves more than this (rad).
        rtol: stop iterating when an iteration lowers the squared error by less
            than this fraction.
        clearance: distance (m) the plan keeps between the geoms of the
            model's contact pairs (the thumb and the finger it meets).
        contact_weight: weight of a contact row relative to a fingertip error.
        gravity_compensation: add ``S^T qfrc_bias / kp`` to the servo targets.
        xml_path: the hand XML; defaults to the one HandReach loads.
        noise, generator: see :class:`~torchrl_gofar.data.experts.base._Expert`.
    """

    def __init__(
        self,
        iterations: int = 10,
        damping: float = 1e-5,
        max_step: float = 0.3,
        tol: float = 1e-3,
        rtol: float = 1e-2,
        clearance: float = 1e-3,
        contact_weight: float = 3.0,
        gravity_compensation: bool = True,
        xml_path: str | None = None,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        if iterations < 1:
            raise ValueError(f"iterations must be positive, got {iterations}.")
        if min(damping, tol, rtol, clearance, contact_weight) < 0 or max_step <= 0:
            raise ValueError(
                "damping, tol, rtol, clearance and contact_weight must be >= 0 and max_step > 0."
            )
        self.iterations, self.damping, self.max_step = iterations, damping, max_step
        self.tol, self.rtol = tol, rtol
        self.clearance, self.contact_weight = clearance, contact_weight
        self.gravity_compensation = gravity_compensation
        self.xml_path = xml_path
        self._hand: _HandModel | None = None

    @property
    def hand(self) -> _HandModel:
        """The private model, built on first use (it is not pickled)."""
        if self._hand is None:
            self._hand = _HandModel(
                self.xml_path or hand_reach_xml_path(), contact_margin=self.clearance + 3e-3
            )
        return self._hand

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_hand"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._hand = None

    def plan(self, qpos: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plan for one env: ``(z*, q*)``, actuator targets (20,) and joint positions (24,).

        ``qpos`` (24,) are the observed joints, ``goal`` (15,) the desired fingertips.
        """
        hand = self.hand
        z0 = z = None
        q, last_cost = qpos, np.inf
        for _ in range(self.iterations):
            hand.set_qpos(q)
            if z0 is None:  # the servos' current lengths
                z0 = hand.data.actuator_length.copy()
                z = z0.copy()
            tips, jac = hand.fingertips()
            rows, err = jac @ hand.S, goal - tips
            contacts = hand.contact_rows(self.clearance) if self.contact_weight else None
            if contacts is not None:
                rows = np.vstack([rows, self.contact_weight * contacts[0] @ hand.S])
                err = np.concatenate([err, self.contact_weight * contacts[1]])
            cost = float(err @ err)
            if np.isfinite(last_cost) and 0.0 <= last_cost - cost <= self.rtol * last_cost:
                break  # converged (or on a flat valley floor: moving on changes nothing)
            last_cost = cost
            dz = self._bounded_step(rows, err, z, hand.z_lo, hand.z_hi)
            z = np.clip(z + dz, hand.z_lo, hand.z_hi)
            q = np.clip(qpos + hand.S @ (z - z0), hand.q_lo, hand.q_hi)
            if np.abs(dz).max() < self.tol:
                break
        return z, q

    def _bounded_step(
        self, rows: np.ndarray, err: np.ndarray, z: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> np.ndarray:
        """Damped least-squares step ``dz`` keeping ``z + dz`` within ``[lo, hi]`` (active set).

        A coordinate at a bound that the gradient pushes against stays there; a
        coordinate whose step would cross a bound is moved onto it and held, and
        the others are solved again for the remaining error.
        """
        step_lo, step_hi = lo - z, hi - z
        grad = rows.T @ err
        held = ((step_lo >= -1e-9) & (grad < 0)) | ((step_hi <= 1e-9) & (grad > 0))
        dz = np.zeros_like(z)
        dz[held] = np.clip(0.0, step_lo[held], step_hi[held])
        for _ in range(6):
            free = ~held
            if not free.any():
                break
            sub = rows[:, free]
            rhs = sub.T @ (err - rows[:, held] @ dz[held])
            dz[free] = np.linalg.solve(sub.T @ sub + self.damping * np.eye(sub.shape[1]), rhs)
            crossed = free & ((dz < step_lo) | (dz > step_hi))
            if not crossed.any():
                break
            dz[crossed] = np.clip(dz[crossed], step_lo[crossed], step_hi[crossed])
            held |= crossed
        biggest = np.abs(dz).max()
        if biggest > self.max_step:
            dz *= self.max_step / biggest
        return dz

    def action_for(self, qpos: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The action (20,) in ``[-1, 1]`` for one env (float64 numpy arrays)."""
        hand = self.hand
        z, q = self.plan(qpos, goal)
        ctrl = z
        if self.gravity_compensation:
            hand.set_qpos(q)
            ctrl = z + hand.S.T @ hand.gravity() / hand.kp
        return np.clip((ctrl - hand.ctrl_center) / hand.ctrl_half, -1.0, 1.0)

    def act(self, observation: Tensor, goal: Tensor) -> Tensor:
        if observation.shape[-1] != OBS_DIM or goal.shape[-1] != GOAL_DIM:
            raise ValueError(
                f"HandReachExpert expects HandReach observations [..., {OBS_DIM}] and goals "
                f"[..., {GOAL_DIM}], got {tuple(observation.shape)} and {tuple(goal.shape)}."
            )
        if observation.shape[:-1] != goal.shape[:-1]:
            raise ValueError(
                f"observation and goal batch shapes differ: {tuple(observation.shape)} vs "
                f"{tuple(goal.shape)}."
            )
        batch = observation.shape[:-1]
        qpos = observation.detach().reshape(-1, OBS_DIM)[:, :NUM_JOINTS].cpu().double().numpy()
        goals = goal.detach().reshape(-1, GOAL_DIM).cpu().double().numpy()
        actions = np.zeros((qpos.shape[0], ACTION_DIM))
        for i, (q, g) in enumerate(zip(qpos, goals, strict=True)):
            actions[i] = self.action_for(q, g)
        out = torch.as_tensor(actions, dtype=observation.dtype, device=observation.device)
        return out.reshape(*batch, ACTION_DIM)

    def __repr__(self) -> str:
        return (
            f"HandReachExpert(iterations={self.iterations}, damping={self.damping}, "
            f"clearance={self.clearance}, noise={self.noise})"
        )


register_expert("HandReach", HandReachExpert.scripted)
