"""A thin streaming loader over WebDataset shard sets (build dir, index.json, or shard URLs).

    from pipeline.loader import ShardDataset, collate
    ds = ShardDataset("OUT", recipe="joint", shuffle=True, seed=0, rank=0, world_size=2)
    ds.set_epoch(3)
    for sample in ds: ...

Usable directly as an iterable and, through `pipeline.loader.torch.TorchShardDataset` (or
`ds.as_torch()`), as a PyTorch IterableDataset with DataLoader(num_workers=...). torch stays
optional: nothing here imports it; worker/rank discovery only looks at torch when it is loaded.

Exact-once epochs and the remainder policy: see `pipeline.loader.split`. Resume: `state_dict()`
records, per DataLoader worker, how many samples of its sub-block were consumed; with worker
processes the main process learns that from the samples it receives, so call `ds.observe(batch)`
for each batch (in-process iteration counts by itself). `load_state_dict(state)` makes the next
iteration yield exactly the rest of that epoch (same world size, rank and number of workers).
Without a shuffle buffer the resumed worker skips its consumed samples by position (members are
read past, not decoded); with one, it replays its stream (same seeded buffer) and drops the
consumed outputs undecoded.

Corrupt input (`on_corrupt`): "raise" (default) raises `DataError` naming the shard URL (and the
sample key for a member that fails to decode); "skip" logs it, appends it to `ds.corrupt` and goes
on: a bad sample is skipped alone, a truncated tar loses the rest of that shard. Count and sha256
against index.json (`verify=True`) can only be checked once a shard's stream has been read to its
end, i.e. after its samples were yielded: under "skip" the mismatch is recorded, not un-yielded.
Each sample carries `__corrupt__`, the number of problems its worker has skipped so far.
An index.json with an unknown schema major version is refused when the dataset is created.
"""

from __future__ import annotations

import logging
import sys
import zipfile
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from pipeline.errors import DataError, PipelineError
from pipeline.loader.collate import collate
from pipeline.loader.recipes import RECIPES, RecipeOptions, get_recipe
from pipeline.loader.sources import ShardSet, resolve
from pipeline.shards import format as fmt
from pipeline.loader.split import (REMAINDER_POLICIES, EpochPlan, advance, buffer_rng, iter_segments,
                                   shuffle_buffer)

log = logging.getLogger(__name__)

__all__ = ["ShardDataset", "collate", "decode", "RECIPES", "RecipeOptions", "ShardSet", "resolve"]
STATE_VERSION = 1
CORRUPT_POLICIES = ("raise", "skip")


def _torch_worker() -> tuple[int, int]:
    torch = sys.modules.get("torch")
    if torch is not None:
        info = torch.utils.data.get_worker_info()
        if info is not None:
            return int(info.id), int(info.num_workers)
    return 0, 1


def _torch_rank() -> tuple[int, int] | None:
    torch = sys.modules.get("torch")
    if torch is not None and torch.distributed.is_available() and torch.distributed.is_initialized():
        return int(torch.distributed.get_rank()), int(torch.distributed.get_world_size())
    return None


def decode(raw: Mapping[str, Any]) -> dict[str, Any]:
    """Decode a raw tar sample (`pipeline.shards.format.decode_sample`), naming shard and sample in a
    `DataError`."""
    shard, key = raw.get("__url__"), raw.get("__key__")
    try:
        return fmt.decode_sample(raw)
    except DataError as err:
        raise DataError(err.reason, file=shard, record=key, field=err.field, detail=err.detail) from None
    except (ValueError, KeyError, zipfile.BadZipFile, OSError, EOFError) as err:
        raise DataError("shard member fails to decode", file=shard, record=key,
                        detail=f"{type(err).__name__}: {err}") from None


class ShardDataset:
    """Iterable of recipe samples; one epoch = every sample of the shard set exactly once overall."""

    def __init__(self, source: str | Sequence[str] | ShardSet, recipe: str = "joint", *, split: str | None = None,
                 shuffle: bool = False, seed: int = 0, epoch: int = 0, rank: int | None = None,
                 world_size: int | None = None, remainder: str = "pad", shuffle_buffer: int = 0,
                 on_corrupt: str = "raise", verify: bool = True, counts: Sequence[int] | None = None,
                 options: RecipeOptions | None = None, **option_kwargs: Any) -> None:
        self.recipe = get_recipe(recipe)
        if remainder not in REMAINDER_POLICIES:
            raise PipelineError(f"unknown remainder policy {remainder!r}; choose one of {REMAINDER_POLICIES}")
        if on_corrupt not in CORRUPT_POLICIES:
            raise PipelineError(f"unknown on_corrupt policy {on_corrupt!r}; choose one of {CORRUPT_POLICIES}")
        self.split = split or self.recipe.split
        self.shardset = resolve(source, split=self.split, set_name=self.recipe.set, counts=counts)
        if self.shardset.set and self.recipe.name != "raw" and self.shardset.set != self.recipe.set:
            raise PipelineError(f"recipe {recipe!r} reads the {self.recipe.set} set, but "
                                f"{self.shardset.index_url} is a {self.shardset.set} set")
        found = _torch_rank()
        self.rank = rank if rank is not None else (found[0] if found else 0)
        self.world_size = world_size if world_size is not None else (found[1] if found else 1)
        self.shuffle = bool(shuffle) and self.recipe.shuffle
        self.seed, self.epoch = int(seed), int(epoch)
        self.remainder, self.shuffle_buffer, self.on_corrupt = remainder, int(shuffle_buffer), on_corrupt
        self.verify = verify
        self.options = options or RecipeOptions(**option_kwargs)
        self.corrupt: list[dict[str, Any]] = []
        self._resume: dict[int, tuple[int, int]] = {}
        self._resume_workers: int | None = None
        self._progress: dict[int, tuple[int, int]] = {}
        self._observed: dict[int, tuple[int, int]] | None = None
        self._num_workers = 1
        self.plan()  # validates rank / world_size now

    # ------------------------------------------------------------------------------------ plan
    def plan(self, epoch: int | None = None) -> EpochPlan:
        return EpochPlan(tuple(self.shardset.counts), self.seed, self.epoch if epoch is None else epoch,
                         self.shuffle, self.rank, self.world_size, self.remainder)

    def num_samples(self) -> int:
        """Shard samples (keyframes/sweeps) this rank sees per epoch (align expands each to 7)."""
        return self.plan().rank_size()

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch (shuffle order); a no-op for the current epoch, so a loaded state survives."""
        if int(epoch) == self.epoch:
            return
        self.epoch = int(epoch)
        self._resume, self._resume_workers = {}, None
        self._progress, self._observed = {}, None

    def as_torch(self) -> Any:
        from pipeline.loader.torch import TorchShardDataset

        return TorchShardDataset.from_dataset(self)

    # ------------------------------------------------------------------------------------ iteration
    def __iter__(self) -> Iterator[dict[str, Any]]:
        worker, num_workers = _torch_worker()
        return self.iter_worker(worker, num_workers)

    def iter_worker(self, worker: int, num_workers: int) -> Iterator[dict[str, Any]]:
        """The samples of one worker's sub-block (what DataLoader worker `worker` of `num_workers` yields)."""
        if self._resume and self._resume_workers not in (None, num_workers):
            raise PipelineError(f"state was saved with {self._resume_workers} loader workers, "
                                f"resumed with {num_workers}: use the same num_workers")
        self._num_workers = num_workers
        plan = self.plan()
        segs = plan.worker_segments(worker, num_workers)
        units, sub = self._resume.get(worker, (0, 0))
        corrupt = [0]

        def handler(err: DataError, shard: str, position: int | None) -> None:
            if self.on_corrupt == "raise":
                raise err
            corrupt[0] += 1
            self.corrupt.append({"shard": shard, "position": position, "worker": worker, "error": err.message()})
            log.warning("skipping corrupt data: %s", err.message())

        if self.shuffle and self.shuffle_buffer > 1:
            rng = buffer_rng(self.seed, self.epoch, self.rank, worker)
            stream = shuffle_buffer(iter_segments(self.shardset, segs, verify=self.verify, on_error=handler),
                                    self.shuffle_buffer, rng)
            first = 0
        else:
            stream = iter_segments(self.shardset, advance(segs, units), verify=self.verify, on_error=handler)
            first = units
        for ordinal, (position, padded, raw) in enumerate(stream, start=first):
            if ordinal < units:
                continue
            outs = self._samples(raw, position, handler)
            for v, out in enumerate(outs):
                if ordinal == units and v < sub:
                    continue
                out.update({"__key__": raw["__key__"], "__shard__": raw["__shard__"], "__index__": position,
                            "__padded__": padded, "__epoch__": self.epoch, "__rank__": self.rank,
                            "__worker__": worker, "__num_workers__": num_workers, "__ordinal__": ordinal,
                            "__variant__": v, "__nvariants__": len(outs), "__corrupt__": corrupt[0]})
                self._progress[worker] = (ordinal + 1, 0) if v == len(outs) - 1 else (ordinal, v + 1)
                yield out

    def _samples(self, raw: Mapping[str, Any], position: int, handler: Any) -> Sequence[dict[str, Any]]:
        try:
            decoded = decode(raw)
            return self.recipe.build(decoded, self.options, self.seed + 7919 * self.epoch)
        except DataError as err:
            if err.file is None:
                err = DataError(err.reason, file=raw.get("__url__"), record=err.record or raw.get("__key__"),
                                field=err.field, detail=err.detail)
            handler(err, str(raw.get("__url__")), position)
            return []

    # ------------------------------------------------------------------------------------ state
    def observe(self, batch: Mapping[str, Any]) -> None:
        """Record what the training loop received (a sample or a `collate`d batch): needed for
        `state_dict()` when DataLoader worker processes do the iterating."""
        keys = ("__worker__", "__ordinal__", "__variant__", "__nvariants__")
        cols = [np.atleast_1d(np.asarray(batch[k])).astype(np.int64).tolist() for k in keys]
        seen = dict(self._observed or {})
        for w, o, v, n in zip(*cols):
            pos = (o + 1, 0) if v == n - 1 else (o, v + 1)
            if pos > seen.get(w, (0, 0)):
                seen[w] = pos
        self._observed = seen
        self._num_workers = int(np.atleast_1d(np.asarray(batch["__num_workers__"]))[0])

    def state_dict(self) -> dict[str, Any]:
        progress = self._observed if self._observed is not None else self._progress
        consumed = dict(self._resume)
        consumed.update(progress)
        return {"version": STATE_VERSION, "epoch": self.epoch, "seed": self.seed, "rank": self.rank,
                "world_size": self.world_size, "num_workers": self._num_workers, "recipe": self.recipe.name,
                "shuffle": self.shuffle, "shuffle_buffer": self.shuffle_buffer, "remainder": self.remainder,
                "total": self.shardset.total,
                "consumed": {str(w): list(c) for w, c in sorted(consumed.items())}}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Resume mid-epoch: the next iteration yields exactly what `state` had not consumed."""
        if state.get("version") != STATE_VERSION:
            raise PipelineError(f"unknown loader state version {state.get('version')!r}")
        mine = {"seed": self.seed, "rank": self.rank, "world_size": self.world_size, "recipe": self.recipe.name,
                "shuffle": self.shuffle, "shuffle_buffer": self.shuffle_buffer, "remainder": self.remainder,
                "total": self.shardset.total}
        diff = {k: (state.get(k), v) for k, v in mine.items() if state.get(k) != v}
        if diff:
            raise PipelineError("loader state does not match this dataset: "
                                + ", ".join(f"{k} saved {a!r} now {b!r}" for k, (a, b) in diff.items()))
        self.epoch = int(state["epoch"])
        self._resume = {int(w): (int(c[0]), int(c[1])) for w, c in state["consumed"].items()}
        self._resume_workers = int(state["num_workers"])
        self._progress, self._observed = {}, None
        self._num_workers = self._resume_workers
