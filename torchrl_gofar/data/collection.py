"""Collect offline datasets with any policy, on all CPU cores, reproducibly.

Episodes are grouped in fixed shards of ``shard_episodes`` episodes; shard
``k`` seeds its environment and its policy with ``seed * 100003 + k``
(:mod:`~torchrl_gofar.data.shards` rolls one out). Workers (processes, or Ray
tasks) take shards in any order, each written atomically to a work directory,
so that:

* the same command produces the same dataset (and checksum) whatever the
  number of workers;
* an interrupted run resumes from the shards already on disk;
* nothing half-written is ever loaded: the final dataset is saved atomically
  by :meth:`EpisodicDataset.save` once every shard is there.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import torch

from torchrl_gofar.data.dataset import DatasetCorruptedError, DatasetError, EpisodicDataset
from torchrl_gofar.data.ray_collect import collect_shards_on_ray
from torchrl_gofar.data.shards import PolicySpec, _collect_shard, expert_noise, make_policy
from torchrl_gofar.envs import get_task

__all__ = ["collect"]


def _check_manifest(work: Path, manifest: dict) -> None:
    """Refuse to resume from shards of a different collection (silently wrong data)."""
    import json

    path = work / "manifest.json"
    if path.exists():
        try:
            found = json.loads(path.read_text())
        except ValueError:
            raise DatasetCorruptedError(
                f"{path} is not valid JSON (an interrupted or damaged collection); remove "
                f"{work} to start the collection again."
            ) from None
        if found != manifest:
            raise DatasetError(
                f"{work} holds shards of another collection ({found}); this one is "
                f"{manifest}. Remove the directory or pass another work_dir."
            )
    else:
        path.write_text(json.dumps(manifest, sort_keys=True))


def _die_with_parent(parent_pid: int) -> None:
    """Collection-worker initializer: exit when the collecting process dies, however it dies.

    A worker holds a simulator and ~1 GB; without this a ``kill -9`` of the
    parent leaves it running with PPID 1. Linux: ``prctl(PR_SET_PDEATHSIG,
    SIGKILL)``; everywhere: a daemon thread that exits once the parent is gone.
    """
    import signal
    import threading

    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass  # the watchdog below still applies

    def watchdog() -> None:
        while os.getppid() == parent_pid:
            time.sleep(1.0)
        os._exit(1)

    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)
    threading.Thread(target=watchdog, daemon=True, name="parent-watchdog").start()


def collect(
    task: str,
    policy: PolicySpec = "random",
    *,
    num_episodes: int | None = None,
    num_transitions: int | None = None,
    seed: int = 0,
    num_workers: int | None = None,
    shard_episodes: int = 50,
    work_dir: str | os.PathLike | None = None,
    path: str | os.PathLike | None = None,
    overwrite: bool = False,
    progress: bool = True,
    description: str | None = None,
    backend: str = "local",
) -> EpisodicDataset:
    """Collect a dataset of ``task`` episodes with ``policy``.

    Args:
        task: a registered task name.
        policy: ``"random"`` (uniform actions), ``"expert"`` (the task's
            scripted expert), ``"expert:noise=SIGMA"`` (with Gaussian action noise of
            std SIGMA, seeded per shard) or a picklable TorchRL policy (or a factory with a
            ``factory = True`` attribute, e.g. one loading a checkpoint in the
            worker).
        num_episodes / num_transitions: size (give one; transitions are rounded
            up to whole episodes of the task's length).
        seed: base seed (shard ``k`` uses ``seed * 100003 + k``).
        num_workers: processes (default: all CPU cores); ``0`` runs in-process.
        shard_episodes: episodes per shard (the unit of resumption).
        work_dir: where shards are kept (default ``<path>.shards`` or a
            temporary directory); shards found there are reused (resume).
        path: if given, the dataset is saved there (atomically) and the shards
            are removed.
        overwrite: replace an existing dataset at ``path``.
        progress: show a progress bar with transitions/s.
        description: policy description recorded in the metadata.
        backend: ``"local"`` (a process pool of ``num_workers``) or ``"ray"``
            (one Ray task per shard on the connected cluster, or a new local
            Ray; retried if its worker dies; ``num_workers`` is ignored). Both
            give the same dataset (:mod:`torchrl_gofar.data.ray_collect`).
    """
    goal_task = get_task(task)
    if isinstance(policy, str) and policy != "random" and expert_noise(policy) is None:
        make_policy(policy, task, seed)  # raises: say so before any worker starts
    num_episodes = _check_request(
        goal_task.max_steps, num_episodes, num_transitions, shard_episodes, path, overwrite, backend
    )
    work = _prepare_work_dir(task, policy, seed, num_episodes, shard_episodes, work_dir, path)
    workers = (os.cpu_count() or 1) if num_workers is None else num_workers
    shards, files, todo = _plan_shards(num_episodes, shard_episodes, work)
    steps = goal_task.max_steps
    bar = None
    if progress:
        from tqdm import tqdm

        # one rate: transitions per second of this run, averaged (smoothing=0), shards
        # collected before a resume counted in the total but not in the rate (initial=)
        bar = tqdm(
            total=num_episodes * steps,
            initial=(len(shards) - len(todo)) * shard_episodes * steps,
            unit="tr",
            desc=f"collect {task}",
            smoothing=0,
        )
    start = time.perf_counter()

    def _advance(n: int) -> None:
        if bar is not None:
            bar.update(n)

    _collect_shards(task, policy, seed, todo, files, workers, backend, _advance)
    if bar is not None:
        bar.close()

    episodes = _load_shards(shards, files)
    metadata = {
        "policy": description or (policy if isinstance(policy, str) else repr(policy)),
        "seeds": {"base": seed, "shard_seed": "seed * 100003 + shard"},
        "shard_episodes": shard_episodes,
        "collection_seconds": round(time.perf_counter() - start, 1),
        "task_source": goal_task.source,
    }
    dataset = EpisodicDataset.from_episode_list(episodes, task=task, metadata=metadata)
    if path is not None:
        dataset.save(path, overwrite=overwrite)
        _remove_work_dir(work, files)
    return dataset


def _check_request(
    max_steps: int,
    num_episodes: int | None,
    num_transitions: int | None,
    shard_episodes: int,
    path: str | os.PathLike | None,
    overwrite: bool,
    backend: str,
) -> int:
    """Check :func:`collect`'s arguments; returns the number of episodes to collect."""
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}.")
    if (num_episodes is None) == (num_transitions is None):
        raise ValueError("Give exactly one of num_episodes and num_transitions.")
    if num_episodes is None:
        if num_transitions <= 0:
            raise ValueError(f"num_transitions must be positive, got {num_transitions}.")
        num_episodes = -(-num_transitions // max_steps)
    if num_episodes <= 0 or shard_episodes <= 0:
        raise ValueError("num_episodes and shard_episodes must be positive.")
    if path is not None and Path(path).exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it.")
    return num_episodes


def _prepare_work_dir(
    task: str,
    policy: PolicySpec,
    seed: int,
    num_episodes: int,
    shard_episodes: int,
    work_dir: str | os.PathLike | None,
    path: str | os.PathLike | None,
) -> Path:
    """The shard directory (``<path>.shards`` or a new temporary one by default), manifest checked."""
    if work_dir is None:
        if path is not None:
            work_dir = f"{Path(path)}.shards"
        else:
            import tempfile

            work_dir = tempfile.mkdtemp(prefix=f"collect_{task}_")
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    _check_manifest(
        work,
        {
            "task": task,
            "policy": policy if isinstance(policy, str) else repr(policy),
            "seed": seed,
            "num_episodes": num_episodes,
            "shard_episodes": shard_episodes,
        },
    )
    return work


def _plan_shards(
    num_episodes: int, shard_episodes: int, work: Path
) -> tuple[list[tuple[int, int]], dict[int, Path], list[tuple[int, int]]]:
    """``(shards, files, todo)``: every ``(shard, episodes)``, its file, those not on disk yet."""
    shards = [
        (k, min(shard_episodes, num_episodes - k * shard_episodes))
        for k in range(-(-num_episodes // shard_episodes))
    ]
    files = {k: work / f"shard_{k:06d}.pt" for k, _ in shards}
    todo = [(k, n) for k, n in shards if not files[k].exists()]
    return shards, files, todo


def _collect_shards(
    task: str,
    policy: PolicySpec,
    seed: int,
    todo: list[tuple[int, int]],
    files: dict[int, Path],
    workers: int,
    backend: str,
    advance: Callable[[int], None],
) -> None:
    """Collect the ``todo`` shards (on Ray, in-process or in a process pool), ``advance``-ing by transitions."""
    if backend == "ray" and todo:
        collect_shards_on_ray(task, policy, seed, todo, files, advance)
    elif workers == 0 or len(todo) <= 1:
        for k, n in todo:
            advance(_collect_shard(task, policy, seed, k, n, str(files[k]))[1])
    else:
        ctx = mp.get_context("spawn")  # fresh interpreters: no forked simulator/thread state
        with ProcessPoolExecutor(
            max_workers=min(workers, len(todo)),
            mp_context=ctx,
            initializer=_die_with_parent,
            initargs=(os.getpid(),),
        ) as pool:
            futures = [
                pool.submit(_collect_shard, task, policy, seed, k, n, str(files[k]))
                for k, n in todo
            ]
            for fut in as_completed(futures):
                advance(fut.result()[1])


def _load_shards(shards: list[tuple[int, int]], files: dict[int, Path]) -> list[dict[str, Any]]:
    """The episodes of every shard, in shard order; an unreadable shard says how to recover."""
    episodes: list[dict[str, Any]] = []
    for k, _ in shards:
        try:
            episodes.extend(torch.load(files[k], weights_only=True))
        except Exception as err:  # truncated / damaged: torch raises several kinds
            raise DatasetCorruptedError(
                f"the collection shard {files[k]} is unreadable ({type(err).__name__}: "
                f"{str(err).splitlines()[0] if str(err) else ''}); delete it and run the same "
                "command again: only the missing shards are collected."
            ) from None
    return episodes


def _remove_work_dir(work: Path, files: dict[int, Path]) -> None:
    """Remove the shards and the manifest, and the directory if nothing else is in it."""
    for f in files.values():
        f.unlink(missing_ok=True)
    (work / "manifest.json").unlink(missing_ok=True)
    if not any(work.iterdir()):
        work.rmdir()
