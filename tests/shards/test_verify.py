"""verify: passes on good shards, fails naming shard and sample on each kind of corruption."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pipeline.cli import main
from pipeline.errors import PipelineError
from pipeline.shards.format import npz_bytes, load_npz
from pipeline.shards.verify import verify
from pipeline.shards.writer import read_shard, write_shard

from .conftest import token, write_set


def _messages(report) -> list[str]:
    return [str(p) for p in report.problems]


def test_fresh_set_passes(shard_set: Path):
    report = verify(shard_set)
    assert report.ok, _messages(report)
    assert (report.shards, report.samples) == (2, 5)


def test_split_dir_checks_both_sets(tmp_path: Path, capsys):
    write_set(tmp_path / "keyframes")
    write_set(tmp_path / "sweeps", "sweeps", per_shard=(2,))
    report = verify(tmp_path)
    assert report.ok, _messages(report)
    assert len(report.set_dirs) == 2 and report.samples == 7
    assert main(["verify", str(tmp_path)]) == 0
    assert "verify OK" in capsys.readouterr().out


def test_not_a_shard_dir(tmp_path: Path):
    with pytest.raises(PipelineError, match="no index.json"):
        verify(tmp_path)


def test_flipped_byte_fails(shard_set: Path, capsys):
    path = shard_set / "keyframes-000001.tar"
    data = bytearray(path.read_bytes())
    data[5000] ^= 0x01
    path.write_bytes(bytes(data))
    report = verify(shard_set)
    assert not report.ok
    assert any("keyframes-000001.tar" in m and "sha256" in m for m in _messages(report))
    assert main(["verify", str(shard_set)]) == 1
    assert "keyframes-000001.tar" in capsys.readouterr().err


def test_truncated_shard_fails(shard_set: Path):
    path = shard_set / "keyframes-000000.tar"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    msgs = _messages(verify(shard_set))
    assert any("keyframes-000000.tar" in m and "size" in m for m in msgs)
    assert any("keyframes-000000.tar" in m and ("unreadable tar" in m or "samples read" in m) for m in msgs)


def test_missing_and_extra_shards_fail(shard_set: Path):
    shutil.copy(shard_set / "keyframes-000001.tar", shard_set / "keyframes-000002.tar")
    (shard_set / "keyframes-000000.tar").unlink()
    msgs = _messages(verify(shard_set))
    assert any("keyframes-000000.tar" in m and "missing" in m for m in msgs)
    assert any("keyframes-000002.tar" in m and "extra shard" in m for m in msgs)


def _rewrite(shard_set: Path, name: str, edit) -> None:
    """Rewrite one shard with edited samples and refresh index.json (so only the schema check can fail)."""
    path = shard_set / name
    samples = [edit(k, m) for k, m in read_shard(path)]
    info = write_shard(path, samples)
    index = json.loads((shard_set / "index.json").read_text())
    for entry in index["shardlist"]:
        if entry["url"] == name:
            entry.update(info.to_dict())
    (shard_set / "index.json").write_text(json.dumps(index))


@pytest.mark.parametrize("corruption, expected", [
    ("float64_points", "xyz dtype float64"),
    ("nan_pose", "can_bus has non-finite values"),
    ("missing_member", "missing member plan.npz"),
    ("bad_jpeg", "cam_back.jpg"),
    ("wrong_shape", "lidar2img shape"),
    ("garbage_npz", "plan.npz: cannot be read"),
    ("wrong_token", "is not the sample key"),
])
def test_schema_violations_name_shard_and_sample(shard_set: Path, corruption: str, expected: str):
    bad = token(3)

    def edit(key, members):
        if key != bad:
            return key, members
        members = dict(members)
        if corruption == "float64_points":
            a = load_npz(members["lidar.npz"])
            a["xyz"] = a["xyz"].astype(np.float64)
            members["lidar.npz"] = npz_bytes(a)
        elif corruption == "nan_pose":
            a = load_npz(members["ego.npz"])
            a["can_bus"][1, 3] = np.nan
            members["ego.npz"] = npz_bytes(a)
        elif corruption == "missing_member":
            del members["plan.npz"]
        elif corruption == "bad_jpeg":
            members["cam_back.jpg"] = members["cam_back.jpg"][:-200]
        elif corruption == "wrong_shape":
            a = load_npz(members["calib.npz"])
            a["lidar2img"] = a["lidar2img"][:5]
            members["calib.npz"] = npz_bytes(a)
        elif corruption == "garbage_npz":
            members["plan.npz"] = b"PK\x03\x04 not a zip"
        elif corruption == "wrong_token":
            meta = json.loads(members["meta.json"])
            meta["token"] = "0" * 32
            members["meta.json"] = json.dumps(meta).encode()
        return key, members

    _rewrite(shard_set, "keyframes-000001.tar", edit)
    report = verify(shard_set)
    assert not report.ok
    hits = [p for p in report.problems if expected in p.message]
    assert hits, _messages(report)
    assert all(p.shard == "keyframes-000001.tar" and p.sample == bad for p in report.problems)


def test_index_schema_violation_fails(shard_set: Path):
    index = json.loads((shard_set / "index.json").read_text())
    index["shardlist"][0]["sha256"] = "not-a-sha"
    index["schema_version"] = "1.0"
    (shard_set / "index.json").write_text(json.dumps(index))
    msgs = _messages(verify(shard_set))
    assert any("schema shard_index" in m and "sha256" in m for m in msgs), msgs
    index["schema_version"] = "2.0.0"
    (shard_set / "index.json").write_text(json.dumps(index))
    assert any("unknown schema major version" in m for m in _messages(verify(shard_set)))
