"""Fetch task variants: a goal distribution around the object, and changed dynamics.

Appendix G.4 trains its low-level controller "on a narrow goal distribution,
set to be close to the object's initial positions", and its zero-shot plan
transfer runs one planner over controllers of different embodiments. Both are
options of the Fetch object tasks (FetchPush, FetchPickAndPlace, FetchSlide)
here, applied as gymnasium wrappers inside the env, so every tool (``collect``,
``evaluate``, the online DDPG+HER trainer) sees an ordinary registered task:

* ``goal_radius=(r_min, r_max)`` (or one number ``r_max``): after each reset
  the goal is redrawn uniformly (by area) from the ring ``r_min <= d <= r_max``
  around the object's initial position in the table plane (``z`` is the
  simulator's own goal height, so FetchPickAndPlace keeps its goals in the
  air), restricted to the task's own goal square (``initial gripper xy +-
  target_range``): candidates outside it are rejected. The simulator's
  ``goal`` is replaced, so its reward, ``is_success`` and the rendered target
  marker follow the new goal.
* ``action_scale=s``: every action is multiplied by ``s`` before the
  simulator (the arm moves ``s`` times as far per step; ``s < 1`` a slower
  robot).
* ``object_friction=f``: the object's sliding / torsional / rolling friction
  coefficients are multiplied by ``f``. MuJoCo combines two touching geoms'
  coefficients by their maximum, and the table's are MuJoCo's defaults, so
  ``f > 1`` makes pushing harder while ``f < 1`` changes nothing on the table.

:func:`fetch_variant` registers such a variant under its own name, and
importing this module lets :func:`~torchrl_gofar.envs.get_task` register one
from its name on first use (:func:`variant_from_name`)::

    >>> from torchrl_gofar.envs.fetch_variants import fetch_variant
    >>> task = fetch_variant("FetchPush", goal_radius=0.1)
    >>> task.name, task.goal_dim
    ('FetchPush[goal_radius=0-0.1]', 3)
"""

from __future__ import annotations

from dataclasses import replace
from functools import partial

import numpy as np

from torchrl_gofar.envs.gym_robotics import SPECS, make_gym_robotics_env
from torchrl_gofar.envs.registry import GoalTask, get_task, register_resolver, register_task

__all__ = [
    "OBJECT_TASKS",
    "fetch_variant",
    "variant_from_name",
    "variant_name",
    "wrap_fetch_variant",
]

#: the Fetch tasks whose goal is an object's position (the options apply to these)
OBJECT_TASKS = ("FetchPush", "FetchPickAndPlace", "FetchSlide")
_MAX_DRAWS = 256


def _ring(goal_radius) -> tuple[float, float]:
    if isinstance(goal_radius, (int, float)):
        low, high = 0.0, float(goal_radius)
    else:
        try:
            low, high = (float(r) for r in goal_radius)
        except (TypeError, ValueError):
            raise ValueError(
                f"goal_radius must be a number or a pair (r_min, r_max), got {goal_radius!r}."
            ) from None
    if not (0.0 <= low < high) or not np.isfinite(high):
        raise ValueError(f"goal_radius needs 0 <= r_min < r_max (finite), got ({low}, {high}).")
    return low, high


def _positive(value, name: str) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number, got {value!r}.") from None
    if not (value > 0 and np.isfinite(value)):
        raise ValueError(f"{name} must be a positive number, got {value}.")
    return value


def _goal_around_object(gym_env, low: float, high: float):
    import gymnasium

    class GoalAroundObject(gymnasium.Wrapper):
        """Redraw the goal after reset from a ring around the object's initial position."""

        def reset(self, **kwargs):
            obs, info = self.env.reset(**kwargs)
            base = self.env.unwrapped
            rng = base.np_random
            centre = np.asarray(obs["achieved_goal"], dtype=np.float64)[:2]
            # the simulator's goal square (target_offset is 0.0 or a 3-vector)
            middle = base.initial_gripper_xpos[:2] + np.broadcast_to(base.target_offset, 3)[:2]
            lo_box, hi_box = middle - base.target_range, middle + base.target_range
            # uniform by area in the ring: radius = sqrt(U(low^2, high^2))
            radius = np.sqrt(rng.uniform(low**2, high**2, size=_MAX_DRAWS))
            angle = rng.uniform(0.0, 2 * np.pi, size=_MAX_DRAWS)
            xy = centre + np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)
            inside = np.all((xy >= lo_box) & (xy <= hi_box), axis=-1)
            if not inside.any():
                raise RuntimeError(
                    f"no goal within {low}-{high} m of the object at {centre.tolist()} lies "
                    f"inside the task's goal square after {_MAX_DRAWS} draws; use a larger ring."
                )
            goal = np.array(base.goal, dtype=np.float64, copy=True)
            goal[:2] = xy[np.argmax(inside)]
            base.goal = goal
            obs = dict(obs)
            obs["desired_goal"] = goal.astype(obs["desired_goal"].dtype)
            return obs, info

    return GoalAroundObject(gym_env)


def _scaled_actions(gym_env, scale: float):
    import gymnasium

    class ScaledActions(gymnasium.ActionWrapper):
        def action(self, action):
            return np.asarray(action) * scale

    return ScaledActions(gym_env)


def _scale_object_friction(gym_env, factor: float) -> None:
    import mujoco

    model = gym_env.unwrapped.model
    geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "object0")
    if geom < 0:
        raise ValueError("this env has no geom named 'object0' to change the friction of.")
    model.geom_friction[geom] *= factor


def wrap_fetch_variant(
    gym_env,
    *,
    goal_radius=None,
    action_scale: float | None = None,
    object_friction: float | None = None,
):
    """Apply the variant options (see the module docstring) to a gymnasium Fetch env."""
    if goal_radius is not None:
        if not getattr(gym_env.unwrapped, "has_object", False):
            raise ValueError("goal_radius applies to the Fetch tasks with an object.")
        gym_env = _goal_around_object(gym_env, *_ring(goal_radius))
    if action_scale is not None:
        gym_env = _scaled_actions(gym_env, _positive(action_scale, "action_scale"))
    if object_friction is not None:
        _scale_object_friction(gym_env, _positive(object_friction, "object_friction"))
    return gym_env


def variant_name(base: str, **options) -> str:
    """The registry name of a variant, e.g. ``FetchPush[action_scale=0.5,goal_radius=0-0.1]``."""
    parts = []
    for key in sorted(options):
        value = options[key]
        if value is None:
            continue
        if key == "goal_radius":
            low, high = _ring(value)
            value = f"{low:g}-{high:g}"
        else:
            value = f"{float(value):g}"
        parts.append(f"{key}={value}")
    return f"{base}[{','.join(parts)}]" if parts else base


def variant_from_name(name: str) -> GoalTask:
    """Register the variant a :func:`variant_name` string describes (``get_task`` calls this).

    >>> variant_from_name("FetchPush[action_scale=0.5]").name
    'FetchPush[action_scale=0.5]'
    """
    base, _, rest = name.partition("[")
    options: dict = {}
    for part in filter(None, rest[:-1].split(",")):
        key, sep, value = part.partition("=")
        if not sep or key not in ("goal_radius", "action_scale", "object_friction"):
            raise ValueError(
                f"cannot read the variant {name!r}: expected options goal_radius=LOW-HIGH, "
                "action_scale=S, object_friction=F, e.g. 'FetchPush[goal_radius=0-0.1]'."
            )
        try:
            options[key] = (
                tuple(float(v) for v in value.split("-")) if key == "goal_radius" else float(value)
            )
        except ValueError:
            raise ValueError(f"cannot read {part!r} in the variant name {name!r}.") from None
    return fetch_variant(base, name=name, **options)


def fetch_variant(
    base: str = "FetchPush",
    *,
    goal_radius=None,
    action_scale: float | None = None,
    object_friction: float | None = None,
    name: str | None = None,
) -> GoalTask:
    """Register (or return the registered) variant of a Fetch object task.

    Args:
        base: ``"FetchPush"``, ``"FetchPickAndPlace"`` or ``"FetchSlide"``.
        goal_radius: ``r_max`` or ``(r_min, r_max)`` in metres: goals from
            that ring around the object's initial position.
        action_scale: actions multiplied by this before the simulator.
        object_friction: the object's friction coefficients multiplied by this.
        name: registry name; defaults to :func:`variant_name`.

    Returns:
        The registered :class:`~torchrl_gofar.envs.GoalTask` (same sizes,
        reward and success rules as ``base``).
    """
    if base not in OBJECT_TASKS:
        raise ValueError(f"fetch_variant applies to {list(OBJECT_TASKS)}, got {base!r}.")
    options = {
        "goal_radius": goal_radius,
        "action_scale": action_scale,
        "object_friction": object_friction,
    }
    # validate now, not at the first env build
    if goal_radius is not None:
        _ring(goal_radius)
    for key in ("action_scale", "object_friction"):
        if options[key] is not None:
            _positive(options[key], key)
    name = name or variant_name(base, **options)
    parent = get_task(base)
    described = ", ".join(f"{k}={v}" for k, v in options.items() if v is not None) or "none"
    # the parent's sizes, goal functions and horizon; only the simulator differs
    task = replace(
        parent,
        name=name,
        make=partial(
            make_gym_robotics_env, SPECS[base][0], wrap=partial(wrap_fetch_variant, **options)
        ),
        notes=f"{base} with {described} (torchrl_gofar.envs.fetch_variants). {parent.notes}",
        tags=(*parent.tags, "variant"),
    )
    return register_task(task, overwrite=True)


def _resolve_variant_name(name: str) -> GoalTask | None:
    """:func:`variant_from_name` for a ``Base[options]`` name, else ``None`` (``get_task``'s resolver)."""
    if isinstance(name, str) and name.endswith("]") and "[" in name:
        return variant_from_name(name)
    return None


register_resolver(_resolve_variant_name)
