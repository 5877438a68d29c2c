"""Several seeds of one method in one process: K ordinary runs, trained in lockstep.

``train_stacked(config, seeds=[0, 1, 2, 3])`` builds one :class:`Trainer`
per seed (each with its own run directory, config, evaluation, logger and
checkpoints, exactly as ``train`` would) and trains them in turn, one update
each per round, every member with its own
:class:`~torchrl_gofar.training.UpdateStep` and its own RNG stream (started
where a separate run's would start, swapped in for its update). Each member
therefore computes exactly what a separate run with its seed computes (same
batches, same numbers: ``tests/test_stacked.py``), reports and ``resume``
see K ordinary runs, and a member can be resumed alone.

What stacking buys is one process and one dataset in memory for K seeds
(e.g. ``recipes/sweep.py --stack K``), not a faster update: on this CPU a
K-member batched matmul in float32 costs about K single ones
(docs/performance.md). A member that diverges leaves the lockstep; the others
go on with the weights they would have had alone.
"""

from __future__ import annotations

import contextlib
import re
import time
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import torch

from torchrl_gofar.training.config import ConfigError, resolve_config
from torchrl_gofar.training.trainer import RunDiverged, Trainer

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
    """Train one run per seed, in lockstep in this process; returns each run's ``final.json``.

    Args:
        config: as for :func:`~torchrl_gofar.training.train`; its ``seeds``
            key (or the ``seeds`` argument) lists the members.
        seeds: overrides ``config["seeds"]``.
        on_evaluation: given to every member's :class:`Trainer` (called once per member
            and evaluation).

    Raises:
        RunDiverged: after the other members finished, if any member diverged
            (its ``finals`` attribute lists every member's ``final.json`` or ``None``).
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
    if len(seeds) == 1:
        return [Trainer(member_cfgs[0], log=log, on_evaluation=on_evaluation).run()]

    members: list[Trainer] = []
    streams: dict[int, torch.Tensor] = {}  # each member's torch RNG state between its turns
    for c in member_cfgs:
        member = Trainer(c, log=log, on_evaluation=on_evaluation)
        # this member's stream starts where a separate run's would: right after its build
        streams[id(member)] = torch.get_rng_state()
        members.append(member)
    finals: dict[int, dict[str, Any]] = {}
    diverged: list[RunDiverged] = []
    active: list[Trainer] = []
    for i, member in enumerate(members):
        try:
            with _own_stream(member, streams):
                final = member.start()
        except RunDiverged as err:  # diverged before: terminal, the others go on
            log(str(err))
            diverged.append(err)
            continue
        if final is not None:
            finals[i] = final
        else:
            active.append(member)
    for m in active:
        m.stacked_with = len(active)
    try:
        diverged += _lockstep(active, members, streams, finals, cfg["updates"], log)
    except BaseException:
        for m in active:
            m.close()
            m._unlock()
        raise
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


@contextlib.contextmanager
def _own_stream(member: Trainer, streams: dict[int, torch.Tensor]) -> Iterator[None]:
    """Run a block on ``member``'s RNG stream: its state swapped into the global generator.

    Inside the block the global stream *is* the member's, so its checkpoints
    save and its resume restores the member's own state, as a separate run's.
    """
    saved = torch.get_rng_state()
    torch.set_rng_state(streams[id(member)])
    try:
        yield
    finally:
        streams[id(member)] = torch.get_rng_state()
        torch.set_rng_state(saved)


def _lockstep(
    active: list[Trainer],
    members: list[Trainer],
    streams: dict[int, torch.Tensor],
    finals: dict[int, dict[str, Any]],
    updates: int,
    log: Callable,
) -> list[RunDiverged]:
    """One update per member per round until all are done; the divergences."""
    lost: list[RunDiverged] = []
    while active:
        for m in list(active):
            try:
                with _own_stream(m, streams):
                    if m.update_count < updates:
                        t0 = time.perf_counter()
                        stats = m.stepper(m.update_count)
                        m.record(stats, time.perf_counter() - t0)
                    if m.update_count >= updates:
                        m.close()
                        finals[members.index(m)] = m.finish()
                        active.remove(m)
            except RunDiverged as err:  # this member stops; the others still train
                m.close()
                m._unlock()
                active.remove(m)
                lost.append(err)
                log(f"{err} {len(active)} stacked member(s) go on.")
    return lost
