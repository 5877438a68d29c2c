"""Collection shards as Ray tasks: :func:`~torchrl_gofar.data.collect` with ``backend="ray"``.

Each shard is one task (one CPU) that rolls out its episodes with the same
per-shard seeds as the local process pool (the same
:func:`~torchrl_gofar.data.shards._collect_shard`) and *returns* them; the driver
writes the shard file (atomically, in the same work directory), so workers
need no filesystem shared with the driver and the dataset, resumption and
checksum are exactly the local backend's. A task whose worker dies (killed,
out of memory, node lost) is retried up to ``max_retries`` times by Ray; a
Python exception inside a task is not retried (it would fail again). Ray
itself is imported only when a collection runs here (:func:`~torchrl_gofar._ray.init_ray`).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

from torchrl_gofar._atomic import atomic_path
from torchrl_gofar._ray import claim_kill, init_ray, kill_once_marker
from torchrl_gofar.data.shards import _collect_shard

__all__ = ["collect_shards_on_ray"]


def _shard_records(
    task: str, policy: Any, seed: int, shard: int, episodes: int, kill_marker: str | None
) -> list[dict[str, torch.Tensor]]:
    """Ray task: the shard's episodes, rolled out exactly as the local workers do."""
    if claim_kill(kill_marker):
        os._exit(1)  # test hook: this worker dies once, before doing anything
    with tempfile.TemporaryDirectory(prefix="shard_") as tmp:
        out = os.path.join(tmp, "shard.pt")
        _collect_shard(task, policy, seed, shard, episodes, out)
        return torch.load(out, weights_only=True)


def _save_shard(records: list[dict[str, torch.Tensor]], path: Path) -> None:
    with atomic_path(path) as tmp:  # a shard file is complete or absent, as with local workers
        torch.save(records, tmp)


def collect_shards_on_ray(
    task: str,
    policy: Any,
    seed: int,
    todo: Sequence[tuple[int, int]],
    files: dict[int, Path],
    advance: Callable[[int], None],
    *,
    max_retries: int = 3,
    address: str | None = None,
) -> None:
    """Collect the ``todo`` shards (``(index, episodes)``) as Ray tasks into ``files``.

    Connects to ``address`` (or ``$RAY_ADDRESS``, or a new local Ray) unless
    this process already is; ``advance(transitions)`` is called per finished shard.
    """
    ray = init_ray(address)
    remote = ray.remote(num_cpus=1, max_retries=max_retries)(_shard_records)
    policy_ref = ray.put(policy)  # sent once, not once per shard
    marker = kill_once_marker()
    pending = {remote.remote(task, policy_ref, seed, k, n, marker): k for k, n in todo}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            k = pending.pop(ref)
            records = ray.get(ref)
            _save_shard(records, files[k])
            advance(sum(int(r["actions"].shape[0]) for r in records))
