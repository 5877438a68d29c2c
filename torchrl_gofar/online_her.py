"""Online DDPG + HER: train goal-conditioned experts where no scripted one exists.

The paper's mixtures (appendix G.3) need expert episodes for FetchSlide and
HandReach, for which no scripted controller is known. This module trains them
online with DDPG (Lillicrap et al., 2016) and hindsight experience replay
(HER, Andrychowicz et al., 2017), built from TorchRL pieces:

* :class:`~torchrl.objectives.DDPGLoss` (not re-implemented) in
  :class:`HERDDPGLoss`, which adds the target clamp and HER's action penalty;
* :class:`ClampedTD0Estimator`, a :class:`~torchrl.objectives.value.TD0Estimator`
  whose bootstrapped target ``r + gamma * Q'(s', pi'(s'), g)`` is clamped to
  the range of possible returns, ``[-1/(1-gamma), 0]`` for {-1, 0} rewards
  (the public HER / GoFAR-DDPG code's ``clip_return``);
* :class:`~torchrl.objectives.SoftUpdate` for the target networks;
* :class:`EpisodeReplayBuffer`: a :class:`~torchrl.data.TensorDictReplayBuffer`
  on a preallocated :class:`~torchrl.data.TensorStorage`, written episode-major
  in the :class:`~torchrl_gofar.data.EpisodicDataset` layout (``episode`` /
  ``step`` columns) with :class:`~torchrl_gofar.data.HindsightRelabel`
  appended as its sample transform and its episode index refreshed with
  ``set_index`` after every write;
* :class:`GoalNormalizer`: running mean / std of observations and goals
  (clipped at 5), outside the networks so that DDPG's target networks share it
  (as in the public HER code).

:func:`train_ddpg_her` runs the loop (collect full episodes with exploration,
write them, update the normaliser, ``updates_per_cycle`` gradient steps, one
soft target update per cycle, periodic deterministic evaluation with
:func:`~torchrl_gofar.evaluation.evaluate`, checkpoints) and
:func:`load_her_policy` turns a checkpoint into a TorchRL policy for
:func:`~torchrl_gofar.data.collect` and :func:`~torchrl_gofar.evaluation.evaluate`.
See ``docs/online_her.md``.
"""

from __future__ import annotations

import math
import os
import pickle
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import Tensor
from torchrl.data import RandomSampler, TensorDictReplayBuffer, TensorStorage
from torchrl.envs.utils import ExplorationType, exploration_type, set_exploration_type
from torchrl.objectives import SoftUpdate

from torchrl_gofar._atomic import atomic_path
from torchrl_gofar.data.relabel import HindsightRelabel
from torchrl_gofar.envs.registry import GoalTask, get_task, make_env
from torchrl_gofar.networks import (
    GoalConditionedActor,
    GoalConditionedCritic,
    GoalNormalizer,
    make_goal_actor_critic,
)
from torchrl_gofar.objectives.ddpg_her import ClampedTD0Estimator, HERDDPGLoss

__all__ = [
    "CHECKPOINT_FORMAT",
    "ClampedTD0Estimator",
    "EpisodeReplayBuffer",
    "GoalConditionedActor",
    "GoalConditionedCritic",
    "GoalNormalizer",
    "HERDDPGLoss",
    "HERExploration",
    "HERPolicyFactory",
    "load_her_checkpoint",
    "load_her_policy",
    "make_goal_actor_critic",
    "return_bounds",
    "save_her_checkpoint",
    "train_ddpg_her",
]

CHECKPOINT_FORMAT = "torchrl_gofar.online_her"
CHECKPOINT_VERSION = 1

#: keys the networks read (written by :class:`GoalNormalizer`)
OBS_NORM_KEY = "observation_norm"
GOAL_NORM_KEY = "desired_goal_norm"
ACTION_KEY = "action"
VALUE_KEY = "state_action_value"


# Normaliser and networks live in the shared factory (torchrl_gofar.networks);
# they are re-exported here for backward compatibility.


class HERExploration(TensorDictModuleBase):
    """HER's exploration: Gaussian noise, then a uniformly random action with probability ``random_eps``.

    ``a <- clip(a + noise * max_action * N(0, I), -max_action, max_action)``,
    then with probability ``random_eps`` (per env) ``a <- U(-max_action,
    max_action)`` (the original HER baselines: ``noise_eps=0.2``,
    ``random_eps=0.3``). Active unless TorchRL's exploration type is
    deterministic / mode / mean, so :func:`~torchrl_gofar.evaluation.evaluate`
    (which sets ``ExplorationType.DETERMINISTIC``) sees the bare actor.
    """

    def __init__(
        self,
        noise: float = 0.2,
        random_eps: float = 0.3,
        *,
        max_action: float = 1.0,
        action_key: str = ACTION_KEY,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        if noise < 0 or not 0 <= random_eps <= 1:
            raise ValueError(
                f"need noise >= 0 and random_eps in [0, 1], got {noise}, {random_eps}."
            )
        self.in_keys = [action_key]
        self.out_keys = [action_key]
        self.noise = float(noise)
        self.random_eps = float(random_eps)
        self.max_action = float(max_action)
        self.generator = generator

    @staticmethod
    def active() -> bool:
        return exploration_type() not in (
            ExplorationType.DETERMINISTIC,
            ExplorationType.MODE,
            ExplorationType.MEAN,
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self.active() or (self.noise == 0 and self.random_eps == 0):
            return tensordict
        key = self.in_keys[0]
        action = tensordict.get(key)
        gen, m = self.generator, self.max_action
        noisy = action + self.noise * m * torch.randn(
            action.shape, generator=gen, dtype=action.dtype, device=action.device
        )
        noisy = noisy.clamp(-m, m)
        uniform = (
            torch.rand(action.shape, generator=gen, dtype=action.dtype, device=action.device) * 2
            - 1
        ) * m
        pick = (
            torch.rand(action.shape[:-1], generator=gen, device=action.device) < self.random_eps
        ).unsqueeze(-1)
        tensordict.set(key, torch.where(pick, uniform, noisy))
        return tensordict

    def __repr__(self) -> str:
        return f"{type(self).__name__}(noise={self.noise}, random_eps={self.random_eps})"


# --------------------------------------------------------------------------- loss


def return_bounds(task: str | GoalTask, gamma: float) -> tuple[float, float]:
    """Range of discounted returns of a task's sparse rewards.

    ``[-1/(1-gamma), 0]`` for {-1, 0} rewards (``return_offset == 1``: Fetch,
    HandReach) and ``[0, 1/(1-gamma)]`` for {0, 1} rewards.
    """
    horizon = 1.0 / (1.0 - gamma)
    return (-horizon, 0.0) if get_task(task).return_offset == 1.0 else (0.0, horizon)


# ClampedTD0Estimator and HERDDPGLoss live with the other losses (objectives import no
# training loop); they are re-exported here, where the online trainer uses them.


# --------------------------------------------------------------------------- buffer

_FLOAT_KEYS = ("observation", "achieved_goal", "desired_goal")
_FLAG_KEYS = ("done", "terminated", "truncated", "is_success")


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
        self.device = torch.device(device)
        self.data = self._allocate()
        kwargs = {} if generator is None else {"generator": generator}
        self.rb = TensorDictReplayBuffer(
            storage=TensorStorage(self.data, device=self.device),
            sampler=RandomSampler(),
            batch_size=batch_size,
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
        return self.rb.sample(batch_size)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(task={self.task.name}, episodes={self.num_episodes}/"
            f"{self.max_episodes}, T={self.episode_length}, relabel={self.relabel!r})"
        )


# --------------------------------------------------------------------------- checkpoints


def _policy(normalizer: GoalNormalizer, actor: TensorDictModule, exploration=None):
    modules = [normalizer, actor] + ([exploration] if exploration is not None else [])
    return TensorDictSequential(*modules, selected_out_keys=[ACTION_KEY])


def save_her_checkpoint(
    path: str | os.PathLike,
    *,
    actor: TensorDictModule,
    normalizer: GoalNormalizer,
    config: dict[str, Any],
    critic: TensorDictModule | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Save actor, normaliser (and critic) state with the config, atomically.

    The file holds only tensors and plain containers, so it loads with
    ``torch.load(weights_only=True)``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "config": dict(config),
        "actor": actor.module.state_dict(),
        "normalizer": normalizer.state_dict(),
        "critic": critic.module.state_dict() if critic is not None else None,
        "extra": dict(extra or {}),
    }
    with atomic_path(path) as tmp:  # a checkpoint is complete or absent
        torch.save(state, tmp)
    return path


def load_her_checkpoint(path: str | os.PathLike, *, map_location="cpu") -> dict[str, Any]:
    """The raw checkpoint dict (``config``, ``actor``, ``normalizer``, ``critic``, ``extra``)."""
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError) as err:
        raise ValueError(
            f"{path} is not a readable {CHECKPOINT_FORMAT} checkpoint: {err}"
        ) from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a {CHECKPOINT_FORMAT} checkpoint.")
    if state.get("version") != CHECKPOINT_VERSION:
        raise ValueError(
            f"{path}: checkpoint version {state.get('version')} is not supported "
            f"(this package reads version {CHECKPOINT_VERSION})."
        )
    return state


def _build_from_config(config: dict[str, Any]):
    normalizer = GoalNormalizer(
        config["obs_dim"],
        config["goal_dim"],
        clip_range=config["clip_range"],
        clip_obs=config["clip_obs"],
    )
    actor, critic = make_goal_actor_critic(
        config["obs_dim"],
        config["goal_dim"],
        config["action_dim"],
        hidden=config["hidden"],
        max_action=config["max_action"],
    )
    return normalizer, actor, critic


def load_her_policy(
    path: str | os.PathLike,
    *,
    device: torch.device | str = "cpu",
    noise: float = 0.0,
    random_eps: float = 0.0,
    seed: int | None = None,
) -> TensorDictSequential:
    """A TorchRL policy (``observation, desired_goal -> action``) from a checkpoint.

    Deterministic by default. With ``noise`` / ``random_eps`` it appends a
    :class:`HERExploration` (seeded by ``seed``), active except under a
    deterministic exploration type, e.g. to collect noisier expert data with
    :func:`~torchrl_gofar.data.collect` while :func:`~torchrl_gofar.evaluation.evaluate`
    still sees the bare actor. For ``collect(..., num_workers > 0)`` pass a
    :class:`HERPolicyFactory` instead (it loads the checkpoint in each worker).
    """
    state = load_her_checkpoint(path)
    config = state["config"]
    normalizer, actor, _ = _build_from_config(config)
    normalizer.load_state_dict(state["normalizer"])
    actor.module.load_state_dict(state["actor"])
    exploration = None
    if noise > 0 or random_eps > 0:
        gen = torch.Generator().manual_seed(seed) if seed is not None else None
        exploration = HERExploration(
            noise, random_eps, max_action=config["max_action"], generator=gen
        )
    policy = _policy(normalizer, actor, exploration).to(device)
    policy.eval()
    policy.requires_grad_(False)
    policy.her_config = config
    return policy


class HERPolicyFactory:
    """Picklable zero-argument factory of :func:`load_her_policy` for :func:`~torchrl_gofar.data.collect` workers."""

    factory = True  # collect() calls factories in each worker

    def __init__(self, path: str | os.PathLike, **kwargs) -> None:
        self.path = str(path)
        self.kwargs = kwargs

    def __call__(self) -> TensorDictSequential:
        return load_her_policy(self.path, **self.kwargs)

    def __repr__(self) -> str:
        args = "".join(f", {k}={v!r}" for k, v in self.kwargs.items())
        return f"DDPG+HER expert ({self.path}{args})"


# --------------------------------------------------------------------------- training


def _episodes_success(rollout: TensorDictBase) -> float:
    return float(rollout.get(("next", "is_success"))[:, -1].float().mean())


def train_ddpg_her(
    task: str | GoalTask,
    *,
    total_steps: int | None = None,
    epochs: int | None = None,
    cycles_per_epoch: int = 50,
    num_envs: int = 2,
    batch_size: int = 256,
    buffer_size: int = 1_000_000,
    relabel_ratio: float = 0.8,
    gamma: float = 0.98,
    lr: float = 1e-3,
    actor_lr: float | None = None,
    tau: float = 0.05,
    noise: float = 0.2,
    random_eps: float = 0.3,
    action_l2: float = 1.0,
    updates_per_cycle: int = 40,
    hidden: Sequence[int] = (256, 256, 256),
    clip_target: bool = True,
    eval_every: int | None = 5000,
    eval_episodes: int = 10,
    eval_seed: int | None = None,
    seed: int = 0,
    checkpoint_path: str | os.PathLike | None = None,
    progress: bool = True,
    max_minutes: float | None = None,
    device: torch.device | str = "cpu",
) -> tuple[TensorDictSequential, dict[str, list]]:
    """Train a goal-conditioned DDPG + HER expert online.

    Each *cycle* rolls out one full episode in each of ``num_envs`` envs with
    the current actor plus :class:`HERExploration`, writes them to an
    :class:`EpisodeReplayBuffer`, updates the :class:`GoalNormalizer` with the
    relabeled new transitions (as the public HER code), makes
    ``updates_per_cycle`` gradient steps of :class:`HERDDPGLoss` on relabeled
    batches, then one :class:`~torchrl.objectives.SoftUpdate` of the target
    networks (HER updates its targets once per cycle). Defaults are the
    public HER / GoFAR code's (see ``docs/online_her.md``): 2 episodes and 40
    updates per cycle, 50 cycles per epoch, batch 256, gamma 0.98, lr 1e-3,
    polyak 0.95 (``tau=0.05``), relabel ratio 0.8, noise 0.2, random actions
    0.3, action penalty 1, targets clamped to :func:`return_bounds`.

    Args:
        task: a registered goal task (actions in ``[-1, 1]``).
        total_steps: env steps to train for (rounded up to whole cycles of
            ``num_envs * max_steps`` steps).
        epochs: alternatively, epochs of ``cycles_per_epoch`` cycles.
        max_minutes: wall-clock budget; training stops after the cycle that
            crosses it (then a final evaluation and checkpoint). With neither
            ``total_steps`` nor ``epochs``, it is the only limit.
        eval_every: evaluate (``eval_episodes`` deterministic episodes with
            :func:`~torchrl_gofar.evaluation.evaluate`, always the same seeds
            ``eval_seed``) every this many env steps, and at the end;
            ``None`` / ``0`` evaluates only at the end; ``eval_episodes=0``
            never.
        checkpoint_path: if given, a checkpoint (:func:`load_her_policy`) is
            saved there at every evaluation and at the end, and the one with
            the best evaluation success so far at ``<stem>.best<suffix>``.
        seed: seeds torch's global RNG (network init), the envs, exploration,
            sampling and relabeling.
        clip_target: clamp DDPG's target to :func:`return_bounds`.

    Returns:
        ``(policy, history)``: the final deterministic policy
        (``TensorDictSequential`` normaliser -> actor) and a dict of lists,
        one entry per evaluation: ``env_steps``, ``updates``, ``wall_s``,
        ``success_rate``, ``discounted_return``, ``final_distance``,
        ``train_success`` (success of the exploration episodes since the last
        evaluation), ``loss_actor``, ``loss_value``, ``q_mean``; plus
        ``history["config"]``.
    """
    goal_task = get_task(task)
    if total_steps is not None and epochs is not None:
        raise ValueError("give total_steps or epochs, not both.")
    if total_steps is None and epochs is None and max_minutes is None:
        raise ValueError("give total_steps, epochs or max_minutes.")
    if num_envs < 1 or updates_per_cycle < 0 or batch_size < 1:
        raise ValueError("num_envs and batch_size must be positive, updates_per_cycle >= 0.")
    steps_per_cycle = num_envs * goal_task.max_steps
    if total_steps is not None:
        num_cycles = max(1, math.ceil(total_steps / steps_per_cycle))
    elif epochs is not None:
        num_cycles = epochs * cycles_per_epoch
    else:
        num_cycles = None
    eval_cycles = max(1, round(eval_every / steps_per_cycle)) if eval_every else None
    eval_seed = seed + 1_000_003 if eval_seed is None else eval_seed
    device = torch.device(device)
    max_action = 1.0  # the registry's contract: actions in [-1, 1]

    torch.manual_seed(seed)
    gen = torch.Generator(device=device).manual_seed(seed)
    explore_gen = torch.Generator(device=device).manual_seed(seed + 1)
    normalizer = GoalNormalizer(goal_task.obs_dim, goal_task.goal_dim).to(device)
    actor, critic = make_goal_actor_critic(
        goal_task.obs_dim,
        goal_task.goal_dim,
        goal_task.action_dim,
        hidden=hidden,
        max_action=max_action,
    )
    actor, critic = actor.to(device), critic.to(device)
    bounds = return_bounds(goal_task, gamma) if clip_target else None
    loss = HERDDPGLoss(
        actor,
        critic,
        gamma=gamma,
        target_clamp=bounds,
        action_l2=action_l2,
        max_action=max_action,
    )
    target_updater = SoftUpdate(loss, tau=tau)
    optimizer = torch.optim.Adam(
        [
            {"params": list(loss.actor_network_params.values(True, True)), "lr": actor_lr or lr},
            {"params": list(loss.value_network_params.values(True, True)), "lr": lr},
        ]
    )
    exploration = HERExploration(noise, random_eps, max_action=max_action, generator=explore_gen)
    explore_policy = _policy(normalizer, actor, exploration)
    policy = _policy(normalizer, actor)
    buffer = EpisodeReplayBuffer(
        goal_task,
        buffer_size,
        batch_size=batch_size,
        relabel_ratio=relabel_ratio,
        generator=gen,
        device=device,
    )
    config = {
        "task": goal_task.name,
        "obs_dim": goal_task.obs_dim,
        "goal_dim": goal_task.goal_dim,
        "action_dim": goal_task.action_dim,
        "max_action": max_action,
        "hidden": list(hidden),
        "clip_range": normalizer.clip_range,
        "clip_obs": normalizer.clip_obs,
        "gamma": gamma,
        "target_clamp": list(bounds) if bounds is not None else None,
        "batch_size": batch_size,
        "buffer_size": buffer.capacity,
        "relabel_ratio": relabel_ratio,
        "lr": lr,
        "actor_lr": actor_lr or lr,
        "tau": tau,
        "noise": noise,
        "random_eps": random_eps,
        "action_l2": action_l2,
        "updates_per_cycle": updates_per_cycle,
        "num_envs": num_envs,
        "seed": seed,
        "eval_seed": eval_seed,
        "eval_episodes": eval_episodes,
        "versions": {"torch": str(torch.__version__), "torchrl": _version("torchrl")},
    }
    history: dict[str, list] = {
        k: []
        for k in (
            "env_steps",
            "updates",
            "wall_s",
            "success_rate",
            "discounted_return",
            "final_distance",
            "train_success",
            "loss_actor",
            "loss_value",
            "q_mean",
        )
    }
    history["config"] = config  # type: ignore[assignment]

    env = make_env(goal_task, num_envs=num_envs, seed=seed, device=device)
    eval_env = (
        make_env(goal_task, num_envs=min(num_envs, eval_episodes), device=device)
        if eval_episodes > 0
        else None
    )
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=num_cycles * steps_per_cycle if num_cycles is not None else None,
            unit="step",
            desc=f"DDPG+HER {goal_task.name}",
        )
    best = -1.0
    env_steps = updates = cycle = 0
    window = {"train_success": [], "loss_actor": [], "loss_value": [], "q_mean": []}
    last_success = float("nan")
    start = time.perf_counter()

    def do_eval() -> None:
        nonlocal best, last_success
        from torchrl_gofar.evaluation import evaluate

        summary = {}
        if eval_env is not None:
            policy.eval()
            summary = evaluate(
                policy, eval_env, episodes=eval_episodes, seed=eval_seed, gamma=gamma
            ).summary()
            policy.train()
        last_success = summary.get("success_rate", float("nan"))
        history["env_steps"].append(env_steps)
        history["updates"].append(updates)
        history["wall_s"].append(round(time.perf_counter() - start, 2))
        for k in ("success_rate", "discounted_return", "final_distance"):
            history[k].append(summary.get(k, float("nan")))
        for k, vals in window.items():
            history[k].append(sum(vals) / len(vals) if vals else float("nan"))
            vals.clear()
        if checkpoint_path is not None:
            extra = {
                "env_steps": env_steps,
                "updates": updates,
                "wall_s": history["wall_s"][-1],
                "evaluation": {k: float(v) for k, v in summary.items()},
                "history": {k: v for k, v in history.items() if k != "config"},
            }
            save = dict(actor=actor, normalizer=normalizer, config=config, critic=critic)
            save_her_checkpoint(checkpoint_path, extra=extra, **save)
            if eval_env is not None and last_success >= best:
                best = last_success
                p = Path(checkpoint_path)
                save_her_checkpoint(p.with_name(f"{p.stem}.best{p.suffix}"), extra=extra, **save)

    try:
        while num_cycles is None or cycle < num_cycles:
            with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
                rollout = env.rollout(
                    goal_task.max_steps, explore_policy, break_when_any_done=False
                )
            rows = buffer.extend(rollout)
            new = buffer.relabeled(rows)
            normalizer.update(new.get("observation"), new.get("desired_goal"))
            window["train_success"].append(_episodes_success(rollout))
            env_steps += steps_per_cycle
            cycle += 1

            for _ in range(updates_per_cycle):
                batch = buffer.sample()
                normalizer(batch)
                normalizer(batch.get("next"))
                out = loss(batch)
                total = out["loss_actor"] + out["loss_value"]
                if "loss_action_l2" in out.keys():
                    total = total + out["loss_action_l2"]
                optimizer.zero_grad(set_to_none=True)
                total.backward()
                optimizer.step()
                updates += 1
            if updates_per_cycle:
                target_updater.step()
                window["loss_actor"].append(float(out["loss_actor"].detach()))
                window["loss_value"].append(float(out["loss_value"].detach()))
                window["q_mean"].append(float(out["pred_value"].detach().mean()))

            elapsed = time.perf_counter() - start
            out_of_time = max_minutes is not None and elapsed >= 60 * max_minutes
            finished = out_of_time or (num_cycles is not None and cycle >= num_cycles)
            if (eval_cycles and cycle % eval_cycles == 0) or finished:
                do_eval()
            if bar is not None:
                bar.update(steps_per_cycle)
                bar.set_postfix(
                    steps_s=f"{env_steps / elapsed:.0f}",
                    upd_s=f"{updates / elapsed:.0f}",
                    success=f"{last_success:.2f}",
                )
            if out_of_time:
                break
    finally:
        if bar is not None:
            bar.close()
        env.close()
        if eval_env is not None:
            eval_env.close()
    policy.eval()
    return policy, history


def _version(name: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "unknown"
