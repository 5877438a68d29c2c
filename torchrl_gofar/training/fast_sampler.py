"""The fast path's batches: a packed ``[N, C]`` table of the update's columns, one gather per batch.

:class:`PackedSampler` draws uniform transitions with one ``index_select`` and
relabels them with :meth:`~torchrl_gofar.data.HindsightRelabel.draw` (the
transform's own random draws, in the same order), so for a given RNG state it
returns the batch the replay buffer would, as a :class:`FastBatch` of plain
tensors. Used by :mod:`torchrl_gofar.training.fast`.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from torchrl_gofar.data import HindsightRelabel

__all__ = ["FastBatch", "PackedSampler"]


class FastBatch(NamedTuple):
    """A relabelled batch as plain tensors (``[B, dim]``; flags ``[B, 1]`` float)."""

    observation: Tensor
    achieved_goal: Tensor
    goal: Tensor  # the (relabelled) desired goal of s, s' and s0
    action: Tensor
    next_observation: Tensor
    next_achieved_goal: Tensor
    not_terminated: Tensor
    initial_observation: Tensor
    reward: Tensor  # the task reward of (next achieved goal, goal)
    goal_offset: Tensor  # int64 [B]: steps to the state that achieved the goal (-1: kept)
    goal_source: Tensor  # int64 [B]: index into goal_sources.STRATEGIES


class PackedSampler:
    """Uniform transition sampling + hindsight relabelling with one gather per batch.

    Args:
        dataset: the :class:`~torchrl_gofar.data.EpisodicDataset`.
        relabel: the :class:`~torchrl_gofar.data.HindsightRelabel` the replay
            buffer uses (its draws, episode index and goal column are reused).
        batch_size: transitions per batch.
        device: where the packed table lives (and batches are made).

    ``sample()`` consumes the global torch RNG exactly as
    ``dataset.to_replay_buffer(batch_size, transforms=[relabel]).sample()``
    (one ``randint`` for the rows, then the transform's two uniforms), so a
    run can switch between the paths without changing its batches.
    """

    def __init__(
        self,
        dataset,
        relabel: HindsightRelabel,
        batch_size: int,
        device: torch.device | str = "cpu",
        *,
        generator: torch.Generator | None = None,
    ) -> None:
        self.device = torch.device(device)
        self.generator = generator
        self.batch_size = int(batch_size)
        self.relabel = relabel
        data = dataset.data
        self.num_rows = int(dataset.num_transitions)
        self.reward_fn = relabel.reward_fn
        self.success_fn = relabel.success_fn
        columns = [
            ("observation", data.get("observation")),
            ("achieved_goal", data.get("achieved_goal")),
            ("goal", data.get("desired_goal")),
            ("action", data.get("action")),
            ("next_observation", data.get(("next", "observation"))),
            ("next_achieved_goal", data.get(("next", "achieved_goal"))),
            ("not_terminated", ~data.get(("next", "terminated")).reshape(-1, 1).bool()),
        ]
        self._slices: dict[str, slice] = {}
        start = 0
        for name, column in columns:
            width = column.reshape(self.num_rows, -1).shape[1]
            self._slices[name] = slice(start, start + width)
            start += width
        # one contiguous float32 table: a batch is one index_select
        self.table = torch.cat(
            [c.reshape(self.num_rows, -1).to(self.device, torch.float32) for _, c in columns], 1
        )
        self.episode = data.get("episode").to(self.device, torch.int64)
        self.step = data.get("step").to(self.device, torch.int64)

    def share(self, relabel: HindsightRelabel, generator: torch.Generator | None) -> PackedSampler:
        """A sampler over the same packed table with another relabel transform and RNG stream."""
        import copy

        other = copy.copy(self)  # the table and index columns are shared, not copied
        other.relabel, other.generator = relabel, generator
        return other

    def sample(self) -> FastBatch:
        index = torch.randint(
            0, self.num_rows, (self.batch_size,), device=self.device, generator=self.generator
        )
        rows = self.table.index_select(0, index)
        part = {name: rows[:, s] for name, s in self._slices.items()}
        episode, step = self.episode[index], self.step[index]
        relabel = self.relabel
        row, source, offset = relabel.draw(episode, step)
        keep = (source == 0).unsqueeze(-1)  # "current": the stored goal is kept
        new_goal = relabel.next_achieved_goal[row].to(torch.float32)
        goal = torch.where(keep, part["goal"], new_goal)
        next_ag = part["next_achieved_goal"]
        reward = self.reward_fn(next_ag, goal).unsqueeze(-1).to(torch.float32)
        not_terminated = part["not_terminated"]
        if relabel.terminate_on_success:
            not_terminated = (~self.success_fn(next_ag, goal)).unsqueeze(-1).to(torch.float32)
        return FastBatch(
            observation=part["observation"],
            achieved_goal=part["achieved_goal"],
            goal=goal,
            action=part["action"],
            next_observation=part["next_observation"],
            next_achieved_goal=next_ag,
            not_terminated=not_terminated,
            initial_observation=relabel.initial_observation[episode].to(torch.float32),
            reward=reward,
            goal_offset=offset,
            goal_source=source,
        )
