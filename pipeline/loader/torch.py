"""PyTorch glue (import only when torch is installed): an IterableDataset over `ShardDataset`.

    from pipeline.loader.torch import TorchShardDataset, make_loader
    ds = TorchShardDataset(source, recipe="joint", shuffle=True, rank=r, world_size=w)
    loader = make_loader(ds, batch_size=4, num_workers=2)
    for epoch in range(e0, epochs):
        ds.set_epoch(epoch)              # workers are re-created per epoch (no persistent workers)
        for batch in loader:
            ds.observe(batch)            # so ds.state_dict() knows what each worker delivered
            ...

Each DataLoader worker process iterates its own sub-block (`torch.utils.data.get_worker_info()`),
so the union over ranks and workers is every sample exactly once per epoch.
"""

from __future__ import annotations

import functools
from typing import Any

import torch.utils.data

from pipeline.loader import ShardDataset
from pipeline.loader.collate import collate


class TorchShardDataset(ShardDataset, torch.utils.data.IterableDataset):
    """`ShardDataset` that a `torch.utils.data.DataLoader` treats as an IterableDataset."""

    @classmethod
    def from_dataset(cls, ds: ShardDataset) -> "TorchShardDataset":
        new = cls.__new__(cls)
        new.__dict__.update(ds.__dict__)
        return new


def make_loader(ds: ShardDataset, *, batch_size: int = 1, num_workers: int = 0, points: str = "offsets",
                as_torch: bool = False, **kwargs: Any) -> torch.utils.data.DataLoader:
    """A DataLoader over `ds` batching with `collate` (persistent_workers stays False so that
    `set_epoch` reaches the workers of the next epoch)."""
    if not isinstance(ds, torch.utils.data.IterableDataset):
        ds = TorchShardDataset.from_dataset(ds)
    if kwargs.get("persistent_workers"):
        raise ValueError("persistent_workers=True would keep the first epoch's order; leave it False")
    fn = functools.partial(collate, points=points, as_torch=as_torch)
    return torch.utils.data.DataLoader(ds, batch_size=batch_size, num_workers=num_workers, collate_fn=fn, **kwargs)
