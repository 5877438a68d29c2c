"""``PackedTensorStorage``: a read-only TorchRL storage whose batch is one gather per dtype.

A :class:`~torchrl.data.TensorStorage` over a dataset's TensorDict gathers a
batch leaf by leaf (a dozen indexing calls, each through TensorDict's
per-leaf machinery, and through the memory-map wrappers of a loaded
dataset). This storage packs the leaves once into one contiguous ``[N, C]``
table per dtype (float32 columns in one, int64 in another, bools in a third),
so ``get(index)`` is one ``index_select`` per table and a TensorDict of column
views: the same entries, shapes and dtypes, from a few kernel calls. It is
what :meth:`EpisodicDataset.to_replay_buffer(..., packed=True)
<torchrl_gofar.data.EpisodicDataset.to_replay_buffer>` builds for the trainer,
under an ordinary :class:`~torchrl.data.TensorDictReplayBuffer` with
:class:`~torchrl_gofar.data.HindsightRelabel` as its transform.

It holds a copy of the columns in memory (``N x C`` values, e.g. ~300 MB for a
1M-transition Fetch dataset), and is read-only: pair it with
:class:`~torchrl.data.ImmutableDatasetWriter`.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import TensorStorage

__all__ = ["PackedTensorStorage"]


class PackedTensorStorage(TensorStorage):
    """A :class:`~torchrl.data.TensorStorage` over ``data`` with its leaves packed by dtype.

    Args:
        data: a TensorDict with one batch dim (the rows), e.g. an
            :class:`~torchrl_gofar.data.EpisodicDataset`'s ``data``.
        device: where the packed tables live (``data``'s device by default).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import ImmutableDatasetWriter, TensorDictReplayBuffer
        >>> from torchrl_gofar.data.packed_storage import PackedTensorStorage
        >>> data = TensorDict({"obs": torch.arange(12.).reshape(6, 2),
        ...                    "next": {"done": torch.zeros(6, 1, dtype=torch.bool)}}, [6])
        >>> rb = TensorDictReplayBuffer(storage=PackedTensorStorage(data),
        ...                             writer=ImmutableDatasetWriter(), batch_size=4)
        >>> batch = rb.storage.get(torch.tensor([5, 0]))
        >>> batch["obs"].tolist(), batch["next", "done"].shape
        ([[10.0, 11.0], [0.0, 1.0]], torch.Size([2, 1]))
    """

    def __init__(self, data: TensorDictBase, device: torch.device | str | None = None) -> None:
        if data.batch_dims != 1:
            raise ValueError(f"PackedTensorStorage needs one batch dim, got {data.batch_size}.")
        rows = data.batch_size[0]
        leaf = next(iter(data.values(True, True)), None)
        device = torch.device(device) if device is not None else getattr(leaf, "device", "cpu")
        columns: dict[torch.dtype, list[tuple[Any, Tensor]]] = {}
        for key, value in data.items(include_nested=True, leaves_only=True):
            columns.setdefault(value.dtype, []).append((key, value))
        self._tables: list[Tensor] = []
        # per leaf: (key, table number, first column, last column, trailing shape)
        self._layout: list[tuple[Any, int, int, int, torch.Size]] = []
        for table, (_dtype, leaves) in enumerate(columns.items()):
            start = 0
            parts = []
            for key, value in leaves:
                flat = torch.as_tensor(value).reshape(rows, -1)
                parts.append(flat)
                width = flat.shape[1]
                self._layout.append((key, table, start, start + width, value.shape[1:]))
                start += width
            self._tables.append(torch.cat(parts, 1).to(device).contiguous())
        # TensorStorage's own bookkeeping (length, device, initialised) over the data;
        # every read goes through get()
        super().__init__(data, device=device)

    def get(self, index: Any) -> TensorDictBase:
        if isinstance(index, Tensor) and index.ndim == 1:
            index = index.to(self._tables[0].device)
            gathered = [t.index_select(0, index) for t in self._tables]
            n = index.shape[0]
            entries: dict = {}
            for key, table, start, stop, shape in self._layout:
                value = gathered[table][:, start:stop].reshape(n, *shape)
                keys = key if isinstance(key, tuple) else (key,)
                node = entries
                for part in keys[:-1]:
                    node = node.setdefault(part, {})
                node[keys[-1]] = value
            return TensorDict(entries, batch_size=[n], device=self.device)
        return super().get(index)  # slices, ints, masks: the ordinary path
