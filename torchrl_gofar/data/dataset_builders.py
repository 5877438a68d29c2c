"""Building the TED-layout TensorDict of a dataset from plain arrays.

These are the bodies of :meth:`EpisodicDataset.from_transitions`,
:meth:`~EpisodicDataset.from_episodes` and
:meth:`~EpisodicDataset.from_episode_list`: the coercion of numpy arrays /
tensors to float32 and bool tensors, the shape checks against the task, and the
derived columns (``next`` desired goal, reward and success from the task when
not given, done / terminated / truncated, ``episode``, ``step``). The layout
itself is validated afterwards by the :class:`EpisodicDataset` constructor.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from torch import Tensor

from torchrl_gofar.data.dataset_layout import _first_true, _key_str
from torchrl_gofar.data.errors import DatasetError, DatasetTaskMismatchError
from torchrl_gofar.envs.registry import GoalTask


def _as_tensor(x, name: str) -> Tensor:
    if isinstance(x, Tensor):
        return x
    arr = np.asarray(x)
    if arr.dtype.kind not in "biuf":
        raise DatasetError(f"{name} has dtype {arr.dtype}; expected a numeric array.")
    if not arr.dtype.isnative:  # e.g. a big-endian array from a file: torch reads native only
        arr = arr.astype(arr.dtype.newbyteorder("="))
    return torch.as_tensor(arr)


def _as_float(x, name: str) -> Tensor:
    t = _as_tensor(x, name)
    if t.is_complex():
        raise DatasetError(f"{name} has dtype {t.dtype}; expected a real number array.")
    return t.to(torch.float32)


def _as_bool(x, name: str, shape: Sequence[int]) -> Tensor:
    t = _as_tensor(x, name)
    if t.dtype.is_floating_point:
        t = t > 0.5
    t = t.to(torch.bool)
    try:
        return t.reshape(*shape)
    except RuntimeError:
        raise DatasetError(
            f"{name} has shape {tuple(t.shape)}; expected {tuple(shape)} (or with a trailing 1)."
        ) from None


def _transitions_tensordict(
    *,
    observation,
    next_observation,
    achieved_goal,
    next_achieved_goal,
    desired_goal,
    action,
    episode_length,
    task: GoalTask,
    reward=None,
    is_success=None,
    terminated=None,
) -> TensorDict:
    """The TED-layout TensorDict of flat ``[N, dim]`` arrays (see ``from_transitions``)."""
    lengths = torch.as_tensor(np.asarray(episode_length), dtype=torch.int64).reshape(-1)
    if lengths.numel() == 0 or bool((lengths <= 0).any()):
        raise DatasetError("episode lengths must be positive (and there must be episodes).")
    n = int(lengths.sum())
    arrays = {
        "observation": (observation, task.obs_dim),
        ("next", "observation"): (next_observation, task.obs_dim),
        "achieved_goal": (achieved_goal, task.goal_dim),
        ("next", "achieved_goal"): (next_achieved_goal, task.goal_dim),
        "desired_goal": (desired_goal, task.goal_dim),
        "action": (action, task.action_dim),
    }
    tensors = {}
    for key, (value, dim) in arrays.items():
        t = _as_float(value, _key_str(key))
        if t.dim() != 2 or t.shape[0] != n or t.shape[1] != dim:
            raise DatasetTaskMismatchError(
                f"{_key_str(key)} has shape {list(t.shape)}; expected [{n}, {dim}] "
                f"(sum of episode lengths, task {task.name!r})."
            )
        tensors[key] = t
    dg = tensors["desired_goal"]
    tensors[("next", "desired_goal")] = dg.clone()
    next_ag = tensors[("next", "achieved_goal")]
    if reward is None:
        reward_t = task.reward_fn(next_ag, dg).to(torch.float32).reshape(n, 1)
    else:
        reward_t = _as_float(reward, "reward").reshape(n, 1)
    if is_success is None:
        success_t = task.success_fn(next_ag, dg).to(torch.bool).reshape(n, 1)
    else:
        success_t = _as_bool(is_success, "is_success", (n, 1))
    episode = torch.repeat_interleave(
        torch.arange(lengths.numel(), dtype=torch.int64), lengths, output_size=n
    )
    starts = torch.cumsum(lengths, 0) - lengths
    step = torch.arange(n, dtype=torch.int64) - torch.repeat_interleave(
        starts, lengths, output_size=n
    )
    is_end = torch.zeros(n, 1, dtype=torch.bool)
    is_end[starts + lengths - 1] = True
    if terminated is None:
        term_t = torch.zeros(n, 1, dtype=torch.bool)
    else:
        term_t = _as_bool(terminated, "terminated", (n, 1))
        if bool((term_t & ~is_end).any()):
            i = _first_true((term_t & ~is_end).reshape(-1))
            raise DatasetError(
                f"row {i} (episode {int(episode[i])}, step {int(step[i])}) is terminated "
                "before its episode's last step; an episode must end at termination."
            )
    tensors[("next", "reward")] = reward_t
    tensors[("next", "is_success")] = success_t
    tensors[("next", "terminated")] = term_t
    tensors[("next", "truncated")] = is_end & ~term_t
    tensors[("next", "done")] = is_end.clone()
    tensors["episode"] = episode
    tensors["step"] = step
    data = TensorDict(batch_size=[n])
    for key, value in tensors.items():
        data.set(key, value)
    return data


def _episodes_as_transitions(
    obs, ag, g, actions, *, reward=None, is_success=None, terminated=None
) -> dict[str, Any]:
    """Episode-major arrays of fixed-length episodes as the flat arrays of ``from_transitions``.

    Returns the keyword arguments of :meth:`EpisodicDataset.from_transitions`
    other than ``task``, ``metadata`` and ``allow_nonfinite``.
    """
    obs_t = _as_float(obs, "obs")
    ag_t = _as_float(ag, "ag")
    g_t = _as_float(g, "g")
    u_t = _as_float(actions, "actions")
    for name, t in (("obs", obs_t), ("ag", ag_t), ("g", g_t), ("actions", u_t)):
        if t.dim() != 3:
            raise DatasetError(f"{name} must be [E, T(+1), dim], got shape {list(t.shape)}.")
    e, t1 = obs_t.shape[:2]
    steps = t1 - 1
    if steps < 1:
        raise DatasetError(f"obs has {t1} steps; episodes need T+1 >= 2 observations.")
    for name, t, want in (("ag", ag_t, t1), ("g", g_t, steps), ("actions", u_t, steps)):
        if t.shape[0] != e or t.shape[1] != want:
            raise DatasetError(
                f"{name} has shape {list(t.shape)}; expected [{e}, {want}, ...] to match "
                f"obs {list(obs_t.shape)} ([E, T+1, ...])."
            )
    n = e * steps

    def flat(x, name):
        if x is None:
            return None
        x = torch.as_tensor(np.asarray(x) if not isinstance(x, Tensor) else x)
        if x.numel() != n:
            raise DatasetError(f"{name} has shape {list(x.shape)}; expected [{e}, {steps}].")
        return x.reshape(n)

    return {
        "observation": obs_t[:, :-1].reshape(n, -1),
        "next_observation": obs_t[:, 1:].reshape(n, -1),
        "achieved_goal": ag_t[:, :-1].reshape(n, -1),
        "next_achieved_goal": ag_t[:, 1:].reshape(n, -1),
        "desired_goal": g_t.reshape(n, -1),
        "action": u_t.reshape(n, -1),
        "episode_length": torch.full((e,), steps, dtype=torch.int64),
        "reward": flat(reward, "reward"),
        "is_success": flat(is_success, "is_success"),
        "terminated": flat(terminated, "terminated"),
    }


def _episode_list_as_transitions(episodes: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """A list of (possibly variable-length) episodes as the flat arrays of ``from_transitions``.

    Returns the keyword arguments of :meth:`EpisodicDataset.from_transitions`
    other than ``task``, ``metadata`` and ``allow_nonfinite``.
    """
    if len(episodes) == 0:
        raise DatasetError("no episodes given.")
    parts: dict[str, list[Tensor]] = {k: [] for k in ("o", "o2", "ag", "ag2", "g", "u")}
    optional = {k: [] for k in ("reward", "is_success", "terminated")}
    lengths = []
    for i, ep in enumerate(episodes):
        missing = [k for k in ("obs", "ag", "g", "actions") if k not in ep]
        if missing:
            raise DatasetError(f"episode {i} lacks {missing}.")
        o, a = _as_float(ep["obs"], "obs"), _as_float(ep["ag"], "ag")
        g, u = _as_float(ep["g"], "g"), _as_float(ep["actions"], "actions")
        length = u.shape[0] if u.dim() == 2 else -1
        if (
            length < 1
            or o.dim() != 2
            or a.dim() != 2
            or g.dim() != 2
            or o.shape[0] != length + 1
            or a.shape[0] != length + 1
            or g.shape[0] != length
        ):
            raise DatasetError(
                f"episode {i}: expected obs/ag [L+1, dim] and g/actions [L, dim] with L >= 1, "
                f"got obs {list(o.shape)}, ag {list(a.shape)}, g {list(g.shape)}, "
                f"actions {list(u.shape)}."
            )
        lengths.append(length)
        parts["o"].append(o[:-1])
        parts["o2"].append(o[1:])
        parts["ag"].append(a[:-1])
        parts["ag2"].append(a[1:])
        parts["g"].append(g)
        parts["u"].append(u)
        for k in optional:
            if k in ep and ep[k] is not None:
                v = torch.as_tensor(np.asarray(ep[k]) if not isinstance(ep[k], Tensor) else ep[k])
                if v.numel() != length:
                    raise DatasetError(
                        f"episode {i}: {k} has {v.numel()} entries, expected {length}."
                    )
                optional[k].append(v.reshape(length))
    opt = {}
    for k, vals in optional.items():
        if vals and len(vals) != len(episodes):
            raise DatasetError(f"{k} is given for some episodes but not all.")
        opt[k] = torch.cat(vals) if vals else None
    cat = {k: torch.cat(v) for k, v in parts.items()}
    return {
        "observation": cat["o"],
        "next_observation": cat["o2"],
        "achieved_goal": cat["ag"],
        "next_achieved_goal": cat["ag2"],
        "desired_goal": cat["g"],
        "action": cat["u"],
        "episode_length": torch.tensor(lengths, dtype=torch.int64),
        **opt,
    }
