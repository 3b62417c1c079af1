"""Corruption helpers change exactly what they say, on a COPY (the original world stays byte-identical)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.synthetic import corrupt


def _digest(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode() + p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def original_digest(small_world):
    return _digest(Path(small_world["dataroot"]).parent)


@pytest.fixture
def copy(small_world, tmp_path):
    return corrupt.copy_world(Path(small_world["dataroot"]).parent, tmp_path / "copy")


def _sd(copy, token):
    return next(r for r in corrupt.load_table(copy, "sample_data") if r["token"] == token)


def _check_blob(copy, info):
    root, _ = corrupt.dataroot(copy)
    path = root / info["file"]
    kind = info["corruption"]
    if kind.endswith("missing"):
        assert not path.exists()
        return
    data = path.read_bytes()
    if kind.endswith("zero_bytes"):
        assert data == b""
    elif kind == "lidar_truncated":
        assert len(data) % 20 != 0
    elif kind == "lidar_nan":
        assert np.isnan(np.frombuffer(data, dtype=np.float32).reshape(-1, 5)[:, :3]).any()
    elif kind == "lidar_far":
        pts = np.frombuffer(data, dtype=np.float32).reshape(-1, 5)
        assert np.linalg.norm(pts[:, :3], axis=1).max() > 1000
    elif kind == "jpeg_truncated":
        assert data[:2] == b"\xff\xd8" and not data.endswith(b"\xff\xd9")
    elif kind == "jpeg_not_jpeg":
        assert data[:2] != b"\xff\xd8"
    elif kind == "jpeg_wrong_size":
        import cv2

        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        sd = _sd(copy, info["token"])
        assert (img.shape[1], img.shape[0]) == tuple(info["size"]) != (sd["width"], sd["height"])


BLOB = ["lidar_zero_bytes", "lidar_truncated", "lidar_nan", "lidar_far", "lidar_missing", "jpeg_zero_bytes",
        "jpeg_truncated", "jpeg_not_jpeg", "jpeg_wrong_size", "jpeg_missing"]


@pytest.mark.parametrize("name", BLOB)
def test_blob_corruptions(name, copy, small_world, original_digest):
    info = corrupt.CORRUPTIONS[name](copy)
    assert info["corruption"] == name and info["table"] == "sample_data" and info["token"]
    _check_blob(copy, info)
    assert _digest(Path(small_world["dataroot"]).parent) == original_digest


def test_table_corruptions(copy, small_world, original_digest):
    root, version = corrupt.dataroot(copy)
    info = corrupt.dangling_token(copy)
    sd = _sd(copy, info["token"])
    assert sd[info["field"]] not in {e["token"] for e in corrupt.load_table(copy, "ego_pose")}
    info = corrupt.duplicate_tokens(copy)
    toks = [s["token"] for s in corrupt.load_table(copy, "sample")]
    assert toks.count(info["token"]) == 2 and info["replaced"] not in toks
    info = corrupt.float_second_timestamps(copy)
    assert all(isinstance(r["timestamp"], float) and r["timestamp"] < 2e9 for r in corrupt.load_table(copy, "sample_data"))
    info = corrupt.non_unit_quaternion(copy)
    rec = next(r for r in corrupt.load_table(copy, "ego_pose") if r["token"] == info["token"])
    assert abs(np.linalg.norm(rec["rotation"]) - 1.5) < 1e-9
    info = corrupt.zero_quaternion(copy)
    rec = next(r for r in corrupt.load_table(copy, "calibrated_sensor") if r["token"] == info["token"])
    assert rec["rotation"] == [0.0, 0.0, 0.0, 0.0]
    info = corrupt.table_missing(copy, "visibility")
    assert not (root / info["file"]).exists() and (root / version / "sample.json").exists()
    assert _digest(Path(small_world["dataroot"]).parent) == original_digest


def test_chain_corruptions(copy):
    info = corrupt.next_chain_loop(copy)
    samples = {s["token"]: s for s in corrupt.load_table(copy, "sample")}
    seen, tok = set(), info["token"]
    while tok and tok not in seen:
        seen.add(tok)
        tok = samples[tok]["next"]
    assert tok in seen  # a loop
    info = corrupt.next_scene_jump(copy)
    samples = {s["token"]: s for s in corrupt.load_table(copy, "sample")}
    rec = samples[info["token"]]
    assert samples[rec["next"]]["scene_token"] != rec["scene_token"]


def test_sample_corruptions(copy):
    from nuscenes.nuscenes import NuScenes

    cam = corrupt.sample_missing_camera(copy, "CAM_BACK", sample_index=1)
    lid = corrupt.sample_missing_lidar(copy, sample_index=2)
    root, version = corrupt.dataroot(copy)
    nusc = NuScenes(version, str(root), verbose=False)
    assert "CAM_BACK" not in nusc.get("sample", cam["sample_token"])["data"]
    assert "LIDAR_TOP" not in nusc.get("sample", lid["sample_token"])["data"]
    assert len(nusc.get("sample", nusc.sample[0]["token"])["data"]) == 7


def test_path_corruptions(copy):
    root, _ = corrupt.dataroot(copy)
    info = corrupt.filename_escape(copy)
    assert _sd(copy, info["token"])["filename"] == "../../etc/passwd"
    info = corrupt.symlink_outside(copy, "CAM_FRONT_LEFT")
    link = root / info["file"]
    assert link.is_symlink() and link.exists()
    with pytest.raises(ValueError):
        link.resolve().relative_to(root.resolve())


def test_can_corruptions(copy, small_world):
    root, _ = corrupt.dataroot(copy)
    scenes = sorted(p.name[:10] for p in (root / "can_bus").glob("*_pose.json"))
    assert len(scenes) == 2  # 3 scenes, one without CAN by design
    info = corrupt.can_out_of_order(copy, scenes[0])
    utime = [m["utime"] for m in json.loads((root / info["file"]).read_text())]
    assert any(b < a for a, b in zip(utime, utime[1:]))
    info = corrupt.can_empty(copy, scenes[1])
    assert json.loads((root / info["file"]).read_text()) == []
    info = corrupt.can_missing(copy, scenes[0])
    assert not (root / info["file"]).exists()
    assert set(corrupt.CORRUPTIONS) >= set(BLOB) | {"can_missing", "can_empty", "symlink_outside"}
