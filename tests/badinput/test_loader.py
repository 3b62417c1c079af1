"""Bad shard input at load time (issue #9, loader part): a clear error naming the shard (and sample),
or, under on_corrupt="skip", the bad part skipped and counted."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.errors import DataError
from pipeline.loader import ShardDataset
from tests.loader.shardsets import keyframe_members, token, write_index, write_tar

COUNTS = (3, 4, 2)


def make_set(directory: Path, *, bad: dict | None = None) -> Path:
    """Three shards; `bad` = {(shard, i): {member: bytes}} overrides members of some samples."""
    names = []
    for s, n in enumerate(COUNTS):
        samples = []
        for i in range(n):
            members = keyframe_members(s, i, captioned=False)
            members.update((bad or {}).get((s, i), {}))
            samples.append((token(s, i), members))
        names.append(f"keyframes-{s:06d}.tar")
        write_tar(directory / names[-1], samples)
    write_index(directory, names, COUNTS)
    return directory


def keys(ds: ShardDataset) -> list[str]:
    return [s["__key__"] for s in ds]


def test_truncated_tar(tmp_path):
    make_set(tmp_path)
    shard = tmp_path / "keyframes-000001.tar"
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])
    with pytest.raises(DataError, match=r"corrupt or truncated tar.*keyframes-000001\.tar"):
        list(ShardDataset(tmp_path, recipe="raw"))
    ds = ShardDataset(tmp_path, recipe="raw", on_corrupt="skip")
    got = keys(ds)
    assert got[:3] == [token(0, i) for i in range(3)] and got[-2:] == [token(2, 0), token(2, 1)]
    assert 5 <= len(got) < 9                       # the samples before the cut, then the next shard
    assert len(ds.corrupt) == 1 and ds.corrupt[0]["shard"].endswith("keyframes-000001.tar")
    assert "truncated" in ds.corrupt[0]["error"]


def test_member_that_fails_to_decode(tmp_path):
    make_set(tmp_path, bad={(1, 2): {"ego.npz": b"PK\x03\x04 not a zip"}, (2, 0): {"cam_back.jpg": b"\xff\xd8junk"}})
    with pytest.raises(DataError, match=r"fails to decode.*keyframes-000001\.tar.*record s01k002"):
        list(ShardDataset(tmp_path, recipe="raw"))
    with pytest.raises(DataError, match=r"JPEG does not decode.*keyframes-000002\.tar.*record s02k000.*cam_back"):
        list(ShardDataset(tmp_path, recipe="joint", conversation=False, rank=2, world_size=3))
    ds = ShardDataset(tmp_path, recipe="joint", conversation=False, on_corrupt="skip")
    samples = list(ds)
    assert [s["__key__"] for s in samples] == [token(s, i) for s, n in enumerate(COUNTS) for i in range(n)
                                                if (s, i) not in {(1, 2), (2, 0)}]
    assert [c["position"] for c in ds.corrupt] == [5, 7] and samples[-1]["__corrupt__"] == 2


@pytest.mark.parametrize("field,value,message", [
    ("nsamples", 5, "sample count disagrees with index.json: index says 5, shard has 4"),
    ("sha256", "0" * 64, "sha256 disagrees with index.json"),
])
def test_index_that_disagrees_with_the_shards(tmp_path, field, value, message):
    make_set(tmp_path)
    index = tmp_path / "index.json"
    body = json.loads(index.read_text())
    body["shardlist"][1][field] = value
    index.write_text(json.dumps(body))
    with pytest.raises(DataError, match=rf"{message}.*keyframes-000001\.tar"):
        list(ShardDataset(tmp_path, recipe="raw"))
    ds = ShardDataset(tmp_path, recipe="raw", on_corrupt="skip")
    keys(ds)
    assert [c["shard"].rsplit("/", 1)[-1] for c in ds.corrupt] == ["keyframes-000001.tar"]
    assert list(ShardDataset(tmp_path, recipe="raw", verify=False))    # verification can be turned off


def test_missing_shard_names_it(tmp_path):
    make_set(tmp_path)
    (tmp_path / "keyframes-000002.tar").unlink()
    with pytest.raises(DataError, match=r"not found.*keyframes-000002\.tar"):
        list(ShardDataset(tmp_path, recipe="raw"))
