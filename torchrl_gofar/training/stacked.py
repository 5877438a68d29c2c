"""Several seeds of one method in one process: K ordinary runs, one stacked update.

``train_stacked(config, seeds=[0, 1, 2, 3])`` builds one :class:`Trainer`
per seed (each with its own run directory, config, evaluation, logger and
checkpoints, exactly as ``train`` would), then trains all of them with one
stacked fast update (:func:`~torchrl_gofar.training.fast.make_stacked_step`):
every network's weights get a leading member dim, each layer is one batched
matmul for all members, and each member keeps its own batches (its own RNG
stream, started where a separate run's would start), loss and Adam state.
Reports and ``resume`` therefore see K ordinary runs; a stacked member can
even be resumed alone. The equivalence with separate runs is a test
(``tests/test_stacked.py``).

Where it pays (``benchmarks/training_throughput.py``, docs/performance.md):
the batched matmuls of K members are larger than one run's, which helps
most in bfloat16 and on GPUs; on a CPU in float32 the update is compute-bound
and K members cost about K single updates.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Mapping
from typing import Any

import torch

from torchrl_gofar.training.config import ConfigError, resolve_config
from torchrl_gofar.training.fast import make_stacked_step
from torchrl_gofar.training.trainer import RunDiverged, RunError, Trainer

__all__ = ["member_run_dirs", "train_stacked"]


def member_run_dirs(run_dir: str, seed: int, seeds: list[int]) -> list[str]:
    """Each member's run directory: ``run_dir`` with ``{seed}`` (or its ``seed<seed>`` suffix) filled in.

    >>> member_run_dirs("runs/FetchPush/gofar/seed0", 0, [0, 1])
    ['runs/FetchPush/gofar/seed0', 'runs/FetchPush/gofar/seed1']
    >>> member_run_dirs("runs/x/{seed}", 0, [3, 4])
    ['runs/x/3', 'runs/x/4']
    """
    if "{seed}" in run_dir:
        return [run_dir.replace("{seed}", str(s)) for s in seeds]
    suffix = re.search(rf"seed{seed}$", run_dir)
    if suffix is None:
        raise ConfigError(
            f"with seeds={seeds}, run_dir must contain '{{seed}}' or end with 'seed{seed}' "
            f"(got {run_dir!r}), so that every member gets its own directory."
        )
    return [run_dir[: suffix.start()] + f"seed{s}" for s in seeds]


def train_stacked(
    config: Mapping[str, Any] | None = None,
    seeds: list[int] | None = None,
    *,
    log: Callable = print,
    on_evaluation: Callable[[Trainer, dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Train one run per seed, stacked in this process; returns each run's ``final.json``.

    Args:
        config: as for :func:`~torchrl_gofar.training.train`; its ``seeds``
            key (or the ``seeds`` argument) lists the members.
        seeds: overrides ``config["seeds"]``.
        on_evaluation: given to every member's :class:`Trainer` (called once per member
            and evaluation).

    Methods without a fast path (or ``fast_path=false``) train their members
    one after the other instead, with a log line that says so.
    """
    config = dict(config or {})
    if seeds is not None:
        config["seeds"] = list(seeds)
    cfg = resolve_config(config)
    seeds = cfg["seeds"] or [cfg["seed"]]
    dirs = member_run_dirs(cfg["run_dir"], cfg["seed"], seeds)
    member_cfgs = [
        {**config, "seeds": None, "seed": s, "run_dir": d} for s, d in zip(seeds, dirs, strict=True)
    ]
    if len(seeds) == 1 or cfg["fast_path"] is False:
        if len(seeds) > 1:
            log("fast_path=false: training the seeds one after the other")
        return [Trainer(c, log=log, on_evaluation=on_evaluation).run() for c in member_cfgs]

    members: list[Trainer] = []
    for c in member_cfgs:
        member = Trainer(c, log=log, build_stepper=False, on_evaluation=on_evaluation)
        # this member's stream starts where a separate run's would: right after its build
        member.generator = torch.Generator(device=member.device)
        member.generator.set_state(torch.get_rng_state())
        members.append(member)
    finals: dict[int, dict[str, Any]] = {}
    diverged: list[RunDiverged] = []
    active: list[Trainer] = []
    for i, member in enumerate(members):
        try:
            final = member.start()
        except RunDiverged as err:  # diverged before: terminal, the others go on
            log(str(err))
            diverged.append(err)
            continue
        if final is not None:
            finals[i] = final
        else:
            active.append(member)
    while active:
        # a member that diverges leaves the stack; the others go on in a stack rebuilt from
        # their synced weights, Adam states and RNG streams (tests/test_divergence.py)
        active, lost = _train_stack(active, members, finals, cfg, log)
        diverged += lost
    if diverged:
        done = [members[i].run_dir for i in sorted(finals)]
        err = RunDiverged(
            f"{len(diverged)} of {len(members)} stacked runs diverged "
            f"({', '.join(str(e.record.get('seed')) for e in diverged)}; their diverged.json "
            f"says where); finished: {', '.join(map(str, done)) or 'none'}.",
            diverged[0].record,
        )
        err.finals = [finals.get(i) for i in range(len(members))]
        raise err
    return [finals[i] for i in range(len(members))]


def _train_stack(
    active: list[Trainer],
    members: list[Trainer],
    finals: dict[int, dict[str, Any]],
    cfg: Mapping[str, Any],
    log: Callable,
) -> tuple[list[Trainer], list[RunDiverged]]:
    """Train ``active`` to the end (into ``finals``), or until members diverge: then return
    the members still training and the divergences."""
    first = active[0]
    step, why = make_stacked_step(
        [m.algorithm for m in active],
        first.dataset,
        [m.relabel for m in active],
        cfg["batch_size"],
        [m.generator for m in active],
        device=first.device,
        precision=cfg["precision"],
        compile=cfg["compile"],
    )
    lost: list[RunDiverged] = []
    if step is None:
        if cfg["fast_path"] is True:
            for m in active:
                m.close()
            raise ConfigError(f"fast_path=true, but there is no fast path here: {why}.")
        log(f"no stacked update ({why}); training the seeds one after the other")
        for m in active:
            # back on the global RNG, from where this member's own stream stands
            torch.set_rng_state(m.generator.get_state())
            m.generator = None
            try:
                finals[members.index(m)] = m.run_started()
            except RunDiverged as err:
                log(str(err))
                lost.append(err)
        return [], lost
    counts = {m.update_count for m in active}
    if len(counts) > 1:  # one after the other (above) may differ; a stacked step may not
        for m in active:
            m.close()
        raise RunError(
            "stacked members must continue from the same update; their checkpoints are at "
            f"{sorted(counts)} ({[str(m.run_dir) for m in active]}). Resume them one by one."
        )
    for m in active:
        m.stacked_with = len(active)
    try:
        try:
            gone = _loop(active, step, cfg["updates"])
        except BaseException:
            for m in active:
                m.close()
            raise
        if gone:
            for m, _ in gone:
                m.close()
                m._unlock()
            rest = [m for m in active if m not in dict(gone)]
            step.sync_to_members()  # the survivors' weights, Adam states and targets
            for _, err in gone:
                log(f"{err} {len(rest)} stacked member(s) go on.")
            return rest, [err for _, err in gone]
        for m in active:
            m.close()
        step.sync_to_members()
        for m in active:
            try:
                finals[members.index(m)] = m.finish()
            except RunDiverged as err:  # caught by the final evaluation's weight check
                log(str(err))
                m._unlock()
                lost.append(err)
    except BaseException:
        for m in active:
            m._unlock()
        raise
    return [], lost


def _loop(members: list[Trainer], step, updates: int) -> list[tuple[Trainer, RunDiverged]]:
    # the members that diverged at one update (the loop stops there), or [] at ``updates``
    algorithm = members[0].algorithm
    while members[0].update_count < updates:
        t0 = time.perf_counter()
        k = members[0].update_count
        for _ in range(algorithm.discriminator_due(k)):
            step.discriminator_step(step.sample())
        stats = step.update(step.sample(), k)
        seconds = time.perf_counter() - t0
        if any(m.reads_weights_after(k + 1) for m in members):
            step.sync_to_members()  # evaluation and checkpoints read the members' modules
        gone = []
        for member, member_stats in zip(members, stats, strict=True):
            try:
                member.record(member_stats, seconds)
            except RunDiverged as err:  # the others still record this update
                gone.append((member, err))
        if gone:
            return gone
    return []
