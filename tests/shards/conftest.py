"""Shard-test helpers: samples built directly (real opencv JPEGs, numpy arrays) and a written shard set."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.shards.format import encode_keyframe, encode_sweep
from pipeline.shards.writer import index_dict, write_index, write_shard

W, H = 64, 36


def jpeg(seed: int, size: tuple[int, int] = (W, H)) -> bytes:
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 255, size=(size[1], size[0], 3), dtype=np.uint8)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return buf.tobytes()


def token(i: int) -> str:
    return hashlib.md5(f"tok{i}".encode()).hexdigest()


def calib(seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    K = np.tile(np.array([[50.0, 0, W / 2], [0, 50.0, H / 2], [0, 0, 1]]), (6, 1, 1))
    l2c = np.tile(np.eye(4), (6, 1, 1))
    l2c[:, :3, 3] = rng.normal(size=(6, 3))
    pad = np.tile(np.eye(4), (6, 1, 1))
    pad[:, :3, :3] = K
    return {"cams": [], "cam_intrinsic": K, "cam2img": K, "lidar2cam": l2c, "lidar2img": pad @ l2c,
            "lidar2ego": np.eye(4), "ego2global": np.eye(4)}


def pose(i: int, valid: tuple[bool, ...] = (True, True, True, False)) -> dict:
    frames, last = [], 0
    for k, v in enumerate(valid):
        last = k if v else last
        src_tok = f"lidar{i}x{last}"
        frames.append({"token": token(100 * i + last), "timestamp": 1_000_000 * k, "valid": v, "src": last,
                       "lidar_sd_token": src_tok, "ego2global": np.eye(4), "lidar2ego": np.eye(4),
                       "lidar0_from_lidark": np.eye(4), "can_bus": np.full(18, float(k))})
    return {"frames": frames, "calib": calib(i),
            "plan": {"waypoints": np.arange(18.0).reshape(6, 3), "mask": np.ones(6, bool), "command": 2},
            "can_available": True, "all_futures_valid": all(valid)}


def points(seed: int, n: int = 50) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return (rng.normal(scale=10, size=(n, 3)).astype(np.float32), rng.integers(0, 255, n).astype(np.uint8),
            rng.integers(0, 32, n).astype(np.uint8))


def keyframe_members(i: int, images: list[bytes] | None = None) -> dict[str, bytes]:
    p = pose(i)
    pts = {f["lidar_sd_token"]: points(1000 * i + f["src"], 40 + f["src"]) for f in p["frames"]}
    meta = {"token": token(i), "scene_name": f"scene-{i % 2:04d}", "scene_token": "s" * 32, "split": "mini_train",
            "timestamp": 1_000 + i, "frame_idx": i, "location": "boston-seaport",
            "cams": ["CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT",
                     "CAM_BACK_RIGHT"], "image_size": [[W, H]] * 6}
    records = [{"sample_token": token(i), "source": "omnidrive", "kind": "description", "position": 0,
                "question": "", "answer": f"caption {i}", "view": "", "meta": {}, "file": "desc/x.json"}]
    masked = [{"masked_cam": k, "question": "q", "answer": "a", "views": []} for k in range(-1, 6)]
    return encode_keyframe(meta=meta, images=images or [jpeg(10 * i + c) for c in range(6)], pose=p,
                           points=pts, records=records, masked=masked)


def sweep_members(i: int) -> dict[str, bytes]:
    meta = {"token": token(500 + i), "scene_name": "scene-0001", "split": "mini_train", "timestamp": i,
            "cams": [], "image_size": [[W, H]] * 6, "lidar_sd_token": "l" * 32, "cam_tokens": ["c" * 32] * 6}
    return encode_sweep(meta=meta, images=[jpeg(7 * i + c) for c in range(6)], calib=calib(i), points=points(i))


def write_set(set_dir: Path, set_name: str = "keyframes", per_shard: tuple[int, ...] = (3, 2)) -> dict:
    """Write shards of constructed samples plus index.json; returns the index body."""
    infos, i = [], 0
    make = keyframe_members if set_name == "keyframes" else sweep_members
    for s, n in enumerate(per_shard):
        samples = []
        for _ in range(n):
            m = make(i)
            samples.append((json.loads(m["meta.json"])["token"], m))
            i += 1
        infos.append(write_shard(set_dir / f"{set_name}-{s:06d}.tar", samples))
    body = index_dict(set_name, "mini_train", infos, config_hash="c0ffee")
    write_index(set_dir, body)
    return body


@pytest.fixture()
def shard_set(tmp_path: Path) -> Path:
    set_dir = tmp_path / "keyframes"
    write_set(set_dir)
    return set_dir
