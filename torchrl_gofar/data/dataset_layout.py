"""The TED layout of an episodic dataset: its checks and its episode index.

:func:`_validate_layout` checks the entries, dtypes and shapes of a TensorDict
against the layout described in :mod:`torchrl_gofar.data.dataset`;
:func:`_build_episode_index` checks ``episode`` / ``step`` and the done flags
and returns where each episode starts and how long it is; :func:`check_finite`
refuses NaN / inf in float columns. :func:`_leaves` gives the leaf tensors in
the canonical (sorted-key) order that the content checksum is computed in.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from tensordict import TensorDictBase
from torch import Tensor

from torchrl_gofar.data.errors import DatasetError, DatasetNonFiniteError, DatasetTaskMismatchError
from torchrl_gofar.envs.registry import GoalTask

_GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")
_BOOL_KEYS = ("done", "terminated", "truncated", "is_success")


def _key_str(key) -> str:
    return "/".join(key) if isinstance(key, tuple) else str(key)


def _leaves(data: TensorDictBase) -> dict[str, Tensor]:
    """Leaf tensors keyed by ``"a/b"`` strings, in the canonical (sorted) order."""
    out = {}
    for key, value in data.items(include_nested=True, leaves_only=True):
        if not isinstance(value, Tensor):
            raise DatasetError(
                f"entry {_key_str(key)!r} is a {type(value).__name__}; datasets hold tensors only."
            )
        out[_key_str(key)] = value
    return dict(sorted(out.items()))


def check_finite(data: TensorDictBase, where: str | None = None) -> None:
    """Raise :class:`DatasetNonFiniteError` if a float column of ``data`` holds NaN or inf.

    The message names the column, how many rows are bad and the first one, so
    that the episode can be found and fixed.
    """
    for key, column in _leaves(data).items():
        if not column.is_floating_point() or column.numel() == 0:
            continue
        bad = ~torch.isfinite(column.reshape(column.shape[0], -1)).all(-1)
        if bool(bad.any()):
            rows = bad.nonzero().reshape(-1)
            raise DatasetNonFiniteError(
                ("" if where is None else f"{where}: ")
                + f"column {key!r} holds NaN or inf in {rows.numel()} row(s), the first "
                f"is row {int(rows[0])}; NaN in the data turns every trained weight into NaN. "
                "Fix or drop those episodes (or pass allow_nonfinite=True to keep them)."
            )


def _first_true(mask: Tensor) -> int:
    return int(torch.argmax(mask.to(torch.int8)))


def _build_episode_index(data: TensorDictBase) -> tuple[Tensor, Tensor]:
    """Validate ``episode`` / ``step`` / done flags and return (start, length), vectorised."""
    episode = data.get("episode")
    step = data.get("step")
    n = episode.shape[0]
    is_start = torch.ones(n, dtype=torch.bool, device=episode.device)
    is_start[1:] = episode[1:] != episode[:-1]
    if int(episode[0]) != 0:
        raise DatasetError(f"the first row belongs to episode {int(episode[0])}; ids start at 0.")
    bad_id = is_start[1:] & (episode[1:] != episode[:-1] + 1)
    if bool(bad_id.any()):
        i = _first_true(bad_id) + 1
        raise DatasetError(
            f"row {i}: episode {int(episode[i])} follows episode {int(episode[i - 1])}; episodes "
            "must be stored contiguously with ids 0..E-1 in order."
        )
    expected = torch.zeros_like(step)
    expected[1:] = step[:-1] + 1
    expected[is_start] = 0
    bad_step = step != expected
    if bool(bad_step.any()):
        i = _first_true(bad_step)
        raise DatasetError(
            f"row {i}: episode {int(episode[i])} has step {int(step[i])} where step "
            f"{int(expected[i])} was expected (steps must run 0..L-1 in order)."
        )
    is_end = torch.ones_like(is_start)
    is_end[:-1] = is_start[1:]
    done = data.get(("next", "done")).reshape(n)
    terminated = data.get(("next", "terminated")).reshape(n)
    truncated = data.get(("next", "truncated")).reshape(n)
    if not bool((done == is_end).all()):
        i = _first_true(done != is_end)
        where = "ends" if bool(is_end[i]) else "does not end"
        raise DatasetError(
            f"row {i}: episode {int(episode[i])} {where} at step {int(step[i])} but "
            f"('next', 'done') is {bool(done[i])}; done must be True exactly at episode ends."
        )
    if not bool((done == (terminated | truncated)).all()):
        i = _first_true(done != (terminated | truncated))
        raise DatasetError(
            f"row {i}: ('next', 'done') is {bool(done[i])} but terminated={bool(terminated[i])}, "
            f"truncated={bool(truncated[i])}; done must equal terminated | truncated."
        )
    start = torch.nonzero(is_start).squeeze(1).to(torch.int64)
    length = torch.diff(start, append=torch.tensor([n], device=start.device))
    return start, length


def _validate_layout(data: TensorDictBase, dims: dict[str, int]) -> None:
    if not isinstance(data, TensorDictBase):
        raise DatasetError(f"expected a TensorDict, got {type(data).__name__}.")
    if data.batch_dims != 1:
        raise DatasetError(f"expected a batch size [N], got {list(data.batch_size)}.")
    if data.batch_size[0] == 0:
        raise DatasetError("the dataset is empty.")
    n = data.batch_size[0]
    feature = {
        "observation": dims["obs_dim"],
        "achieved_goal": dims["goal_dim"],
        "desired_goal": dims["goal_dim"],
    }
    expected: dict[tuple | str, tuple[torch.dtype, tuple[int, ...]]] = {}
    for k, d in feature.items():
        expected[k] = (torch.float32, (n, d))
        expected[("next", k)] = (torch.float32, (n, d))
    expected["action"] = (torch.float32, (n, dims["action_dim"]))
    expected[("next", "reward")] = (torch.float32, (n, 1))
    for k in _BOOL_KEYS:
        expected[("next", k)] = (torch.bool, (n, 1))
    expected["episode"] = (torch.int64, (n,))
    expected["step"] = (torch.int64, (n,))
    present = {_key_str(k) for k in data.keys(include_nested=True, leaves_only=True)}
    missing = [_key_str(k) for k in expected if _key_str(k) not in present]
    if missing:
        raise DatasetError(f"the dataset lacks the entries {missing} of the TED layout.")
    for key, (dtype, shape) in expected.items():
        t = data.get(key)
        if not isinstance(t, Tensor):
            raise DatasetError(f"entry {_key_str(key)!r} must be a tensor.")
        if t.dtype != dtype:
            raise DatasetError(f"entry {_key_str(key)!r} has dtype {t.dtype}; expected {dtype}.")
        if tuple(t.shape) != shape:
            raise DatasetError(
                f"entry {_key_str(key)!r} has shape {list(t.shape)}; expected {list(shape)}."
            )
    _leaves(data)  # every leaf must be a tensor


def _dims_of(task: GoalTask | None, data: TensorDictBase | None = None) -> dict[str, int]:
    if task is not None:
        return {"obs_dim": task.obs_dim, "goal_dim": task.goal_dim, "action_dim": task.action_dim}
    try:
        return {
            "obs_dim": int(data.get("observation").shape[-1]),
            "goal_dim": int(data.get("achieved_goal").shape[-1]),
            "action_dim": int(data.get("action").shape[-1]),
        }
    except KeyError as err:
        raise DatasetError(f"the dataset lacks an entry of the TED layout: {err}") from None


def _check_dims(task: GoalTask, dims: Mapping[str, int], what: str) -> None:
    for name, value in dims.items():
        if getattr(task, name) != value:
            raise DatasetTaskMismatchError(
                f"{what} has {name}={value}, but task {task.name!r} has {name}="
                f"{getattr(task, name)}."
            )
