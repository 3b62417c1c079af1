"""Tar shards: fixed headers, byte reproducibility, atomic writes, assignment, wids-readable index."""

from __future__ import annotations

import json
import tarfile
from pathlib import Path

import numpy as np
import pytest

from pipeline.shards import writer
from pipeline.shards.format import decode_sample
from pipeline.files import sha256_file

from .conftest import keyframe_members, token, write_set


def test_tar_headers_are_fixed(shard_set: Path):
    with tarfile.open(shard_set / "keyframes-000000.tar") as tar:
        infos = tar.getmembers()
    assert len(infos) == 3 * 12
    assert {(i.mtime, i.uid, i.gid, i.uname, i.gname, i.mode) for i in infos} == {
        (writer.TAR_MTIME, 0, 0, "", "", writer.TAR_MODE)}
    keys = [i.name.split(".")[0] for i in infos]
    assert keys[:12] == [token(0)] * 12 and sorted(set(keys)) == sorted({token(0), token(1), token(2)})


def test_same_samples_same_bytes(tmp_path: Path):
    a = write_set(tmp_path / "a" / "keyframes")
    b = write_set(tmp_path / "b" / "keyframes")
    assert [s["sha256"] for s in a["shardlist"]] == [s["sha256"] for s in b["shardlist"]]
    assert a["shardlist"][0]["sha256"] == sha256_file(tmp_path / "a" / "keyframes" / "keyframes-000000.tar")


def test_failed_write_leaves_no_file(tmp_path: Path):
    def samples():
        yield token(0), keyframe_members(0)
        raise RuntimeError("input broke mid-shard")

    with pytest.raises(RuntimeError):
        writer.write_shard(tmp_path / "keyframes-000000.tar", samples())
    assert list(tmp_path.iterdir()) == []


def test_keys_with_dots_and_upper_case_members_refused(tmp_path: Path):
    with pytest.raises(ValueError, match="no dots"):
        writer.write_shard(tmp_path / "x.tar", [("a.b", {"meta.json": b"{}"})])
    with pytest.raises(ValueError, match="lower case"):
        writer.write_shard(tmp_path / "y.tar", [("ab", {"Meta.json": b"{}"})])


def test_assignment_is_seeded_mixes_and_respects_limits():
    tokens = [f"{i:032x}" for i in range(100)]
    sizes = [10] * 100
    a = writer.assign_shards(tokens, sizes, seed=0, max_samples=8, max_bytes=10_000)
    assert a == writer.assign_shards(list(reversed(tokens)), sizes, seed=0, max_samples=8, max_bytes=10_000)
    assert a != writer.assign_shards(tokens, sizes, seed=1, max_samples=8, max_bytes=10_000)
    assert sorted(t for s in a for t in s) == tokens
    assert max(len(s) for s in a) == 8 and len(a) == 13
    assert [t for s in a for t in s] != tokens                # permuted, not the sorted order
    by_bytes = writer.assign_shards(tokens, sizes, seed=0, max_samples=1000, max_bytes=35)
    assert all(len(s) <= 3 for s in by_bytes) and len(by_bytes) == 34
    big = writer.assign_shards(["a", "b"], [100, 1], seed=0, max_samples=10, max_bytes=50)
    assert sorted(map(tuple, big)) == [("a",), ("b",)]       # the oversized sample gets its own shard


def test_index_is_readable_by_wids(shard_set: Path):
    wids = pytest.importorskip("wids")
    body = json.loads((shard_set / "index.json").read_text())
    assert body["__kind__"] == "wids-shard-index-v1" and body["wids_version"] == 1
    assert body["nsamples"] == 5 and [s["nsamples"] for s in body["shardlist"]] == [3, 2]
    ds = wids.ShardListDataset(str(shard_set / "index.json"), cache_dir=str(shard_set.parent / "cache"),
                                 transformations=[])
    assert len(ds) == 5
    sample = ds[4]
    assert sample["__key__"] == token(4)
    members = {k: (v.getvalue() if hasattr(v, "getvalue") else v) for k, v in sample.items()
               if not k.startswith("__")}
    decoded = decode_sample(members)
    assert decoded["meta"]["token"] == token(4)
    np.testing.assert_array_equal(decoded["ego"]["valid"], [True, True, True, False])
