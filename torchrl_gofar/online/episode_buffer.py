"""Episode storage with hindsight relabeling at sample time, for the online HER trainer.

:class:`EpisodeReplayBuffer` is a :class:`~torchrl.data.TensorDictReplayBuffer`
on a preallocated :class:`~torchrl.data.TensorStorage`, written episode-major
in the :class:`~torchrl_gofar.data.EpisodicDataset` layout (``episode`` /
``step`` columns) with :class:`~torchrl_gofar.data.HindsightRelabel` appended
as its sample transform and its episode index refreshed with ``set_index``
after every write.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import RandomSampler, TensorDictReplayBuffer, TensorStorage

from torchrl_gofar.data.relabel import HindsightRelabel
from torchrl_gofar.envs.registry import GoalTask, get_task

__all__ = ["EpisodeReplayBuffer"]

_FLOAT_KEYS = ("observation", "achieved_goal", "desired_goal")
_FLAG_KEYS = ("done", "terminated", "truncated", "is_success")


def _flat(key: str | tuple[str, ...]) -> str:
    return key if isinstance(key, str) else "/".join(key)


class EpisodeReplayBuffer:
    """A growing ring of whole episodes with hindsight relabeling at sample time.

    Rows live in a preallocated :class:`~torchrl.data.TensorStorage` of
    ``capacity`` rows (rounded down to whole episodes), in the
    :class:`~torchrl_gofar.data.EpisodicDataset` layout: episode slot ``k``
    occupies rows ``k*T .. k*T + T - 1`` in time order, with ``episode = k``
    and ``step = 0..T-1``. Writes go through the replay buffer's
    round-robin writer, one whole batch of episodes at a time, so when the
    buffer is full the oldest episodes are overwritten slot by slot (FIFO, as
    HER's buffer). After each write the :class:`HindsightRelabel` transform's
    episode index (starts, lengths, initial states, row count) is refreshed
    with ``set_index`` to exactly the filled slots.

    Episodes must last ``T = episode_length`` steps (the task's ``max_steps``
    by default), which holds for the gymnasium-robotics tasks (they truncate at
    50 steps and never terminate); a rollout with an earlier ``done`` raises.

    Args:
        task: the task (its goal functions relabel; its dims size the storage).
        capacity: rows (transitions) kept.
        batch_size: transitions per :meth:`sample`.
        relabel_ratio: probability of a ``"future"`` hindsight goal.
        strategy: relabel strategy or mixture, see :class:`HindsightRelabel`.
        episode_length: ``T``; defaults to the task's ``max_steps``.
        generator: seeds the sampler and the relabeling.
    """

    def __init__(
        self,
        task: str | GoalTask,
        capacity: int,
        *,
        batch_size: int = 256,
        relabel_ratio: float | None = 0.8,
        strategy: str | dict = "future",
        episode_length: int | None = None,
        generator: torch.Generator | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        self.task = get_task(task)
        self.episode_length = int(episode_length or self.task.max_steps)
        self.max_episodes = int(capacity) // self.episode_length
        if self.max_episodes < 1:
            raise ValueError(
                f"capacity {capacity} is smaller than one episode ({self.episode_length} steps)."
            )
        self.capacity = self.max_episodes * self.episode_length
        self.batch_size = int(batch_size)
        self.device = torch.device(device)
        self.data = self._allocate()
        #: the layout's columns (the replay buffer adds an ``index`` column of its own)
        self.keys = list(self.data.keys(True, True))
        kwargs = {} if generator is None else {"generator": generator}
        self.rb = TensorDictReplayBuffer(  # the batch size is passed to every sample()
            storage=TensorStorage(self.data, device=self.device),
            sampler=RandomSampler(),
            **kwargs,
        )
        self.rb.empty()  # the preallocated rows hold no transitions yet
        self.relabel = HindsightRelabel(
            next_achieved_goal=self.data.get(("next", "achieved_goal")),
            episode_start=torch.zeros(0, dtype=torch.int64),
            episode_length=torch.zeros(0, dtype=torch.int64),
            initial_observation=self.data.get("observation")[:0],
            initial_achieved_goal=self.data.get("achieved_goal")[:0],
            reward_fn=self.task.reward_fn,
            success_fn=self.task.success_fn,
            strategy=strategy,
            relabel_ratio=relabel_ratio if isinstance(strategy, str) else None,
            generator=generator,
        )
        self.rb.append_transform(self.relabel)
        self.episodes_added = 0

    def _allocate(self) -> TensorDict:
        n, t = self.capacity, self.task
        dims = {"observation": t.obs_dim, "achieved_goal": t.goal_dim, "desired_goal": t.goal_dim}

        def zeros(*shape, dtype=torch.float32):
            return torch.zeros(n, *shape, dtype=dtype, device=self.device)

        nxt = {k: zeros(d) for k, d in dims.items()}
        nxt["reward"] = zeros(1)
        nxt.update({k: zeros(1, dtype=torch.bool) for k in _FLAG_KEYS})
        root = {k: zeros(d) for k, d in dims.items()}
        root["action"] = zeros(t.action_dim)
        root["episode"] = zeros(dtype=torch.int64)
        root["step"] = zeros(dtype=torch.int64)
        root["next"] = TensorDict(nxt, batch_size=[n], device=self.device)
        return TensorDict(root, batch_size=[n], device=self.device)

    @property
    def num_episodes(self) -> int:
        """Episodes currently held."""
        return min(self.episodes_added, self.max_episodes)

    def __len__(self) -> int:
        """Transitions currently held."""
        return self.num_episodes * self.episode_length

    def extend(self, rollout: TensorDictBase) -> Tensor:
        """Write a ``[B, T]`` batch of complete episodes; returns the rows written (``[B*T]``)."""
        if rollout.ndim == 1:
            rollout = rollout.unsqueeze(0)
        if rollout.ndim != 2 or rollout.shape[1] != self.episode_length:
            raise ValueError(
                f"expected a [num_episodes, {self.episode_length}] rollout, got {list(rollout.shape)}."
            )
        num, steps = rollout.shape
        if num > self.max_episodes:
            raise ValueError(f"{num} episodes do not fit a buffer of {self.max_episodes}.")
        done = rollout.get(("next", "done")).reshape(num, steps)
        if bool(done[:, :-1].any()) or not bool(done[:, -1].all()):
            raise ValueError(
                "every episode must last exactly episode_length steps (done only at the last "
                "step); this buffer does not store variable-length episodes."
            )
        slots = (self.episodes_added + torch.arange(num)) % self.max_episodes
        step = torch.arange(steps)
        rows = (slots[:, None] * steps + step).reshape(-1)
        data = rollout.select(
            *_FLOAT_KEYS,
            "action",
            *[("next", k) for k in (*_FLOAT_KEYS, "reward", *_FLAG_KEYS)],
        ).to(self.device)
        data.set("episode", slots[:, None].expand(num, steps).to(self.device))
        data.set("step", step.expand(num, steps).to(self.device))
        written = self.rb.extend(data.reshape(-1))
        if not torch.equal(torch.as_tensor(written).reshape(-1).cpu(), rows):
            raise RuntimeError(
                "the replay buffer wrote episodes to other rows than their episode slots; "
                "the episode index would be inconsistent."
            )
        self.episodes_added += num
        self._refresh_index()
        return rows

    def _refresh_index(self) -> None:
        filled = self.num_episodes
        start = torch.arange(filled, device=self.device) * self.episode_length
        self.relabel.set_index(
            episode_start=start,
            episode_length=torch.full_like(start, self.episode_length),
            initial_observation=self.data.get("observation")[start],
            initial_achieved_goal=self.data.get("achieved_goal")[start],
            num_rows=filled * self.episode_length,
        )

    def relabeled(self, rows: Tensor) -> TensorDictBase:
        """The stored transitions ``rows``, relabeled (used to update the normaliser)."""
        return self.relabel(self.data[rows.to(self.device)])

    def sample(self, batch_size: int | None = None) -> TensorDictBase:
        """A relabeled batch of transitions drawn uniformly from the filled rows."""
        if self.episodes_added == 0:
            raise RuntimeError("the buffer is empty: extend it with episodes first.")
        return self.rb.sample(batch_size or self.batch_size)

    def state_dict(self) -> dict:
        """The filled rows (flat ``"next/reward"``-style keys) and the episode count.

        Plain tensors and ints only; :meth:`load_state_dict` restores a buffer
        of the same layout to the same rows, writer position and index.
        """
        held = self.data[: len(self)]
        rows = {_flat(k): held.get(k).clone() for k in self.keys}
        return {"episodes_added": self.episodes_added, "rows": rows}

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` into this (empty or not) buffer of the same layout."""
        added = int(state["episodes_added"])
        rows = TensorDict(dict(state["rows"]), batch_size=[]).unflatten_keys("/")
        num = min(added, self.max_episodes) * self.episode_length
        expected = set(self.keys)
        if set(rows.keys(True, True)) != expected or any(
            rows.get(k).shape[0] != num for k in expected
        ):
            raise ValueError(
                f"buffer state of another layout or size (need {num} rows of keys "
                f"{sorted(map(str, expected))})."
            )
        rows.batch_size = [num]
        self.rb.empty()
        if num:
            self.rb.extend(rows.to(self.device))  # rows 0..num-1; the writer is at num % capacity
            cursor = (added % self.max_episodes) * self.episode_length
            if added > self.max_episodes and cursor:  # wrapped: put the writer at the oldest slot
                self.rb.extend(rows[:cursor].to(self.device))  # same rows again, same content
        self.episodes_added = added
        self._refresh_index()

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(task={self.task.name}, episodes={self.num_episodes}/"
            f"{self.max_episodes}, T={self.episode_length}, relabel={self.relabel!r})"
        )
