"""ShardDataset as a plain iterable: exact-once epochs over ranks x workers, shuffle, resume."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest

from pipeline.errors import PipelineError
from pipeline.loader import ShardDataset
from tests.loader.shardsets import all_tokens


def epoch_keys(shard_dir: Path, world_size: int, num_workers: int, *, epoch: int = 0, **kw) -> dict:
    """(rank, worker) -> [(key, padded)] for one epoch, iterating each worker's sub-block in-process."""
    out = {}
    for r in range(world_size):
        ds = ShardDataset(shard_dir, recipe="raw", rank=r, world_size=world_size, **kw)
        ds.set_epoch(epoch)
        for w in range(num_workers):
            out[r, w] = [(s["__key__"], s["__padded__"]) for s in ds.iter_worker(w, num_workers)]
    return out


@pytest.mark.parametrize("world_size,num_workers", [(1, 1), (2, 2), (3, 2)])
def test_every_sample_exactly_once_per_epoch(shard_dir, world_size, num_workers):
    seen = epoch_keys(shard_dir, world_size, num_workers, shuffle=True, seed=11, epoch=2)
    real = Counter(k for items in seen.values() for k, padded in items if not padded)
    assert real == Counter(all_tokens())
    per_rank = {r: sum(len(seen[r, w]) for w in range(num_workers)) for r in range(world_size)}
    assert set(per_rank.values()) == {-(-46 // world_size)}
    padded = [k for items in seen.values() for k, p in items if p]
    assert len(padded) == -(-46 // world_size) * world_size - 46
    assert set(padded) <= set(all_tokens())


def test_two_epochs_differ_in_order_and_same_epoch_repeats(shard_dir):
    def order(epoch, **kw):
        ds = ShardDataset(shard_dir, recipe="raw", shuffle=True, seed=4, **kw)
        ds.set_epoch(epoch)
        return [s["__key__"] for s in ds]

    e0, e1 = order(0), order(1)
    assert sorted(e0) == sorted(e1) == sorted(all_tokens())
    assert e0 != e1
    assert order(1) == e1
    b0, b1 = order(0, shuffle_buffer=8), order(1, shuffle_buffer=8)
    assert sorted(b0) == sorted(all_tokens()) and b0 != e0 and b0 != b1


def test_no_shuffle_reads_in_shard_order_with_positions(shard_dir):
    samples = list(ShardDataset(shard_dir, recipe="raw"))
    assert [s["__key__"] for s in samples] == all_tokens()
    assert [s["__index__"] for s in samples] == list(range(46))
    assert samples[0]["__shard__"] == "keyframes-000000.tar"


@pytest.mark.parametrize("shuffle_buffer", [0, 6])
def test_resume_mid_epoch_yields_exactly_the_rest(shard_dir, shuffle_buffer):
    kw = dict(recipe="raw", shuffle=True, seed=9, rank=1, world_size=2, shuffle_buffer=shuffle_buffer)
    ds = ShardDataset(shard_dir, **kw)
    ds.set_epoch(3)
    full = [s["__key__"] for s in ShardDataset(shard_dir, epoch=3, **kw)]
    it = iter(ds)
    head = [next(it)["__key__"] for _ in range(9)]
    state = json.loads(json.dumps(ds.state_dict()))      # a state survives JSON
    assert state["epoch"] == 3 and state["consumed"] == {"0": [9, 0]}
    resumed = ShardDataset(shard_dir, **kw)
    resumed.load_state_dict(state)
    resumed.set_epoch(3)                                 # the training loop's call keeps the state
    rest = [s["__key__"] for s in resumed]
    assert head + rest == full
    resumed.set_epoch(4)
    assert len(list(resumed)) == 23


def test_resume_inside_an_align_keyframe(shard_dir):
    full = [(s["__key__"], s["masked_cam"]) for s in ShardDataset(shard_dir, recipe="align", images=False)]
    ds = ShardDataset(shard_dir, recipe="align", images=False)
    it = iter(ds)
    head = [(s["__key__"], s["masked_cam"]) for s in (next(it) for _ in range(10))]
    resumed = ShardDataset(shard_dir, recipe="align", images=False)
    resumed.load_state_dict(ds.state_dict())
    assert head + [(s["__key__"], s["masked_cam"]) for s in resumed] == full


def test_state_of_another_dataset_is_refused(shard_dir):
    state = ShardDataset(shard_dir, recipe="raw", seed=1).state_dict()
    with pytest.raises(PipelineError, match="seed saved 1 now 2"):
        ShardDataset(shard_dir, recipe="raw", seed=2).load_state_dict(state)
    ds = ShardDataset(shard_dir, recipe="raw", seed=1)
    state["consumed"] = {"0": [3, 0]}
    state["num_workers"] = 2
    ds.load_state_dict(state)
    with pytest.raises(PipelineError, match="2 loader workers"):
        list(ds.iter_worker(0, 3))


def test_sources_index_dir_list_and_unknown_schema(shard_dir, tmp_path):
    from_index = [s["__key__"] for s in ShardDataset(shard_dir / "index.json", recipe="raw")]
    urls = sorted(str(p) for p in shard_dir.glob("*.tar"))
    from_list = [s["__key__"] for s in ShardDataset(urls, recipe="raw")]
    assert from_index == from_list == all_tokens()
    build = tmp_path / "out"
    (build / "train").mkdir(parents=True)
    (build / "train" / "keyframes").symlink_to(shard_dir)
    assert [s["__key__"] for s in ShardDataset(build, recipe="raw")] == all_tokens()
    with pytest.raises(PipelineError, match="no index.json for split 'val'"):
        ShardDataset(build, recipe="eval")
    body = json.loads((shard_dir / "index.json").read_text())
    body["schema_version"] = "2.0.0"
    for p in shard_dir.glob("*.tar"):
        (tmp_path / p.name).symlink_to(p)
    (tmp_path / "index.json").write_text(json.dumps(body))
    with pytest.raises(PipelineError, match="unknown schema major version 2"):
        ShardDataset(tmp_path, recipe="raw")
