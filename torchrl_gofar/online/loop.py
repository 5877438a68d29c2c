"""The online DDPG+HER training loop, one named step per stage of a cycle.

:func:`train_ddpg_her` runs the loop (collect full episodes with exploration,
write them, update the normaliser, ``updates_per_cycle`` gradient steps, one
soft target update per cycle, periodic deterministic evaluation with
:func:`~torchrl_gofar.evaluation.evaluate`, checkpoints). Its stages are:

* :func:`_setup`: seeds, networks and loss (:func:`make_learner`), exploration,
  :class:`EpisodeReplayBuffer`, config and history, envs, progress bar;
* :func:`_collect_round`: one exploration episode per env, stored, and the
  normaliser updated with the relabeled new transitions;
* :func:`_update_phase`: ``updates_per_cycle`` gradient steps and one soft
  target update (:meth:`HERLearner.update`);
* :func:`_end_of_cycle`: the time budget, :func:`_evaluate` when due (which
  records the history and calls :func:`_save_checkpoints`), the progress bar;
* :func:`_close`: the progress bar and envs, whatever happened.

The order of these steps is the order of the random draws (global RNG for the
network init, then the envs', the exploration's and the buffer's generators),
so a seed gives the same run.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_gofar.envs.registry import GoalTask, get_task, make_env
from torchrl_gofar.evaluation import evaluate
from torchrl_gofar.online.checkpoint import (
    best_checkpoint_path,
    save_her_checkpoint,
    training_config,
)
from torchrl_gofar.online.config import DDPGHERSettings, Schedule, make_schedule
from torchrl_gofar.online.episode_buffer import EpisodeReplayBuffer
from torchrl_gofar.online.learner import HERLearner, make_learner
from torchrl_gofar.online.policy import HERExploration, make_her_policy

__all__ = ["HISTORY_KEYS", "train_ddpg_her", "train_from_settings"]

#: the registry's contract: actions in [-1, 1]
MAX_ACTION = 1.0

#: the lists of a run's history, one entry per evaluation
HISTORY_KEYS = (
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
#: averaged over the cycles since the last evaluation
_WINDOW_KEYS = ("train_success", "loss_actor", "loss_value", "q_mean")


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

    The keyword arguments are the fields of :class:`DDPGHERSettings` (same
    names and defaults); :func:`train_from_settings` takes them as one object.
    """
    settings = DDPGHERSettings(
        total_steps=total_steps,
        epochs=epochs,
        cycles_per_epoch=cycles_per_epoch,
        num_envs=num_envs,
        batch_size=batch_size,
        buffer_size=buffer_size,
        relabel_ratio=relabel_ratio,
        gamma=gamma,
        lr=lr,
        actor_lr=actor_lr,
        tau=tau,
        noise=noise,
        random_eps=random_eps,
        action_l2=action_l2,
        updates_per_cycle=updates_per_cycle,
        hidden=hidden,
        clip_target=clip_target,
        eval_every=eval_every,
        eval_episodes=eval_episodes,
        eval_seed=eval_seed,
        seed=seed,
        checkpoint_path=checkpoint_path,
        progress=progress,
        max_minutes=max_minutes,
        device=device,
    )
    return train_from_settings(task, settings)


def train_from_settings(
    task: str | GoalTask, settings: DDPGHERSettings
) -> tuple[TensorDictSequential, dict[str, list]]:
    """:func:`train_ddpg_her` with its keyword arguments given as one :class:`DDPGHERSettings`."""
    goal_task = get_task(task)
    schedule = make_schedule(goal_task, settings)
    run = _setup(goal_task, settings, schedule)
    try:
        while schedule.num_cycles is None or run.cycle < schedule.num_cycles:
            _collect_round(run)
            _update_phase(run)
            if _end_of_cycle(run):
                break
    finally:
        _close(run)
    run.policy.eval()
    return run.policy, run.history


@dataclass
class _Run:
    """What one training run holds, and the counters its cycles advance."""

    task: GoalTask
    settings: DDPGHERSettings
    schedule: Schedule
    learner: HERLearner
    explore_policy: TensorDictSequential
    policy: TensorDictSequential
    buffer: EpisodeReplayBuffer
    config: dict[str, Any]
    history: dict[str, list]
    env: EnvBase
    eval_env: EnvBase | None
    bar: Any
    start: float
    best: float = -1.0
    env_steps: int = 0
    updates: int = 0
    cycle: int = 0
    last_success: float = math.nan
    window: dict[str, list[float]] = field(default_factory=lambda: {k: [] for k in _WINDOW_KEYS})


# --------------------------------------------------------------------------- setup


def _setup(task: GoalTask, settings: DDPGHERSettings, schedule: Schedule) -> _Run:
    """Seed, build the learner, policies and buffer, open the envs and the progress bar."""
    s = settings
    device = torch.device(s.device)
    torch.manual_seed(s.seed)
    gen = torch.Generator(device=device).manual_seed(s.seed)
    explore_gen = torch.Generator(device=device).manual_seed(s.seed + 1)
    learner = make_learner(
        task,
        hidden=s.hidden,
        gamma=s.gamma,
        clip_target=s.clip_target,
        action_l2=s.action_l2,
        tau=s.tau,
        lr=s.lr,
        actor_lr=s.actor_lr,
        max_action=MAX_ACTION,
        device=device,
    )
    exploration = HERExploration(
        s.noise, s.random_eps, max_action=MAX_ACTION, generator=explore_gen
    )
    explore_policy = make_her_policy(learner.normalizer, learner.actor, exploration)
    policy = make_her_policy(learner.normalizer, learner.actor)
    buffer = EpisodeReplayBuffer(
        task,
        s.buffer_size,
        batch_size=s.batch_size,
        relabel_ratio=s.relabel_ratio,
        generator=gen,
        device=device,
    )
    config = training_config(
        task,
        s,
        max_action=MAX_ACTION,
        normalizer=learner.normalizer,
        bounds=learner.bounds,
        buffer_size=buffer.capacity,
        eval_seed=schedule.eval_seed,
    )
    history = _new_history(config)
    env, eval_env = _open_envs(task, s, device)
    bar = _progress_bar(task, s, schedule)
    return _Run(
        task=task,
        settings=s,
        schedule=schedule,
        learner=learner,
        explore_policy=explore_policy,
        policy=policy,
        buffer=buffer,
        config=config,
        history=history,
        env=env,
        eval_env=eval_env,
        bar=bar,
        start=time.perf_counter(),
    )


def _new_history(config: dict[str, Any]) -> dict[str, list]:
    history: dict[str, list] = {k: [] for k in HISTORY_KEYS}
    history["config"] = config  # type: ignore[assignment]
    return history


def _open_envs(
    task: GoalTask, settings: DDPGHERSettings, device: torch.device
) -> tuple[EnvBase, EnvBase | None]:
    """The seeded training env (``num_envs`` in parallel) and the evaluation env (if any)."""
    env = make_env(task, num_envs=settings.num_envs, seed=settings.seed, device=device)
    eval_env = (
        make_env(task, num_envs=min(settings.num_envs, settings.eval_episodes), device=device)
        if settings.eval_episodes > 0
        else None
    )
    return env, eval_env


def _progress_bar(task: GoalTask, settings: DDPGHERSettings, schedule: Schedule) -> Any:
    if not settings.progress:
        return None
    from tqdm import tqdm

    cycles = schedule.num_cycles
    return tqdm(
        total=cycles * schedule.steps_per_cycle if cycles is not None else None,
        unit="step",
        desc=f"DDPG+HER {task.name}",
    )


# --------------------------------------------------------------------------- one cycle


def _episodes_success(rollout: TensorDictBase) -> float:
    return float(rollout.get(("next", "is_success"))[:, -1].float().mean())


def _collect_round(run: _Run) -> None:
    """One exploration episode per env, stored; the normaliser sees the relabeled new rows."""
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        rollout = run.env.rollout(run.task.max_steps, run.explore_policy, break_when_any_done=False)
    rows = run.buffer.extend(rollout)
    new = run.buffer.relabeled(rows)
    run.learner.normalizer.update(new.get("observation"), new.get("desired_goal"))
    run.window["train_success"].append(_episodes_success(rollout))
    run.env_steps += run.schedule.steps_per_cycle
    run.cycle += 1


def _update_phase(run: _Run) -> None:
    """``updates_per_cycle`` gradient steps and one soft target update; the last losses noted."""
    steps = run.settings.updates_per_cycle
    out = run.learner.update(run.buffer, steps)
    run.updates += steps
    if steps:
        run.window["loss_actor"].append(float(out["loss_actor"].detach()))
        run.window["loss_value"].append(float(out["loss_value"].detach()))
        run.window["q_mean"].append(float(out["pred_value"].detach().mean()))


def _end_of_cycle(run: _Run) -> bool:
    """Evaluate if due (or if the run ends here), advance the bar; ``True``: out of time."""
    s, schedule = run.settings, run.schedule
    elapsed = time.perf_counter() - run.start
    out_of_time = s.max_minutes is not None and elapsed >= 60 * s.max_minutes
    finished = out_of_time or (schedule.num_cycles is not None and run.cycle >= schedule.num_cycles)
    if (schedule.eval_cycles and run.cycle % schedule.eval_cycles == 0) or finished:
        _evaluate(run)
    if run.bar is not None:
        run.bar.update(schedule.steps_per_cycle)
        run.bar.set_postfix(
            steps_s=f"{run.env_steps / elapsed:.0f}",
            upd_s=f"{run.updates / elapsed:.0f}",
            success=f"{run.last_success:.2f}",
        )
    return out_of_time


# --------------------------------------------------------------------------- evaluation


def _evaluate(run: _Run) -> None:
    """Deterministic evaluation (same seeds every time), history entry, checkpoints."""
    s = run.settings
    summary: dict[str, float] = {}
    if run.eval_env is not None:
        run.policy.eval()
        summary = evaluate(
            run.policy,
            run.eval_env,
            episodes=s.eval_episodes,
            seed=run.schedule.eval_seed,
            gamma=s.gamma,
        ).summary()
        run.policy.train()
    run.last_success = summary.get("success_rate", math.nan)
    _record_evaluation(run, summary)
    if s.checkpoint_path is not None:
        _save_checkpoints(run, summary)


def _record_evaluation(run: _Run, summary: dict[str, float]) -> None:
    """Append one history entry; the window averages restart."""
    history = run.history
    history["env_steps"].append(run.env_steps)
    history["updates"].append(run.updates)
    history["wall_s"].append(round(time.perf_counter() - run.start, 2))
    for k in ("success_rate", "discounted_return", "final_distance"):
        history[k].append(summary.get(k, math.nan))
    for k, vals in run.window.items():
        history[k].append(sum(vals) / len(vals) if vals else math.nan)
        vals.clear()


def _save_checkpoints(run: _Run, summary: dict[str, float]) -> None:
    """The latest checkpoint, and the best-so-far one when this evaluation is the best."""
    path = run.settings.checkpoint_path
    extra = {
        "env_steps": run.env_steps,
        "updates": run.updates,
        "wall_s": run.history["wall_s"][-1],
        "evaluation": {k: float(v) for k, v in summary.items()},
        "history": {k: v for k, v in run.history.items() if k != "config"},
    }
    learner = run.learner
    save = dict(
        actor=learner.actor, normalizer=learner.normalizer, config=run.config, critic=learner.critic
    )
    save_her_checkpoint(path, extra=extra, **save)
    if run.eval_env is not None and run.last_success >= run.best:
        run.best = run.last_success
        save_her_checkpoint(best_checkpoint_path(path), extra=extra, **save)


def _close(run: _Run) -> None:
    if run.bar is not None:
        run.bar.close()
    run.env.close()
    if run.eval_env is not None:
        run.eval_env.close()
