"""Exact-once assignment of samples to ranks and DataLoader workers, and the per-worker stream.

Policy (one epoch):
1. The shard order is a permutation drawn from (seed, epoch) (identity without shuffle).
2. The samples of the shards, concatenated in that order, form the epoch's global list of
   `total` positions (counts come from index.json: nothing is pre-read).
3. That list is cut into `world_size` contiguous blocks of equal length. The remainder policy:
   "pad" (default): every rank gets ceil(total / world_size) positions; positions past the end wrap
   around to the start of the list and are marked `__padded__` (each real sample still appears
   exactly once unpadded). "drop": floor(total / world_size) each, the last `total % world_size`
   samples are not seen this epoch. "uneven": ranks get floor or ceil positions (no padding).
4. Each rank's block is cut into `num_workers` contiguous sub-blocks (sizes differ by at most one).
5. A worker streams only the shards overlapping its sub-block, skipping members outside it, and may
   pass its samples through a shuffle buffer seeded by (seed, epoch, rank, worker).
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from pipeline.errors import DataError
from pipeline.loader.sources import ShardSet, iter_tar_samples

log = logging.getLogger(__name__)

REMAINDER_POLICIES: tuple[str, ...] = ("pad", "drop", "uneven")
_SALT_ORDER = 0x5EED0001
_SALT_BUFFER = 0x5EED0002


@dataclasses.dataclass(frozen=True)
class Segment:
    """A run of consecutive samples of one shard: [start, stop) at epoch positions position...+n."""

    shard: int
    start: int
    stop: int
    position: int
    padded: bool = False

    @property
    def size(self) -> int:
        return self.stop - self.start


def shard_order(n_shards: int, seed: int, epoch: int, shuffle: bool) -> list[int]:
    """The epoch's shard order: a permutation drawn from (seed, epoch), identity without shuffle."""
    if not shuffle:
        return list(range(n_shards))
    rng = np.random.default_rng([int(seed), int(epoch), _SALT_ORDER])
    return [int(i) for i in rng.permutation(n_shards)]


def rank_range(total: int, rank: int, world_size: int, policy: str = "pad") -> tuple[int, int]:
    """[start, stop) of the rank's block in the epoch's global positions (stop may pass `total`
    under "pad": those positions wrap around and are padding)."""
    if policy not in REMAINDER_POLICIES:
        raise ValueError(f"unknown remainder policy {policy!r}; choose one of {REMAINDER_POLICIES}")
    if not 0 <= rank < world_size:
        raise ValueError(f"rank {rank} outside world_size {world_size}")
    if policy == "pad":
        per = -(-total // world_size) if total else 0
        return rank * per, (rank + 1) * per
    if policy == "drop":
        per = total // world_size
        return rank * per, (rank + 1) * per
    return rank * total // world_size, (rank + 1) * total // world_size


def worker_range(start: int, stop: int, worker: int, num_workers: int) -> tuple[int, int]:
    """The worker's contiguous sub-block of a rank's block [start, stop)."""
    if not 0 <= worker < num_workers:
        raise ValueError(f"worker {worker} outside num_workers {num_workers}")
    n = stop - start
    return start + worker * n // num_workers, start + (worker + 1) * n // num_workers


def segments(counts: Sequence[int], order: Sequence[int], start: int, stop: int) -> list[Segment]:
    """Cut the global positions [start, stop) into per-shard runs (positions >= total wrap, padded)."""
    total = sum(counts)
    out: list[Segment] = []
    if total == 0 or stop <= start:
        return out
    offsets = np.cumsum([0] + [counts[i] for i in order])
    pos = start
    while pos < stop:
        q = pos % total
        j = int(np.searchsorted(offsets, q, side="right")) - 1
        local = q - int(offsets[j])
        n = min(int(offsets[j + 1]) - q, stop - pos)
        out.append(Segment(order[j], local, local + n, pos, padded=pos >= total))
        pos += n
    return out


def advance(segs: Sequence[Segment], n: int) -> list[Segment]:
    """The segments without their first `n` samples (resume without a shuffle buffer)."""
    out: list[Segment] = []
    for s in segs:
        if n >= s.size:
            n -= s.size
            continue
        out.append(dataclasses.replace(s, start=s.start + n, position=s.position + n))
        n = 0
    return out


@dataclasses.dataclass(frozen=True)
class EpochPlan:
    """Who reads what in one epoch (pure: same arguments, same plan in every process)."""

    counts: tuple[int, ...]
    seed: int
    epoch: int
    shuffle: bool
    rank: int
    world_size: int
    policy: str = "pad"

    @property
    def total(self) -> int:
        return sum(self.counts)

    @property
    def order(self) -> list[int]:
        return shard_order(len(self.counts), self.seed, self.epoch, self.shuffle)

    def rank_block(self) -> tuple[int, int]:
        return rank_range(self.total, self.rank, self.world_size, self.policy)

    def rank_size(self) -> int:
        a, b = self.rank_block()
        return b - a

    def worker_segments(self, worker: int, num_workers: int) -> list[Segment]:
        a, b = worker_range(*self.rank_block(), worker, num_workers)
        return segments(self.counts, self.order, a, b)


#: called with (error, shard url, epoch position or None); raises to stop, returns to skip.
ErrorHandler = Callable[[DataError, str, "int | None"], None]


def iter_segments(shardset: ShardSet, segs: Sequence[Segment], *, verify: bool,
                  on_error: ErrorHandler) -> Iterator[tuple[int, bool, dict[str, Any]]]:
    """Yield (epoch position, padded, raw sample) for every sample of the segments, in order.

    Consecutive segments of the same shard share one stream. A shard-level problem (truncated tar,
    count/sha mismatch) goes to `on_error`; when it returns, the rest of that shard is skipped.
    """
    i = 0
    while i < len(segs):
        j = i + 1
        while j < len(segs) and segs[j].shard == segs[i].shard and segs[j].start == segs[j - 1].stop \
                and segs[j].padded == segs[i].padded:
            j += 1
        run = segs[i:j]
        yield from _iter_run(shardset, run, verify=verify, on_error=on_error)
        i = j


def _iter_run(shardset: ShardSet, run: Sequence[Segment], *, verify: bool,
              on_error: ErrorHandler) -> Iterator[tuple[int, bool, dict[str, Any]]]:
    info = shardset.shards[run[0].shard]
    start, stop, pos0 = run[0].start, run[-1].stop, run[0].position
    stream = iter_tar_samples(info, verify=verify)
    try:
        for idx, sample in stream:
            if idx < start:
                continue
            if idx >= stop:
                if not verify:
                    break
                continue
            yield pos0 + idx - start, run[0].padded, sample
    except DataError as err:
        on_error(err, info.url, None)
    finally:
        stream.close()


def shuffle_buffer(items: Iterator[Any], size: int, rng: np.random.Generator) -> Iterator[Any]:
    """A classic shuffle buffer: fill to `size`, then emit a random element per new element."""
    if size <= 1:
        yield from items
        return
    buf: list[Any] = []
    for item in items:
        buf.append(item)
        if len(buf) >= size:
            k = int(rng.integers(len(buf)))
            buf[k], buf[-1] = buf[-1], buf[k]
            yield buf.pop()
    while buf:
        k = int(rng.integers(len(buf)))
        buf[k], buf[-1] = buf[-1], buf[k]
        yield buf.pop()


def buffer_rng(seed: int, epoch: int, rank: int, worker: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(epoch), int(rank), int(worker), _SALT_BUFFER])
