"""The pure split policy: every epoch position lands on exactly one (rank, worker)."""

from __future__ import annotations

from collections import Counter

import pytest

from pipeline.loader.split import EpochPlan, advance, rank_range, segments, shard_order, worker_range
from tests.loader.shardsets import COUNTS


def covered(plan_args: dict, world_size: int, num_workers: int) -> dict[tuple[int, int], list[tuple[int, int, bool]]]:
    """(rank, worker) -> [(shard, index in shard, padded)] in stream order."""
    out = {}
    for r in range(world_size):
        plan = EpochPlan(rank=r, world_size=world_size, **plan_args)
        for w in range(num_workers):
            out[r, w] = [(s.shard, i, s.padded) for s in plan.worker_segments(w, num_workers)
                         for i in range(s.start, s.stop)]
    return out


@pytest.mark.parametrize("world_size,num_workers", [(1, 1), (2, 2), (3, 2), (5, 3), (47, 1)])
def test_pad_policy_covers_every_sample_once_with_equal_rank_sizes(world_size, num_workers):
    cov = covered({"counts": COUNTS, "seed": 3, "epoch": 1, "shuffle": True, "policy": "pad"}, world_size, num_workers)
    real = Counter((s, i) for items in cov.values() for s, i, padded in items if not padded)
    assert real == Counter({(s, i): 1 for s, n in enumerate(COUNTS) for i in range(n)})
    per_rank = [sum(len(cov[r, w]) for w in range(num_workers)) for r in range(world_size)]
    assert len(set(per_rank)) == 1
    assert per_rank[0] == -(-sum(COUNTS) // world_size)
    n_padded = sum(p for items in cov.values() for _, _, p in items)
    assert n_padded == per_rank[0] * world_size - sum(COUNTS)


def test_drop_and_uneven_policies():
    total = sum(COUNTS)  # 46
    drop = covered({"counts": COUNTS, "seed": 0, "epoch": 0, "shuffle": False, "policy": "drop"}, 3, 2)
    assert [sum(len(drop[r, w]) for w in range(2)) for r in range(3)] == [15, 15, 15]
    assert not any(p for items in drop.values() for *_, p in items)
    uneven = covered({"counts": COUNTS, "seed": 0, "epoch": 0, "shuffle": False, "policy": "uneven"}, 3, 2)
    sizes = [sum(len(uneven[r, w]) for w in range(2)) for r in range(3)]
    assert sorted(sizes) == [15, 15, 16] and sum(sizes) == total
    with pytest.raises(ValueError, match="remainder policy"):
        rank_range(total, 0, 2, "round")


def test_shard_order_depends_on_seed_and_epoch_only():
    assert shard_order(7, 0, 0, False) == list(range(7))
    orders = {tuple(shard_order(7, 0, e, True)) for e in range(6)}
    assert len(orders) > 1
    assert shard_order(7, 5, 2, True) == shard_order(7, 5, 2, True)
    assert sorted(shard_order(7, 5, 2, True)) == list(range(7))


def test_segments_follow_the_shard_order_and_wrap_for_padding():
    segs = segments([3, 2], [1, 0], 0, 7)
    assert [(s.shard, s.start, s.stop, s.position, s.padded) for s in segs] == [
        (1, 0, 2, 0, False), (0, 0, 3, 2, False), (1, 0, 2, 5, True)]
    assert worker_range(10, 20, 2, 3) == (16, 20)


def test_advance_skips_exactly_n():
    segs = segments([3, 2, 4], [0, 1, 2], 1, 9)
    flat = [(s.shard, i) for s in segs for i in range(s.start, s.stop)]
    for n in range(len(flat) + 1):
        assert [(s.shard, i) for s in advance(segs, n) for i in range(s.start, s.stop)] == flat[n:]
