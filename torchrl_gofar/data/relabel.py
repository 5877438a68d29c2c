"""Hindsight goal relabeling as a replay-buffer transform (appendix A.2).

A replay-buffer transform only sees the sampled batch, so
:class:`HindsightRelabel` keeps references to the few storage columns it needs
(the next-state achieved goals and the episode index) and reads the sampled
transitions' ``episode`` / ``step`` columns. Everything is a handful of
gathers on the storage's device: no Python loop over samples, no
``nonzero()`` and no host synchronisation, so it also runs under
``torch.compile``.

For a transition at step ``t`` of an episode of length ``T`` (steps
``0..T-1``; the achieved goal of transition ``j``'s next state is
``ag_{j+1}``), a relabeled goal is ``ag_{j+1}`` with

========= =============================== ==================================
strategy  ``j``                           goal offset ``j + 1 - t``
========= =============================== ==================================
future    uniform in ``{t, ..., T-1}``    ``1 .. T - t`` (the public GoFAR /
                                          WGCSL "future": steps t+1..T)
final     ``T - 1``                       ``T - t``
episode   uniform in ``{0, ..., T-1}``    ``1 - t .. T - t`` (may be <= 0)
random    any transition of the dataset   ``-1`` (not in this episode)
current   (the goal is kept)              ``-1``
geometric ``min(t + k, T) - 1``, with     ``min(k, T - t)``: OGBench's
          ``k ~ Geometric(1 - discount)`` ``value_geom_sample`` (truncated
          on ``{1, 2, ...}``              geometric, mass piled on ``T - t``)
========= =============================== ==================================

Differences from :class:`torchrl.data.HERReplayBuffer`: its "future" goal is
the *current*-state achieved goal at a step in ``[t, end]`` (offset 0
allowed), it detects episodes with ``nonzero()`` at sample time (a host sync
that breaks ``torch.compile``), it gives no goal offset and no initial state,
and it is a buffer class rather than a transform for any buffer.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.data import ReplayBuffer, TensorStorage
from torchrl.envs.transforms import Transform

from torchrl_gofar.envs.registry import GoalTask, get_task

# goal sources in the order of the mixture probabilities (``goal_source`` indexes it;
# new ones are appended): the contract with the losses, in the bottom layer
from torchrl_gofar.goal_sources import STRATEGIES

__all__ = ["HindsightRelabel", "STRATEGIES"]

_CURRENT, _FUTURE, _FINAL, _EPISODE, _RANDOM, _GEOMETRIC = range(6)

GoalFn = Callable[[Tensor, Tensor], Tensor]


def _strategy_probs(strategy: str | Mapping[str, float], relabel_ratio: float | None) -> Tensor:
    if isinstance(strategy, str):
        if strategy not in STRATEGIES[1:]:
            raise ValueError(f"Unknown strategy {strategy!r}; choose from {STRATEGIES[1:]}.")
        ratio = 1.0 if relabel_ratio is None else float(relabel_ratio)
        if not 0.0 <= ratio <= 1.0:
            raise ValueError(f"relabel_ratio must lie in [0, 1], got {relabel_ratio}.")
        probs = {"current": 1.0 - ratio, strategy: ratio}
    else:
        if relabel_ratio is not None:
            raise ValueError("Give either a mixture of strategies or a relabel_ratio, not both.")
        unknown = set(strategy) - set(STRATEGIES)
        if unknown:
            raise ValueError(f"Unknown strategies {sorted(unknown)}; choose from {STRATEGIES}.")
        probs = dict(strategy)
        if any(p < 0 for p in probs.values()) or abs(sum(probs.values()) - 1.0) > 1e-6:
            raise ValueError(f"Mixture probabilities must be >= 0 and sum to 1, got {probs}.")
    return torch.tensor([float(probs.get(name, 0.0)) for name in STRATEGIES], dtype=torch.float64)


class HindsightRelabel(Transform):
    """Relabel the goals of sampled transitions in hindsight.

    Append it to a replay buffer over an episodic dataset
    (``rb.append_transform(HindsightRelabel.from_dataset(dataset, ...))``). For
    every sampled transition it picks a goal source (see the module docstring)
    and writes:

    * ``desired_goal`` and ``("next", "desired_goal")``: the new goal;
    * ``("next", "reward")`` = ``reward_fn(("next", "achieved_goal"), goal)``
      and ``("next", "is_success")`` = ``success_fn(...)`` (``[*B, 1]``);
    * ``("next", "terminated")`` / ``("next", "done")`` = success, when
      ``terminate_on_success`` (otherwise they are left as stored);
    * ``goal_offset`` (int64 ``[*B]``): steps from ``t`` to the state that
      achieved the goal, for WGCSL's ``gamma ** offset`` weight; ``-1`` for
      kept and random goals;
    * ``goal_source`` (int64 ``[*B]``): index into :data:`STRATEGIES`;
    * ``("initial", "observation")``, ``("initial", "achieved_goal")`` and
      ``("initial", "desired_goal")``: the first state of the transition's
      episode with the (new) goal, the layout
      :class:`~torchrl_gofar.objectives.GoFARLoss` reads for its s0 term.

    Args:
        next_achieved_goal: ``[N, goal_dim]`` storage column
            ``("next", "achieved_goal")`` (kept by reference).
        episode_start: ``[E]`` first row of each episode.
        episode_length: ``[E]`` number of transitions of each episode.
        initial_observation: ``[E, obs_dim]`` first observation of each episode.
        initial_achieved_goal: ``[E, goal_dim]`` first achieved goal of each episode.
        reward_fn: vectorised ``(achieved_goal, desired_goal) -> reward``
            (the task's, e.g. ``get_task("FetchPush").reward_fn``).
        success_fn: vectorised ``(achieved_goal, desired_goal) -> bool``.

    Keyword Args:
        strategy: ``"future"`` (default), ``"final"``, ``"episode"``,
            ``"random"``, ``"geometric"``, or a mixture ``{"current": p0,
            "geometric": p1, "random": p2, ...}`` of goal sources summing to
            one (e.g. OGBench's value-goal sampler, ``{"current": 0.2,
            "geometric": 0.5, "random": 0.3}`` with ``geometric_discount`` the
            task's discount; see ``docs/relabeling.md`` for how its "current"
            differs).
        relabel_ratio: with a single strategy, the probability of relabeling
            a transition (else its goal is kept). Defaults to 1.
        geometric_discount: the discount ``gamma`` of the ``"geometric"``
            source, whose offsets ``k ~ Geometric(1 - gamma)`` on ``{1, 2,
            ...}`` (mean ``1 / (1 - gamma)``) are clipped to the episode's
            end; in ``(0, 1)``, default 0.99. Unused by the other sources.
        terminate_on_success: set ``terminated`` (and ``done``) to the
            recomputed success (for tasks whose episodes end at the goal).
        generator: optional ``torch.Generator`` for reproducible sampling
            (on the device the transform relabels on).

    The storage columns and the episode index are registered as
    **non-persistent buffers**: ``.to(device)`` moves them with the transform,
    but ``state_dict()`` leaves them out, as it would otherwise hold a copy of
    the dataset's goal column; they are rebuilt from the data
    (:meth:`from_dataset`, :meth:`from_replay_buffer`, :meth:`set_index`).

    Examples:
        >>> import torch
        >>> from torchrl_gofar.data.relabel import HindsightRelabel
        >>> # two episodes of 3 and 2 transitions; next achieved goal of row i is [i]
        >>> relabel = HindsightRelabel(
        ...     next_achieved_goal=torch.arange(5.0)[:, None],
        ...     episode_start=torch.tensor([0, 3]),
        ...     episode_length=torch.tensor([3, 2]),
        ...     initial_observation=torch.zeros(2, 4),
        ...     initial_achieved_goal=torch.zeros(2, 1),
        ...     reward_fn=lambda ag, g: 0.0 - ((ag - g).norm(dim=-1) > 0.5).float(),
        ...     success_fn=lambda ag, g: (ag - g).norm(dim=-1) < 0.5,
        ...     strategy="final",
        ... )
        >>> from tensordict import TensorDict
        >>> batch = TensorDict({
        ...     "episode": torch.tensor([0, 1]), "step": torch.tensor([0, 1]),
        ...     "desired_goal": torch.zeros(2, 1),
        ...     "next": {"achieved_goal": torch.tensor([[0.0], [4.0]])},
        ... }, [2])
        >>> out = relabel(batch)
        >>> out["desired_goal"].squeeze(-1), out["goal_offset"], out["next", "reward"].squeeze(-1)
        (tensor([2., 4.]), tensor([3, 1]), tensor([-1.,  0.]))
    """

    def __init__(
        self,
        next_achieved_goal: Tensor,
        episode_start: Tensor,
        episode_length: Tensor,
        initial_observation: Tensor,
        initial_achieved_goal: Tensor,
        reward_fn: GoalFn,
        success_fn: GoalFn,
        *,
        strategy: str | Mapping[str, float] = "future",
        relabel_ratio: float | None = None,
        geometric_discount: float = 0.99,
        terminate_on_success: bool = False,
        generator: torch.Generator | None = None,
        episode_key: NestedKey = "episode",
        step_key: NestedKey = "step",
        goal_key: NestedKey = "desired_goal",
        achieved_goal_key: NestedKey = "achieved_goal",
        observation_key: NestedKey = "observation",
        initial_key: NestedKey = "initial",
        offset_key: NestedKey = "goal_offset",
        source_key: NestedKey = "goal_source",
    ) -> None:
        super().__init__(in_keys=[episode_key, step_key], out_keys=[goal_key, offset_key])
        if next_achieved_goal.ndim != 2:
            raise ValueError(
                f"next_achieved_goal must be [N, goal_dim], got {tuple(next_achieved_goal.shape)}."
            )
        if episode_start.shape != episode_length.shape or episode_start.ndim != 1:
            raise ValueError("episode_start and episode_length must be matching 1-D tensors.")
        if initial_observation.shape[0] != episode_start.shape[0]:
            raise ValueError("initial_observation needs one row per episode.")
        device = next_achieved_goal.device
        # buffers: .to(device) moves them with the transform; non-persistent, so a
        # state_dict does not copy the dataset (the index is rebuilt from the data)
        for name, value in (
            ("next_achieved_goal", next_achieved_goal),
            ("episode_start", episode_start.to(device=device, dtype=torch.int64)),
            ("episode_length", episode_length.to(device=device, dtype=torch.int64)),
            ("initial_observation", initial_observation.to(device)),
            ("initial_achieved_goal", initial_achieved_goal.to(device)),
        ):
            self.register_buffer(name, value, persistent=False)
        self.reward_fn = reward_fn
        self.success_fn = success_fn
        self.probs = _strategy_probs(strategy, relabel_ratio)
        discount = float(geometric_discount)
        if not 0.0 < discount < 1.0:
            raise ValueError(f"geometric_discount must lie in (0, 1), got {geometric_discount}.")
        self.geometric_discount = discount
        # a Python constant: mixtures without "geometric" never draw its uniforms,
        # so their random streams (and seeded batches) are those of earlier versions
        self._geometric = bool(self.probs[_GEOMETRIC] > 0)
        self._log_discount = math.log(discount)
        cum = torch.cumsum(self.probs, 0)
        # every u in [0, 1) must land in a source with positive probability,
        # whatever the rounding of the cumulative sum
        cum[int(torch.nonzero(self.probs > 0).max()) :] = 2.0
        self.register_buffer(
            "_cum_probs", cum.to(device=device, dtype=torch.float32), persistent=False
        )
        self.terminate_on_success = bool(terminate_on_success)
        self.generator = generator
        self.episode_key = episode_key
        self.step_key = step_key
        self.goal_key = goal_key
        self.achieved_goal_key = achieved_goal_key
        self.observation_key = observation_key
        self.initial_key = initial_key
        self.offset_key = offset_key
        self.source_key = source_key
        self._num_rows = next_achieved_goal.shape[0]

    @classmethod
    def from_dataset(cls, dataset, *, task=None, device=None, **kwargs) -> HindsightRelabel:
        """Build from an :class:`~torchrl_gofar.data.EpisodicDataset` (reads its task's goal functions).

        ``device``: where the transform keeps its columns and draws its random
        numbers (e.g. the GPU the replay buffer's storage lives on); the
        dataset's device by default.
        """
        task = get_task(task if task is not None else dataset.task)
        data = dataset.data
        start = dataset.episode_start
        next_ag = data.get(("next", "achieved_goal"))
        return cls(
            # every other column follows next_achieved_goal's device; an ordinary tensor,
            # not a memory map: each batch gathers from it
            next_achieved_goal=(next_ag if device is None else next_ag.to(device)).clone(),
            episode_start=start,
            episode_length=dataset.episode_length,
            initial_observation=data.get("observation")[start],
            initial_achieved_goal=data.get("achieved_goal")[start],
            reward_fn=task.reward_fn,
            success_fn=task.success_fn,
            **kwargs,
        )

    @classmethod
    def from_replay_buffer(
        cls,
        buffer: ReplayBuffer | TensorStorage,
        task: str | GoalTask,
        **kwargs: Any,
    ) -> HindsightRelabel:
        """Build from a TorchRL replay buffer (or its storage) holding an episodic dataset.

        ``buffer``: a :class:`~torchrl.data.ReplayBuffer` whose storage is a
        :class:`~torchrl.data.TensorStorage` (e.g. ``LazyTensorStorage``,
        ``LazyMemmapStorage``, or ``dataset.to_replay_buffer(...)``'s), or
        that storage itself. Its filled rows must hold whole episodes in
        order, as :class:`~torchrl_gofar.data.EpisodicDataset` lays them out:
        an int ``episode`` column numbering them ``0, 1, ...`` and a ``step``
        column ``0 .. T-1`` within each (a ring buffer that has overwritten
        its first rows does not qualify: use :meth:`set_index` for that).

        The transform keeps a reference to the storage's
        ``("next", "achieved_goal")`` column (no copy: rows written later are
        seen once :meth:`set_index` admits them) and relabels on that
        column's device, the storage's. ``task`` gives ``reward_fn`` /
        ``success_fn``; ``kwargs`` go to the constructor. Building the index
        reads the ``episode`` / ``step`` columns once (one host sync, here
        only). Raises ``ValueError`` for an empty storage or another layout.
        """
        storage = getattr(buffer, "storage", buffer)
        if not isinstance(storage, TensorStorage):
            raise ValueError(
                f"{type(storage).__name__} is not a TensorStorage (e.g. LazyTensorStorage, "
                "LazyMemmapStorage, or dataset.to_replay_buffer()'s)."
            )
        num_rows = len(storage)
        if num_rows == 0:
            raise ValueError("the replay buffer's storage is empty.")
        table = storage._storage
        if not isinstance(table, TensorDictBase):
            raise ValueError(f"the storage must hold a TensorDict, got {type(table).__name__}.")
        if table.batch_dims != 1:
            raise ValueError(f"the storage must be 1-D, got batch size {list(table.batch_size)}.")
        filled = table[:num_rows]
        start, length = _episode_index(filled.get("episode", None), filled.get("step", None))
        task = get_task(task)
        relabel = cls(
            # the whole column (a reference); "random" goals come from the filled rows
            next_achieved_goal=table.get(("next", "achieved_goal")),
            episode_start=start,
            episode_length=length,
            initial_observation=filled.get("observation")[start],
            initial_achieved_goal=filled.get("achieved_goal")[start],
            reward_fn=task.reward_fn,
            success_fn=task.success_fn,
            **kwargs,
        )
        relabel._num_rows = num_rows
        return relabel

    def set_index(
        self,
        episode_start: Tensor,
        episode_length: Tensor,
        initial_observation: Tensor,
        initial_achieved_goal: Tensor,
        num_rows: int | None = None,
    ) -> None:
        """Refresh the episode index of a growing buffer (only complete episodes)."""
        device = self.next_achieved_goal.device
        self.episode_start = episode_start.to(device=device, dtype=torch.int64)
        self.episode_length = episode_length.to(device=device, dtype=torch.int64)
        self.initial_observation = initial_observation.to(device)
        self.initial_achieved_goal = initial_achieved_goal.to(device)
        if num_rows is not None:
            self._num_rows = int(num_rows)

    def _rand(self, shape: torch.Size, device: torch.device) -> Tensor:
        return torch.rand(shape, device=device, generator=self.generator)

    def draw(self, episode: Tensor, step: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """The random part of relabelling, on plain tensors: ``(row, source, offset)``.

        ``row`` is the storage row whose ``("next", "achieved_goal")`` is the
        new goal (meaningless where ``source`` is ``current``), ``source`` the
        index into :data:`STRATEGIES` and ``offset`` the goal offset. It draws
        two uniform tensors of ``episode``'s shape from the generator, in a
        fixed order (the source, then the position), and a third one after
        them only when the mixture gives ``"geometric"`` a positive
        probability, so a mixture without ``"geometric"`` draws what it always
        drew (and recorded runs replay exactly).
        """
        shape = episode.shape
        device = episode.device
        start = self.episode_start[episode]
        length = self.episode_length[episode]
        source = torch.searchsorted(
            self._cum_probs, self._rand(shape, device).contiguous(), right=True
        )
        u = self._rand(shape, device)
        # min() guards against u * n rounding up to n in float32
        future = torch.minimum(step + (u * (length - step)).long(), length - 1)
        anywhere = torch.minimum((u * length).long(), length - 1)
        j = torch.where(
            source == _FINAL, length - 1, torch.where(source == _EPISODE, anywhere, future)
        )
        in_episode = (source == _FUTURE) | (source == _FINAL) | (source == _EPISODE)
        if self._geometric:  # its uniform comes last: the other sources' draws are unchanged
            geometric = source == _GEOMETRIC
            j = torch.where(geometric, self._geometric_step(step, length), j)
            in_episode = in_episode | geometric
        row = torch.where(
            source == _RANDOM,
            (u * self._num_rows).long().clamp(max=self._num_rows - 1),
            start + j,
        )
        offset = torch.where(in_episode, j + 1 - step, torch.full_like(step, -1))
        return row, source, offset

    def _geometric_step(self, step: Tensor, length: Tensor) -> Tensor:
        """``t + min(k, T - t) - 1`` with ``k ~ Geometric(1 - gamma)`` on ``{1, 2, ...}``.

        Inverse CDF: ``P(k > n) = gamma ** n``, so ``k = 1 + floor(log(1 - u) /
        log(gamma))`` for ``u`` uniform in ``[0, 1)`` (``1 - u`` in ``(0, 1]``:
        the log is finite). One uniform per sample, drawn after the others.
        """
        u = self._rand(step.shape, step.device)
        # clamp before the cast (a tiny 1 - u with gamma near 1 is a huge float)
        k = (torch.log1p(-u) / self._log_discount).floor().clamp(max=2.0**31).long() + 1
        return step + torch.minimum(k, length - step) - 1

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        episode = tensordict.get(self.episode_key, None)
        step = tensordict.get(self.step_key, None)
        if episode is None or step is None:
            raise KeyError(
                f"HindsightRelabel needs the {self.episode_key!r} and {self.step_key!r} columns "
                "of an episodic dataset in the sampled batch."
            )
        device = self.next_achieved_goal.device
        episode = episode.to(device)
        step = step.to(device)
        row, source, offset = self.draw(episode, step)
        new_goal = self.next_achieved_goal[row]
        keep = (source == _CURRENT).unsqueeze(-1)
        old_goal = tensordict.get(self.goal_key).to(device)
        goal = torch.where(keep, old_goal, new_goal.to(old_goal.dtype))

        next_td = tensordict.get("next")
        next_ag = next_td.get(self.achieved_goal_key).to(device)
        reward = self.reward_fn(next_ag, goal)
        success = self.success_fn(next_ag, goal)
        tensordict.set(self.goal_key, goal)
        next_td.set(self.goal_key, goal)
        reward_like = next_td.get("reward", None)
        reward_dtype = reward_like.dtype if reward_like is not None else torch.float32
        next_td.set("reward", reward.unsqueeze(-1).to(reward_dtype))
        next_td.set("is_success", success.unsqueeze(-1).to(torch.bool))
        if self.terminate_on_success:
            terminated = success.unsqueeze(-1).to(torch.bool)
            truncated = next_td.get("truncated", torch.zeros_like(terminated))
            next_td.set("terminated", terminated)
            next_td.set("done", terminated | truncated)
        tensordict.set(self.offset_key, offset)
        tensordict.set(self.source_key, source)
        tensordict.set(
            (*_as_tuple(self.initial_key), *_as_tuple(self.observation_key)),
            self.initial_observation[episode],
        )
        tensordict.set(
            (*_as_tuple(self.initial_key), *_as_tuple(self.achieved_goal_key)),
            self.initial_achieved_goal[episode],
        )
        tensordict.set((*_as_tuple(self.initial_key), *_as_tuple(self.goal_key)), goal)
        return tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError(
            "HindsightRelabel is a replay-buffer transform: append it to a buffer "
            "(rb.append_transform(...)), not to an environment."
        )

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict  # writing to the buffer is unaffected

    def __repr__(self) -> str:
        mix = {n: round(float(p), 4) for n, p in zip(STRATEGIES, self.probs, strict=True) if p > 0}
        return (
            f"{type(self).__name__}(strategy={mix}, episodes={self.episode_start.numel()}, "
            f"rows={self._num_rows}, terminate_on_success={self.terminate_on_success}"
            + (f", geometric_discount={self.geometric_discount}" if self._geometric else "")
            + ")"
        )


def _as_tuple(key: NestedKey) -> tuple[str, ...]:
    return key if isinstance(key, tuple) else (key,)


def _episode_index(episode: Tensor | None, step: Tensor | None) -> tuple[Tensor, Tensor]:
    """``(episode_start, episode_length)`` of rows holding episodes ``0, 1, ...`` in order."""
    if episode is None or step is None:
        raise ValueError(
            "the storage needs the 'episode' and 'step' columns of an episodic dataset."
        )
    episode, step = episode.reshape(-1).long(), step.reshape(-1).long()
    ids, length = torch.unique_consecutive(episode, return_counts=True)
    start = torch.cumsum(length, 0) - length
    rows = torch.arange(episode.numel(), device=episode.device)
    in_order = torch.equal(ids, torch.arange(ids.numel(), device=ids.device))
    if not in_order or not torch.equal(step, rows - torch.repeat_interleave(start, length)):
        raise ValueError(
            "the storage's rows are not whole episodes 0, 1, ... in order with steps 0..T-1 "
            "(the EpisodicDataset layout); build the index yourself and use set_index()."
        )
    return start, length
