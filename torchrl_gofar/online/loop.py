"""The online DDPG+HER training loop, one named step per stage of a cycle.

:func:`train_ddpg_her` runs the loop (collect full episodes with exploration,
write them, update the normaliser, ``updates_per_cycle`` gradient steps, one
soft target update per cycle, periodic deterministic evaluation with
:func:`~torchrl_gofar.evaluation.evaluate`, checkpoints). Its stages are:

* :func:`_setup`: seeds, networks and loss (:func:`make_learner`), exploration,
  :class:`EpisodeReplayBuffer`, config and history, the collector
  (:func:`~torchrl_gofar.online.collector.make_collector`), progress bar, and
  with ``resume=True`` the saved training state (:func:`_restore`);
* :func:`_collect_round`: one exploration episode per env, stored, and the
  normaliser updated with the relabeled new transitions;
* :func:`_update_phase`: ``updates_per_cycle`` gradient steps and one soft
  target update (:meth:`HERLearner.update`);
* :func:`_end_of_cycle`: the time budget, :func:`_evaluate` when due (which
  records the history and calls :func:`_save_checkpoints`), the progress bar;
* :func:`_save_state`: the resumable training state, every ``state_every``
  env steps and at the end;
* :func:`_close`: the progress bar and envs, whatever happened.

The order of these steps is the order of the random draws (global RNG for the
network init, then the envs', the exploration's and the buffer's generators),
so a seed gives the same run, and a run resumed from its saved state continues
with the draws it would have made (with the gymnasium collector; the TorchRL
one reseeds its envs).
"""

from __future__ import annotations

import math
import os
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torch import Tensor
from torchrl.envs import EnvBase

from torchrl_gofar.envs.registry import GoalTask, get_task, make_env
from torchrl_gofar.evaluation import evaluate
from torchrl_gofar.online.checkpoint import (
    best_checkpoint_path,
    load_her_checkpoint,
    load_her_state,
    save_her_checkpoint,
    save_her_state,
    state_checkpoint_path,
    training_config,
)
from torchrl_gofar.online.collector import GymGoalCollector, TorchRLCollector, make_collector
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
    target_update_every: int | None = None,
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
    compile: bool = False,
    precision: str = "fp32",
    collector: str = "auto",
    resume: bool = False,
    state_every: int | None = None,
    init_from: str | os.PathLike | None = None,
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
        target_update_every: one soft target update every this many updates;
            ``None`` (HER's): once per cycle, after its last update. To keep
            HER's cadence with more envs, scale ``updates_per_cycle`` with
            ``num_envs`` (``20 * num_envs``) and set this to 40.
        compile: compile each update whole (losses, gradients, Adam, target
            lerp) through :class:`~torchrl_gofar.training.UpdateStep`
            (``fullgraph=True``; the first updates take a minute to compile).
        precision: ``"fp32"`` or ``"bf16"`` (the losses under autocast;
            weights and Adam stay float32).
        collector: ``"gym"`` steps the gymnasium envs directly, one batched
            policy call per step (:class:`~torchrl_gofar.online.collector.GymGoalCollector`);
            ``"torchrl"`` uses ``env.rollout``; ``"auto"``: ``"gym"`` where
            the task's env allows it.
        resume: continue from the training state beside ``checkpoint_path``
            (:func:`~torchrl_gofar.online.checkpoint.state_checkpoint_path`)
            if it exists; ``total_steps`` / ``epochs`` count the whole run,
            ``max_minutes`` this call.
        state_every: write that training state every this many env steps
            (rounded to cycles) and at the end; ``None``: never. It holds the
            replay buffer (about 290 bytes per FetchPush transition).
        init_from: start from the actor, critic and normaliser of this
            checkpoint (:func:`~torchrl_gofar.online.checkpoint.save_her_checkpoint`,
            e.g. a committed expert) instead of a fresh initialisation: the
            targets start as copies of the loaded networks, the buffer empty,
            Adam fresh and the counters at 0 (the run's config records the
            checkpoint and its env steps). It must be a run of the same task and
            networks (``hidden``, ``max_action``, normaliser clipping).
            A run with a saved training state (``resume=True``) continues
            from that state instead.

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
        target_update_every=target_update_every,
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
        compile=compile,
        precision=precision,
        collector=collector,
        resume=resume,
        state_every=state_every,
        init_from=init_from,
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
            out_of_time = _end_of_cycle(run)
            _save_state(run, final=out_of_time or run.cycle == schedule.num_cycles)
            if out_of_time:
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
    collector: GymGoalCollector | TorchRLCollector
    eval_env: EnvBase | None
    bar: Any
    #: when this call started (``max_minutes`` counts from here)
    start: float
    #: generators of the buffer (sampling, relabeling) and of the exploration
    generators: dict[str, torch.Generator]
    #: wall-clock seconds of the earlier calls of a resumed run
    wall_offset: float = 0.0
    best: float = -1.0
    env_steps: int = 0
    updates: int = 0
    cycle: int = 0
    last_success: float = math.nan
    #: per cycle since the last evaluation (device tensors, read at the evaluation)
    window: dict[str, list[Tensor]] = field(default_factory=lambda: {k: [] for k in _WINDOW_KEYS})

    def wall_s(self) -> float:
        """Seconds of training so far, over every call of a resumed run."""
        return self.wall_offset + time.perf_counter() - self.start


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
        target_update_every=s.target_update_every or s.updates_per_cycle,
        compile=s.compile,
        precision=s.precision,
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
    config["init_from"] = _warm_start(learner, s.init_from, config) if s.init_from else None
    history = _new_history(config)

    collector = _open_collector(task, s, learner, exploration, explore_policy, device)
    eval_env = _open_eval_env(task, s, device)
    run = _Run(
        task=task,
        settings=s,
        schedule=schedule,
        learner=learner,
        explore_policy=explore_policy,
        policy=policy,
        buffer=buffer,
        config=config,
        history=history,
        collector=collector,
        eval_env=eval_env,
        bar=None,
        start=time.perf_counter(),
        generators={"buffer": gen, "explore": explore_gen},
    )
    if s.resume and state_checkpoint_path(s.checkpoint_path).exists():
        _restore(run, load_her_state(state_checkpoint_path(s.checkpoint_path), config))
    run.bar = _progress_bar(task, s, schedule, initial=run.env_steps)
    return run


#: config entries a warm start's checkpoint must share with the run (same networks)
_WARM_START_KEYS = (
    "task",
    "obs_dim",
    "goal_dim",
    "action_dim",
    "hidden",
    "max_action",
    "clip_range",
    "clip_obs",
)


def _warm_start(
    learner: HERLearner, path: str | os.PathLike, config: dict[str, Any]
) -> dict[str, Any]:
    """Load a checkpoint's actor, critic and normaliser into a fresh learner.

    The targets become copies of the loaded networks; Adam and the buffer stay
    fresh. Returns what the run's config records: the checkpoint's path, env
    steps and updates.
    """
    state = load_her_checkpoint(path, map_location=next(learner.actor.parameters()).device)
    saved = state["config"]
    diff = [
        f"{k}: checkpoint {saved.get(k)!r}, run {config[k]!r}"
        for k in _WARM_START_KEYS
        if saved.get(k) != config[k]
    ]
    if diff:
        raise ValueError(f"init_from={path} is a checkpoint of other networks ({'; '.join(diff)}).")
    if state["critic"] is None:
        raise ValueError(f"init_from={path} holds no critic; a warm start needs both networks.")
    # in place: the loss's functional parameters are these modules' parameters
    learner.actor.module.load_state_dict(state["actor"])
    learner.critic.module.load_state_dict(state["critic"])
    learner.normalizer.load_state_dict(state["normalizer"])
    with warnings.catch_warnings():  # SoftUpdate copied the fresh networks at construction
        warnings.filterwarnings("ignore", "Updated already initialized")
        learner.target_updater.init_()
    extra = state["extra"]
    return {
        "path": str(path),
        "env_steps": int(extra.get("env_steps", 0)),
        "updates": int(extra.get("updates", 0)),
    }


def _new_history(config: dict[str, Any]) -> dict[str, list]:
    history: dict[str, list] = {k: [] for k in HISTORY_KEYS}
    history["config"] = config  # type: ignore[assignment]
    return history


def _open_collector(
    task: GoalTask,
    settings: DDPGHERSettings,
    learner: HERLearner,
    exploration: HERExploration,
    explore_policy: TensorDictSequential,
    device: torch.device,
) -> GymGoalCollector | TorchRLCollector:
    """The seeded collector of the exploration episodes (``num_envs`` envs)."""

    def act(observation: Tensor, goal: Tensor) -> Tensor:
        """The exploration policy on tensors (``explore_policy`` without the TensorDicts)."""
        norm = learner.normalizer
        with torch.no_grad():
            obs = norm.normalize(observation.to(device), "obs")
            action = learner.actor.module(obs, norm.normalize(goal.to(device), "goal"))
            return exploration.perturb(action)

    return make_collector(
        task,
        settings.collector,
        num_envs=settings.num_envs,
        seed=settings.seed,
        act=act,
        policy=explore_policy,
        device=device,
    )


def _open_eval_env(
    task: GoalTask, settings: DDPGHERSettings, device: torch.device
) -> EnvBase | None:
    """The evaluation env (``min(num_envs, eval_episodes)`` copies), if there are evaluations."""
    if settings.eval_episodes <= 0:
        return None
    return make_env(task, num_envs=min(settings.num_envs, settings.eval_episodes), device=device)


def _progress_bar(
    task: GoalTask, settings: DDPGHERSettings, schedule: Schedule, initial: int = 0
) -> Any:
    if not settings.progress:
        return None
    from tqdm import tqdm

    cycles = schedule.num_cycles
    return tqdm(
        total=cycles * schedule.steps_per_cycle if cycles is not None else None,
        initial=initial,
        unit="step",
        desc=f"DDPG+HER {task.name}",
    )


# --------------------------------------------------------------------------- one cycle


def _episodes_success(rollout: TensorDictBase) -> Tensor:
    return rollout.get(("next", "is_success"))[:, -1].float().mean()


def _collect_round(run: _Run) -> None:
    """One exploration episode per env, stored; the normaliser sees the relabeled new rows."""
    rollout = run.collector.rollout()
    rows = run.buffer.extend(rollout)
    new = run.buffer.relabeled(rows)
    run.learner.normalizer.update(new.get("observation"), new.get("desired_goal"))
    run.window["train_success"].append(_episodes_success(rollout))
    run.env_steps += run.schedule.steps_per_cycle
    run.cycle += 1


def _update_phase(run: _Run) -> None:
    """``updates_per_cycle`` gradient steps and one soft target update; the last losses noted."""
    steps = run.settings.updates_per_cycle
    out = run.learner.update(run.buffer, steps, first=run.updates)
    run.updates += steps
    if steps:  # device tensors: read once per evaluation, not per cycle
        for key in ("loss_actor", "loss_value", "q_mean"):
            run.window[key].append(out[key])


def _end_of_cycle(run: _Run) -> bool:
    """Evaluate if due (or if the run ends here), advance the bar; ``True``: out of time."""
    s, schedule = run.settings, run.schedule
    elapsed = time.perf_counter() - run.start  # this call's
    out_of_time = s.max_minutes is not None and elapsed >= 60 * s.max_minutes
    finished = out_of_time or (schedule.num_cycles is not None and run.cycle >= schedule.num_cycles)
    if (schedule.eval_cycles and run.cycle % schedule.eval_cycles == 0) or finished:
        _evaluate(run)
    if run.bar is not None:
        run.bar.update(schedule.steps_per_cycle)
        run.bar.set_postfix(
            steps_s=f"{run.env_steps / run.wall_s():.0f}",
            upd_s=f"{run.updates / run.wall_s():.0f}",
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
    history["wall_s"].append(round(run.wall_s(), 2))
    for k in ("success_rate", "discounted_return", "final_distance"):
        history[k].append(summary.get(k, math.nan))
    for k, vals in run.window.items():
        history[k].append(float(torch.stack(vals).float().mean()) if vals else math.nan)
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


# --------------------------------------------------------------------------- resume


def _save_state(run: _Run, final: bool) -> None:
    """The resumable training state, every ``state_every`` env steps and at the end."""
    every = run.schedule.state_cycles
    if every is None or not (final or run.cycle % every == 0):
        return
    learner = run.learner
    state = {
        "config": run.config,
        "loss": learner.loss.state_dict(),
        "optimizer": learner.optimizer.state_dict(),
        "normalizer": learner.normalizer.state_dict(),
        "buffer": run.buffer.state_dict(),
        "collector": run.collector.state_dict(),
        "rng": {
            "torch": torch.get_rng_state(),
            **{k: g.get_state() for k, g in run.generators.items()},
        },
        "counters": {
            "env_steps": run.env_steps,
            "updates": run.updates,
            "cycle": run.cycle,
            "best": run.best,
            "last_success": run.last_success,
            "wall_s": run.wall_s(),
        },
        "window": {k: [float(v) for v in vals] for k, vals in run.window.items()},
        "history": {k: v for k, v in run.history.items() if k != "config"},
    }
    save_her_state(state_checkpoint_path(run.settings.checkpoint_path), state)


def _restore(run: _Run, state: dict[str, Any]) -> None:
    """Load a saved training state into a freshly set-up run (same settings)."""
    learner = run.learner
    learner.loss.load_state_dict(state["loss"])
    learner.optimizer.load_state_dict(state["optimizer"])
    learner.normalizer.load_state_dict(state["normalizer"])
    run.buffer.load_state_dict(state["buffer"])
    run.collector.load_state_dict(state["collector"])
    torch.set_rng_state(state["rng"]["torch"])
    for k, g in run.generators.items():
        g.set_state(state["rng"][k])
    c = state["counters"]
    run.env_steps, run.updates, run.cycle = c["env_steps"], c["updates"], c["cycle"]
    run.best, run.last_success, run.wall_offset = c["best"], c["last_success"], c["wall_s"]
    run.window = {k: [torch.tensor(v) for v in vals] for k, vals in state["window"].items()}
    run.history.update({k: list(v) for k, v in state["history"].items()})


def _close(run: _Run) -> None:
    if run.bar is not None:
        run.bar.close()
    run.collector.close()
    if run.eval_env is not None:
        run.eval_env.close()
