"""The high-level GoFAR planner of appendix G.4: ``pi_high(g_next | g_current, g_final)``.

:func:`train_planner` trains GoFAR (Binary) -- the library's own
``gofar_binary`` method, :class:`~torchrl_gofar.objectives.GoFARLoss` with the
task reward, and :class:`~torchrl_gofar.data.HindsightRelabel` -- on the
goal-space view of an offline dataset
(:func:`~torchrl_gofar.data.goal_space.goal_space_view`). The result is a
:class:`GoalPlanner`, which maps a current goal and a final goal to the next
subgoal and rolls out whole subgoal sequences by feeding back its newest
subgoal, as G.4 describes.

Relabeling: G.4 names the variant, not its goals. GoFAR (Binary) keeps the
dataset's goals, but a planner trained on mostly random data would then see
almost no reached goal, so the planner's default is hindsight "future" goals
for every transition (``relabel_ratio=1.0``: the final goal is an achieved
goal later in the same episode). Pass ``params={"relabel_ratio": 0.0}`` for
the variant's own setting.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torch import Tensor, nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_gofar._atomic import atomic_path
from torchrl_gofar.data import HindsightRelabel
from torchrl_gofar.data.goal_space import goal_space_view
from torchrl_gofar.networks import InputNormalizer, make_actor, normalizers_from_dataset
from torchrl_gofar.training.algorithms import build_algorithm
from torchrl_gofar.training.update_step import UpdateStep

__all__ = ["PLANNER_DEFAULTS", "GoalPlanner", "plan_quality", "train_planner"]

#: overrides of the ``gofar_binary`` defaults for a planner (G.4 gives no values)
PLANNER_DEFAULTS: dict[str, Any] = {"relabel_ratio": 1.0, "hidden": [256, 256]}


class GoalPlanner(nn.Module):
    """A goal-space policy plus the rule turning its actions into subgoals.

    Args:
        actor: a deterministic goal-conditioned actor reading ``observation``
            (the current goal) and ``desired_goal`` (the final goal), writing
            ``action`` in ``[-1, 1]^goal_dim``.
        scale: per-dimension offset units: ``subgoal = goal + scale * action``.
        k: steps between a goal and its subgoal in the data it was trained on
            (the schedule :class:`~torchrl_gofar.planning.HierarchicalPolicy`
            holds each subgoal for by default).
        config: how to rebuild ``actor`` (saved with :meth:`save`).

    Examples:
        >>> import torch
        >>> from torchrl_gofar.planning import GoalPlanner
        >>> planner = GoalPlanner.build(goal_dim=2, k=5, scale=0.25, hidden=[16])
        >>> planner.plan(torch.zeros(4, 2), torch.ones(4, 2), num_subgoals=3).shape
        torch.Size([4, 3, 2])
    """

    def __init__(
        self, actor: nn.Module, scale: Tensor, k: int, config: Mapping[str, Any] | None = None
    ) -> None:
        super().__init__()
        self.actor = actor
        self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float32).reshape(-1))
        self.k = int(k)
        self.config = dict(config or {})

    @classmethod
    def build(cls, *, goal_dim: int, k: int, scale, hidden=(256, 256), **config) -> GoalPlanner:
        """An untrained planner (identity normalisers) with the library's actor."""
        actor = make_actor(
            goal_dim,
            goal_dim,
            goal_dim,
            hidden=tuple(hidden),
            obs_normalizer=InputNormalizer(goal_dim),
            goal_normalizer=InputNormalizer(goal_dim),
        )
        scale = torch.as_tensor(scale, dtype=torch.float32).expand(goal_dim).clone()
        cfg = {"goal_dim": goal_dim, "k": k, "hidden": list(hidden), **config}
        return cls(actor, scale, k, cfg)

    @property
    def goal_dim(self) -> int:
        return int(self.scale.numel())

    def next_subgoal(
        self, goal: Tensor, final_goal: Tensor, max_step: float | None = None
    ) -> Tensor:
        """``goal + scale * pi_high(goal, final_goal)`` (deterministic), batched.

        ``max_step`` (an extension; G.4 has none): shorten the offset to at
        most this length, e.g. the distance a low-level controller was trained
        to reach.
        """
        td = TensorDict({"observation": goal, "desired_goal": final_goal.to(goal)}, goal.shape[:-1])
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            action = self.actor(td).get("action")
        offset = self.scale.to(goal) * action
        if max_step is not None:
            length = torch.linalg.norm(offset, dim=-1, keepdim=True)
            offset = offset * (max_step / length.clamp_min(max_step))
        return goal + offset

    def plan(
        self,
        start: Tensor,
        final_goal: Tensor,
        num_subgoals: int,
        max_step: float | None = None,
    ) -> Tensor:
        """Subgoals ``g_1 .. g_n`` from ``start``, each fed back to make the next.

        Returns ``[*batch, num_subgoals, goal_dim]``.
        """
        if num_subgoals < 1:
            raise ValueError(f"num_subgoals must be positive, got {num_subgoals}.")
        if max_step is not None and not max_step > 0:
            raise ValueError(f"max_step must be positive, got {max_step}.")
        goals, goal = [], start
        for _ in range(num_subgoals):  # sequential by definition; batched over envs
            goal = self.next_subgoal(goal, final_goal, max_step)
            goals.append(goal)
        return torch.stack(goals, dim=-2)

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike) -> Path:
        """Write the planner (tensors and plain data only: ``weights_only`` loads it)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            torch.save({"config": self.config, "state_dict": self.state_dict()}, tmp)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, *, map_location="cpu") -> GoalPlanner:
        """Read a planner written by :meth:`save`."""
        try:
            saved = torch.load(path, map_location=map_location, weights_only=True)
            config = dict(saved["config"])
            planner = cls.build(
                goal_dim=config.pop("goal_dim"),
                k=config.pop("k"),
                scale=saved["state_dict"]["scale"],
                hidden=config.pop("hidden"),
                **config,
            )
            planner.load_state_dict(saved["state_dict"])
        except FileNotFoundError:
            raise
        except Exception as err:  # truncated / foreign files: one line, not a traceback
            raise ValueError(
                f"{path} is not a GoalPlanner file ({type(err).__name__}: {err})."
            ) from None
        return planner.eval()


@torch.no_grad()
def plan_quality(
    planner: GoalPlanner, start: Tensor, final_goal: Tensor, num_subgoals: int
) -> dict[str, float]:
    """How far the planned subgoals get: distances to the final goal, first and last.

    Returns ``start_distance`` (mean ``||g_0 - g||``), ``first_distance``
    (``||g_1 - g||``), ``last_distance`` (``||g_n - g||``) and
    ``first_step`` (mean ``||g_1 - g_0||``, the size of a planned step).
    """
    plan = planner.plan(start, final_goal, num_subgoals)
    dist = torch.linalg.norm(plan - final_goal[..., None, :], dim=-1)
    return {
        "start_distance": float(torch.linalg.norm(start - final_goal, dim=-1).mean()),
        "first_distance": float(dist[..., 0].mean()),
        "last_distance": float(dist[..., -1].mean()),
        "first_step": float(torch.linalg.norm(plan[..., 0, :] - start, dim=-1).mean()),
    }


def _probe_pairs(view, count: int, generator: torch.Generator) -> tuple[Tensor, Tensor]:
    """(first goal, last achieved goal) of ``count`` episodes, drawn in proportion to
    how far their goal moved (in mixture data most episodes never move the object)."""
    data = view.dataset.data
    first = view.dataset.episode_start
    last = first + view.dataset.episode_length - 1
    start = data.get("achieved_goal")[first]
    end = data.get(("next", "achieved_goal"))[last]
    moved = torch.linalg.norm(end - start, dim=-1).double()
    weights = moved if bool((moved > 0).any()) else torch.ones_like(moved)
    pick = torch.multinomial(weights, count, replacement=True, generator=generator)
    return start[pick].clone(), end[pick].clone()


def train_planner(
    dataset,
    *,
    k: int = 5,
    scale=None,
    updates: int = 10_000,
    batch_size: int = 512,
    algorithm: str = "gofar_binary",
    params: Mapping[str, Any] | None = None,
    seed: int = 0,
    device: torch.device | str = "cpu",
    eval_every: int = 1000,
    num_subgoals: int | None = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> tuple[GoalPlanner, dict[str, list]]:
    """Train a G.4 planner on the achieved-goal sequences of ``dataset``.

    Args:
        dataset: an :class:`~torchrl_gofar.data.EpisodicDataset` (e.g. the
            FetchPush mixture); only its achieved goals, desired goals and
            episode structure are used.
        k: steps from a goal to its subgoal (see ``goal_space_view``).
        scale: subgoal offset units (default: from the data).
        updates, batch_size: the training budget.
        algorithm: a registered offline method (``gofar_binary`` as in G.4;
            any other works on the same view).
        params: hyper-parameter overrides on top of :data:`PLANNER_DEFAULTS`.
        seed: network init, sampling and relabeling.
        eval_every: every this many updates (and at the end) record
            :func:`plan_quality` in the history, on 1024 fixed pairs (an
            episode's first achieved goal, its last one) drawn in proportion
            to how far the episode moved its goal.
        num_subgoals: subgoals planned for that measurement (default ``T // k``).

    Returns:
        ``(planner, history)``; ``history`` has ``update``, the losses' means
        since the previous record and the :func:`plan_quality` fields.
    """
    from tqdm.auto import tqdm

    if updates < 1 or batch_size < 1:
        raise ValueError(f"updates and batch_size must be positive, got {updates}, {batch_size}.")
    device = torch.device(device)
    torch.manual_seed(seed)
    view = goal_space_view(dataset, k, scale=scale)
    task = view.dataset.task
    if batch_size > view.dataset.num_transitions:
        raise ValueError(
            f"batch_size={batch_size} exceeds the dataset's {view.dataset.num_transitions} rows."
        )
    resolved = {**PLANNER_DEFAULTS, **(params or {})}
    norms = normalizers_from_dataset(view.dataset)
    algo = build_algorithm(algorithm, task, norms, resolved).to(device)
    relabel = HindsightRelabel.from_dataset(view.dataset, device=device, **algo.relabel)
    buffer = view.dataset.to_replay_buffer(batch_size, transforms=[relabel], device=device)
    train_step = UpdateStep.from_algorithm(algo, buffer)  # the recipe's step
    n_sub = num_subgoals or max(1, task.max_steps // k)
    probe = _probe_pairs(view, 1024, torch.Generator().manual_seed(seed + 1))
    config = {
        "goal_dim": task.goal_dim,
        "k": k,
        "hidden": list(resolved["hidden"]),
        "algorithm": algorithm,
        "source_task": view.source_task,
        "source_checksum": dataset.checksum,
        "updates": updates,
        "seed": seed,
    }
    planner = GoalPlanner(algo.policy, view.scale, k, config)
    history: dict[str, list] = {"update": [], "seconds": []}
    sums: dict[str, Tensor] = {}
    count = 0

    def record(update: int, seconds: float) -> None:
        nonlocal sums, count
        history["update"].append(update)
        history["seconds"].append(round(seconds, 2))
        for key, value in sums.items():
            history.setdefault(key, []).append(float(value) / max(count, 1))
        planner.eval()
        quality = plan_quality(planner, probe[0].to(device), probe[1].to(device), n_sub)
        planner.train()
        for key, value in quality.items():
            history.setdefault(key, []).append(value)
        if log is not None:
            log(
                f"planner update {update}: subgoal distance to the final goal "
                f"{quality['start_distance']:.3f} -> {quality['last_distance']:.3f} "
                f"after {n_sub} subgoals"
            )
        sums, count = {}, 0

    start = time.perf_counter()
    record(0, 0.0)
    bar = tqdm(total=updates, desc="train planner", unit="upd", disable=not progress)
    try:
        for step in range(updates):
            stats = train_step(step)
            for key in ("loss_actor", "loss_value"):
                if key in stats:  # detached; summed on the device, read at the record
                    sums[key] = sums.get(key, 0.0) + stats[key]
            count += 1
            bar.update(1)
            done = step + 1
            if done % eval_every == 0 or done == updates:
                record(done, time.perf_counter() - start)
    finally:
        bar.close()
    losses = [history[key][-1] for key in ("loss_actor", "loss_value") if key in history]
    if not all(math.isfinite(v) for v in losses):
        raise FloatingPointError(f"planner training diverged (final losses {losses}).")
    return planner.eval(), history
