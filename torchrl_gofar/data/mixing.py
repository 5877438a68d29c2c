"""Combining episodic datasets: concatenation and mixtures of whole episodes.

:func:`_concat` and :func:`_mix` are the bodies of :meth:`EpisodicDataset.concat`
and :meth:`EpisodicDataset.mix` (:func:`mix_datasets` is an alias of the latter).
A mixture draws whole episodes without replacement from each source, in
proportion to its fraction, shuffles their order and records its composition
under the ``"mixture"`` metadata key.

:mod:`torchrl_gofar.data.dataset` imports this module, so the class is imported
here only inside the functions that build a dataset (no import cycle at load).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import Tensor

from torchrl_gofar.data.dataset_layout import _leaves
from torchrl_gofar.data.errors import DatasetError, DatasetTaskMismatchError

if TYPE_CHECKING:
    from torchrl_gofar.data.dataset import EpisodicDataset

__all__ = ["mix_datasets"]


def mix_datasets(
    datasets_with_fractions: Sequence[tuple[EpisodicDataset, float]],
    *,
    num_transitions: int | None = None,
    num_episodes: int | None = None,
    seed: int,
    metadata: Mapping[str, Any] | None = None,
) -> EpisodicDataset:
    """Alias of :meth:`EpisodicDataset.mix`."""
    from torchrl_gofar.data.dataset import EpisodicDataset

    return EpisodicDataset.mix(
        datasets_with_fractions,
        num_transitions=num_transitions,
        num_episodes=num_episodes,
        seed=seed,
        metadata=metadata,
    )


# --------------------------------------------------------------------------- shared


def _check_compatible(datasets: Sequence[EpisodicDataset]) -> None:
    if not datasets:
        raise DatasetError("no datasets given.")
    first = datasets[0]
    keys = {k: (v.dtype, tuple(v.shape[1:])) for k, v in _leaves(first.data).items()}
    for i, d in enumerate(datasets[1:], 1):
        if d.task_name != first.task_name:
            raise DatasetTaskMismatchError(
                f"dataset {i} was collected for {d.task_name}, dataset 0 for {first.task_name}."
            )
        other = {k: (v.dtype, tuple(v.shape[1:])) for k, v in _leaves(d.data).items()}
        if other != keys:
            diff = sorted(set(other.items()) ^ set(keys.items()))
            raise DatasetError(f"dataset {i} has other entries than dataset 0: {diff}.")


def _source_summary(d: EpisodicDataset) -> dict:
    return {
        "task": d.task_name,
        "num_episodes": d.num_episodes,
        "num_transitions": d.num_transitions,
        "policy": d.metadata.get("policy", "unknown"),
        "seeds": d.metadata.get("seeds"),
        "checksum": d.checksum,
        "path": str(d.path) if d.path is not None else None,
    }


def _like(
    template: EpisodicDataset, data: TensorDictBase, metadata, allow_nonfinite: bool = False
) -> EpisodicDataset:
    from torchrl_gofar.data.dataset import EpisodicDataset

    obj = EpisodicDataset.__new__(EpisodicDataset)
    obj._setup(data, template.task, template.task_name, metadata, allow_nonfinite=allow_nonfinite)
    return obj


def _episode_rows(start: Tensor, length: Tensor) -> Tensor:
    """Row indices of the episodes ``(start, length)``, concatenated in the given order."""
    total = int(length.sum())
    offsets = torch.cumsum(length, 0) - length
    return torch.arange(total, dtype=torch.int64) + torch.repeat_interleave(
        start - offsets, length, output_size=total
    )


def _apportion(fractions: Sequence[float], total: int) -> list[int]:
    """Integer counts proportional to ``fractions`` summing exactly to ``total``."""
    ideal = [f * total for f in fractions]
    counts = [int(np.floor(x + 1e-9)) for x in ideal]
    left = total - sum(counts)
    order = sorted(range(len(ideal)), key=lambda i: (-(ideal[i] - counts[i]), i))
    for i in order[:left]:
        counts[i] += 1
    return counts


# --------------------------------------------------------------------------- concat


def _concat(
    datasets: Sequence[EpisodicDataset],
    metadata: Mapping[str, Any] | None,
    allow_nonfinite: bool,
) -> EpisodicDataset:
    """Concatenate datasets of the same task (see :meth:`EpisodicDataset.concat`)."""
    datasets = list(datasets)
    _check_compatible(datasets)
    data = torch.cat([d.data.to(datasets[0].device) for d in datasets], 0)
    offsets = np.cumsum([0] + [d.num_episodes for d in datasets[:-1]])
    shift = torch.repeat_interleave(
        torch.as_tensor(offsets, dtype=torch.int64, device=data.device),
        torch.tensor([len(d) for d in datasets], device=data.device),
    )
    data.set("episode", data.get("episode") + shift)
    if metadata is None:
        metadata = {
            "policy": "concatenation of: "
            + "; ".join(str(d.metadata.get("policy", "unknown")) for d in datasets),
            "seeds": [d.metadata.get("seeds") for d in datasets],
            "concat": [_source_summary(d) for d in datasets],
        }
    return _like(datasets[0], data, metadata, allow_nonfinite)


# --------------------------------------------------------------------------- mix


def _mix(
    datasets_with_fractions: Sequence[tuple[EpisodicDataset, float]],
    *,
    num_transitions: int | None,
    num_episodes: int | None,
    seed: int,
    metadata: Mapping[str, Any] | None,
    allow_nonfinite: bool,
) -> EpisodicDataset:
    """A mixture of whole episodes from each source (see :meth:`EpisodicDataset.mix`)."""
    datasets, fractions, total = _check_mix_request(
        datasets_with_fractions, num_transitions, num_episodes
    )
    shares = _apportion(fractions, int(total))
    gen = torch.Generator().manual_seed(int(seed))
    chosen = _choose_episodes(datasets, shares, by_episodes=num_episodes is not None, gen=gen)
    src_id = torch.cat([torch.full((len(c),), i, dtype=torch.int64) for i, c in enumerate(chosen)])
    local = torch.cat(chosen)
    # shuffled so that the order of the episodes does not reveal their source
    order = torch.randperm(local.numel(), generator=gen)
    src_id, local = src_id[order], local[order]
    out, lengths, composition = _gather_episodes(datasets, fractions, src_id, local)
    meta = dict(metadata or {})
    meta.setdefault(
        "policy",
        "mixture: "
        + ", ".join(
            f"{100 * f:g}% {d.metadata.get('policy', 'unknown')}"
            for d, f in zip(datasets, fractions, strict=True)
        ),
    )
    meta.setdefault(
        "seeds", {"mixture": int(seed), "sources": [d.metadata.get("seeds") for d in datasets]}
    )
    meta["mixture"] = {
        "seed": int(seed),
        "requested": {"num_transitions": num_transitions, "num_episodes": num_episodes},
        "num_transitions": len(out),
        "num_episodes": int(lengths.numel()),
        "components": composition,
    }
    return _like(datasets[0], out, meta, allow_nonfinite)


def _check_mix_request(
    datasets_with_fractions: Sequence[tuple[EpisodicDataset, float]],
    num_transitions: int | None,
    num_episodes: int | None,
) -> tuple[list[EpisodicDataset], list[float], int | float]:
    """The sources, their fractions and the requested size, after checking all three."""
    pairs = list(datasets_with_fractions)
    if not pairs:
        raise DatasetError("mix needs at least one (dataset, fraction) pair.")
    if (num_transitions is None) == (num_episodes is None):
        raise DatasetError("give exactly one of num_transitions or num_episodes.")
    datasets = [d for d, _ in pairs]
    fractions = [float(f) for _, f in pairs]
    if any(f < 0 for f in fractions) or abs(sum(fractions) - 1.0) > 1e-6:
        raise DatasetError(f"fractions must be >= 0 and sum to 1, got {fractions}.")
    _check_compatible(datasets)
    total = num_transitions if num_transitions is not None else num_episodes
    if int(total) != total or total <= 0:
        raise DatasetError(f"the requested size must be a positive integer, got {total}.")
    return datasets, fractions, total


def _choose_episodes(
    datasets: Sequence[EpisodicDataset],
    shares: Sequence[int],
    *,
    by_episodes: bool,
    gen: torch.Generator,
) -> list[Tensor]:
    """Per source, the local ids of its randomly chosen episodes covering its share.

    A share counts episodes when ``by_episodes``, transitions otherwise.
    """
    chosen = []
    for i, (d, share) in enumerate(zip(datasets, shares, strict=True)):
        perm = torch.randperm(d.num_episodes, generator=gen)
        if by_episodes:
            k = share
        else:
            cum = torch.cumsum(d.episode_length.cpu()[perm], 0)
            # fewest episodes whose lengths add up to at least the share
            k = int(torch.searchsorted(cum, torch.tensor(share))) + 1 if share > 0 else 0
        if k > d.num_episodes:
            need = f"{share} episodes" if by_episodes else f"{share} transitions"
            raise DatasetError(
                f"source {i} has {d.num_episodes} episodes ({len(d)} transitions), too few "
                f"for its share of {need}."
            )
        chosen.append(perm[:k])
    return chosen


def _gather_episodes(
    datasets: Sequence[EpisodicDataset],
    fractions: Sequence[float],
    src_id: Tensor,
    local: Tensor,
) -> tuple[TensorDictBase, Tensor, list[dict]]:
    """Copy episode ``local[j]`` of source ``src_id[j]`` to the ``j``-th place, renumbered.

    Returns the mixed transitions, the length of each of their episodes and the
    composition (per source: fraction, episodes, transitions, source summary).
    """
    device = datasets[0].device
    lengths = torch.empty(local.numel(), dtype=torch.int64)
    for i, d in enumerate(datasets):
        sel = src_id == i
        lengths[sel] = d.episode_length.cpu()[local[sel]]
    n = int(lengths.sum())
    dest_start = torch.cumsum(lengths, 0) - lengths
    out = datasets[0].data.apply(
        lambda t: torch.empty((n, *t.shape[1:]), dtype=t.dtype, device=device),
        batch_size=[n],
    )
    composition = []
    for i, d in enumerate(datasets):
        sel = src_id == i
        src_rows = _episode_rows(d.episode_start.cpu()[local[sel]], lengths[sel])
        dst_rows = _episode_rows(dest_start[sel], lengths[sel])
        if dst_rows.numel():
            out[dst_rows.to(device)] = d.data[src_rows.to(d.device)].to(device)
        composition.append(
            {
                "fraction": fractions[i],
                "num_episodes": int(sel.sum()),
                "num_transitions": int(lengths[sel].sum()),
                "source": _source_summary(d),
            }
        )
    out.set(
        "episode",
        torch.repeat_interleave(
            torch.arange(lengths.numel(), dtype=torch.int64), lengths, output_size=n
        ).to(device),
    )
    return out, lengths, composition
