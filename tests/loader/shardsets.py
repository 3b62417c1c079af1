"""Small, real shard sets for the loader tests: members from `pipeline.shards.format.encode_keyframe`
(tiny images, a few hundred points), tars from webdataset.TarWriter, and an index.json with counts,
sizes and sha256 — so split, resume, HTTP and corruption tests need no build."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from pipeline.constants import CAMERAS
from pipeline.files import sha256_file

COUNTS: tuple[int, ...] = (3, 11, 5, 8, 4, 9, 6)   # uneven on purpose: 46 samples in 7 shards
IMAGE_WH = (16, 8)


def token(shard: int, i: int) -> str:
    return f"s{shard:02d}k{i:03d}"


def _jpeg(value: int) -> bytes:
    import cv2

    img = np.full((IMAGE_WH[1], IMAGE_WH[0], 3), value, np.uint8)
    img[:, :, 0] = 255 - value      # B differs from R: a BGR/RGB swap is visible
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    return buf.tobytes()


def _frames(tok: str, n_valid: int) -> list[dict[str, Any]]:
    frames = []
    for k in range(4):
        src = min(k, n_valid - 1)
        t = np.eye(4)
        t[0, 3] = 2.0 * src
        frames.append({"token": f"{tok}f{src}", "timestamp": 1_000_000 + 500_000 * src, "valid": k < n_valid,
                       "src": src, "lidar_sd_token": f"{tok}l{src}", "ego2global": t, "lidar2ego": np.eye(4),
                       "lidar0_from_lidark": t, "can_bus": np.arange(18, dtype=np.float64) + src})
    return frames


def keyframe_members(shard: int, i: int, *, captioned: bool) -> dict[str, bytes]:
    from pipeline.shards.format import encode_keyframe

    tok = token(shard, i)
    rng = np.random.default_rng([shard, i])
    n_valid = 4 if i % 3 else 2                         # every third keyframe holds its last frame
    frames = _frames(tok, n_valid)
    points = {}
    for f in frames[:n_valid]:
        n = int(rng.integers(20, 120))
        xyz = rng.uniform(-40, 40, size=(n, 3)).astype(np.float32)
        points[f["lidar_sd_token"]] = (xyz, rng.integers(0, 255, n).astype(np.uint8),
                                       rng.integers(0, 32, n).astype(np.uint8))
    k = np.array([[10.0, 0, 8], [0, 10.0, 4], [0, 0, 1]])
    calib = {"cam_intrinsic": np.stack([k] * 6), "cam2img": np.stack([k] * 6),
             "lidar2cam": np.stack([np.eye(4)] * 6), "lidar2img": np.stack([np.eye(4)] * 6),
             "lidar2ego": np.eye(4), "ego2global": np.eye(4)}
    pose = {"frames": frames, "calib": calib, "can_available": True, "all_futures_valid": n_valid == 4,
            "plan": {"waypoints": rng.normal(size=(6, 3)), "mask": np.ones(6, bool), "command": 2}}
    records = [
        {"sample_token": tok, "source": "omnidrive", "kind": "description", "position": 0, "question": "",
         "answer": f"A road scene {tok}.", "view": "", "meta": {}, "file": "desc.json"},
        {"sample_token": tok, "source": "omnidrive", "kind": "action", "position": 1, "question": "",
         "answer": "Keep going straight.", "view": "", "meta": {}, "file": "desc.json"},
    ]
    masked = []
    if captioned:
        masked = [{"masked_cam": m, "question": "Describe the current driving scene in detail.",
                   "answer": f"caption {tok} without {m}", "views": [c for j, c in enumerate(CAMERAS) if j != m]}
                  for m in range(-1, 6)]
    meta = {"token": tok, "scene_name": f"scene-{shard:04d}", "scene_token": f"sc{shard}", "split": "train",
            "timestamp": 1_000_000, "frame_idx": i, "location": "boston-seaport", "cams": list(CAMERAS),
            "image_size": [list(IMAGE_WH)] * 6}
    images = [_jpeg(40 * (j + 1)) for j in range(6)]
    return encode_keyframe(meta=meta, images=images, pose=pose, points=points, records=records, masked=masked)


def write_tar(path: Path, samples: Sequence[tuple[str, dict[str, bytes]]]) -> None:
    import webdataset as wds

    with wds.TarWriter(str(path)) as sink:
        for key, members in samples:
            sink.write({"__key__": key, **members})


def write_index(directory: Path, names: Sequence[str], counts: Sequence[int], *,
                schema_version: str = "1.0.0", set_name: str = "keyframes") -> Path:
    shardlist = [{"url": n, "nsamples": int(c), "size": (directory / n).stat().st_size,
                  "sha256": sha256_file(directory / n)} for n, c in zip(names, counts)]
    body = {"shardlist": shardlist, "schema_version": schema_version, "config_hash": "test", "set": set_name,
            "split": "train"}
    path = directory / "index.json"
    path.write_text(json.dumps(body, indent=1))
    return path


def write_shard_set(directory: Path, counts: Sequence[int] = COUNTS) -> Path:
    """Write len(counts) keyframe shards (shard s has counts[s] samples; even samples are captioned)."""
    directory.mkdir(parents=True, exist_ok=True)
    names = []
    for s, n in enumerate(counts):
        name = f"keyframes-{s:06d}.tar"
        write_tar(directory / name, [(token(s, i), keyframe_members(s, i, captioned=i % 2 == 0)) for i in range(n)])
        names.append(name)
    return write_index(directory, names, counts)


def all_tokens(counts: Sequence[int] = COUNTS) -> list[str]:
    return [token(s, i) for s, n in enumerate(counts) for i in range(n)]



def write_sweep_set(directory: Path, counts: Sequence[int] = (4, 3)) -> Path:
    """A small 12 Hz pre-training set (encode_sweep: one LiDAR frame per sample)."""
    from pipeline.shards.format import encode_sweep

    directory.mkdir(parents=True, exist_ok=True)
    k = np.array([[10.0, 0, 8], [0, 10.0, 4], [0, 0, 1]])
    calib = {"cam_intrinsic": np.stack([k] * 6), "cam2img": np.stack([k] * 6),
             "lidar2cam": np.stack([np.eye(4)] * 6), "lidar2img": np.stack([np.eye(4)] * 6),
             "lidar2ego": np.eye(4), "ego2global": np.eye(4)}
    names = []
    for s, n in enumerate(counts):
        samples = []
        for i in range(n):
            rng = np.random.default_rng([s, i, 7])
            xyz = rng.uniform(-30, 30, size=(50 + i, 3)).astype(np.float32)
            meta = {"token": f"sw{s}x{i}", "scene_name": "scene-0001", "timestamp": 2_000_000 + i,
                    "lidar_sd_token": f"sw{s}l{i}", "cams": list(CAMERAS), "image_size": [list(IMAGE_WH)] * 6}
            members = encode_sweep(meta=meta, images=[_jpeg(40 * (j + 1)) for j in range(6)], calib=calib,
                                   points=(xyz, np.zeros(len(xyz), np.uint8), np.ones(len(xyz), np.uint8)))
            samples.append((f"sw{s}x{i}", members))
        name = f"sweeps-{s:06d}.tar"
        write_tar(directory / name, samples)
        names.append(name)
    return write_index(directory, names, counts, set_name="sweeps")
