"""Corrupted COPIES of a generated world, for the bad-input tests.

`copy_world(src, dst)` copies the tables (and text/truth) and hard-links the blobs (falls back to a copy);
every corruption below then edits the copy only: a blob is always replaced by a NEW file (unlink first),
never written in place, so the hard-linked original stays intact. `world` arguments accept the world
folder (with `nuscenes/`) or the dataroot itself. Each function returns a small dict saying what changed
(`file` relative to the dataroot, `table`, `token`, `field`, plus specifics).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.constants import LIDAR

_BLOB_DIRS = ("samples", "sweeps")


def copy_world(src: Path | str, dst: Path | str) -> Path:
    """Copy a world (folder with nuscenes/, or a dataroot): blobs hard-linked (or copied), rest copied."""
    src, dst = Path(src), Path(dst)
    for path in sorted(src.rglob("*")):
        rel = path.relative_to(src)
        target = dst / rel
        if path.is_dir():
            target.mkdir(parents=True, exist_ok=True)
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        if any(part in _BLOB_DIRS for part in rel.parts):
            try:
                os.link(path, target)
                continue
            except OSError:
                pass
        shutil.copy2(path, target)
    return dst


def dataroot(world: Path | str) -> tuple[Path, str]:
    """(dataroot, version) of a world folder or dataroot."""
    world = Path(world)
    root = world / "nuscenes" if (world / "nuscenes").is_dir() else world
    versions = sorted(p.name for p in root.glob("v1.0-*") if p.is_dir())
    if not versions:
        raise FileNotFoundError(f"no v1.0-* table folder under {root}")
    return root, versions[0]


def load_table(world: Path | str, table: str) -> list[dict[str, Any]]:
    root, version = dataroot(world)
    return json.loads((root / version / f"{table}.json").read_text())


def save_table(world: Path | str, table: str, records: list[dict[str, Any]]) -> None:
    root, version = dataroot(world)
    _replace(root / version / f"{table}.json", json.dumps(records).encode())


def _replace(path: Path, data: bytes) -> None:
    """Write a NEW file at `path` (unlinking first so a hard-linked original is untouched)."""
    if path.is_symlink() or path.exists():
        path.unlink()
    path.write_bytes(data)


def keyframe_sd(world: Path | str, channel: str, sample_index: int = 0) -> dict[str, Any]:
    """The keyframe sample_data record of `channel` for the `sample_index`-th sample (table order)."""
    samples = load_table(world, "sample")
    sample_token = samples[sample_index]["token"]
    sensor = {s["token"]: s["channel"] for s in load_table(world, "sensor")}
    calib = {c["token"]: sensor[c["sensor_token"]] for c in load_table(world, "calibrated_sensor")}
    for sd in load_table(world, "sample_data"):
        if sd["sample_token"] == sample_token and sd["is_key_frame"] and calib[sd["calibrated_sensor_token"]] == channel:
            return sd
    raise KeyError(f"no {channel} keyframe for sample {sample_token}")


def _blob_change(world: Path | str, channel: str, sample_index: int, data: bytes | None, what: str) -> dict[str, Any]:
    root, _ = dataroot(world)
    sd = keyframe_sd(world, channel, sample_index)
    path = root / sd["filename"]
    if data is None:
        path.unlink()
    else:
        _replace(path, data)
    return {"corruption": what, "file": sd["filename"], "table": "sample_data", "token": sd["token"],
            "sample_token": sd["sample_token"], "channel": channel, "field": "filename"}


def _points(world: Path | str, sd: dict[str, Any]) -> np.ndarray:
    root, _ = dataroot(world)
    return np.fromfile(root / sd["filename"], dtype=np.float32).reshape(-1, 5)


# -- LiDAR blobs -------------------------------------------------------------------------------------------

def lidar_zero_bytes(world: Path | str, sample_index: int = 0) -> dict[str, Any]:
    return _blob_change(world, LIDAR, sample_index, b"", "lidar_zero_bytes")


def lidar_truncated(world: Path | str, sample_index: int = 0) -> dict[str, Any]:
    """Cut the file mid-point (length not a multiple of 20 bytes)."""
    root, _ = dataroot(world)
    data = (root / keyframe_sd(world, LIDAR, sample_index)["filename"]).read_bytes()
    return _blob_change(world, LIDAR, sample_index, data[: len(data) // 2 + 7], "lidar_truncated")


def lidar_nan(world: Path | str, sample_index: int = 0, rows: int = 5) -> dict[str, Any]:
    pts = _points(world, keyframe_sd(world, LIDAR, sample_index))
    pts[:rows, :3] = np.nan
    return {**_blob_change(world, LIDAR, sample_index, pts.tobytes(), "lidar_nan"), "rows": rows}


def lidar_far(world: Path | str, sample_index: int = 0, rows: int = 5) -> dict[str, Any]:
    """Move `rows` points beyond 1 km."""
    pts = _points(world, keyframe_sd(world, LIDAR, sample_index))
    pts[:rows, :3] = [1500.0, 1500.0, 0.0]
    return {**_blob_change(world, LIDAR, sample_index, pts.tobytes(), "lidar_far"), "rows": rows}


def lidar_missing(world: Path | str, sample_index: int = 0) -> dict[str, Any]:
    return _blob_change(world, LIDAR, sample_index, None, "lidar_missing")


# -- camera blobs ------------------------------------------------------------------------------------------

def jpeg_zero_bytes(world: Path | str, channel: str = "CAM_FRONT", sample_index: int = 0) -> dict[str, Any]:
    return _blob_change(world, channel, sample_index, b"", "jpeg_zero_bytes")


def jpeg_truncated(world: Path | str, channel: str = "CAM_FRONT", sample_index: int = 0) -> dict[str, Any]:
    root, _ = dataroot(world)
    data = (root / keyframe_sd(world, channel, sample_index)["filename"]).read_bytes()
    return _blob_change(world, channel, sample_index, data[: len(data) // 2], "jpeg_truncated")


def jpeg_not_jpeg(world: Path | str, channel: str = "CAM_FRONT", sample_index: int = 0) -> dict[str, Any]:
    return _blob_change(world, channel, sample_index, b"this is not a jpeg\n" * 64, "jpeg_not_jpeg")


def jpeg_wrong_size(world: Path | str, channel: str = "CAM_FRONT", sample_index: int = 0) -> dict[str, Any]:
    """A valid JPEG of half the width/height the table says."""
    import cv2

    root, _ = dataroot(world)
    sd = keyframe_sd(world, channel, sample_index)
    img = cv2.imread(str(root / sd["filename"]))
    small = cv2.resize(img, (max(sd["width"] // 2, 1), max(sd["height"] // 2, 1)))
    ok, buf = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 90])
    return {**_blob_change(world, channel, sample_index, buf.tobytes(), "jpeg_wrong_size"),
            "size": [small.shape[1], small.shape[0]]}


def jpeg_missing(world: Path | str, channel: str = "CAM_FRONT", sample_index: int = 0) -> dict[str, Any]:
    return _blob_change(world, channel, sample_index, None, "jpeg_missing")


# -- tables ------------------------------------------------------------------------------------------------

def table_missing(world: Path | str, table: str = "sample_annotation") -> dict[str, Any]:
    root, version = dataroot(world)
    (root / version / f"{table}.json").unlink()
    return {"corruption": "table_missing", "file": f"{version}/{table}.json", "table": table}


def dangling_token(world: Path | str, table: str = "sample_data", field: str = "ego_pose_token",
                   index: int = 0) -> dict[str, Any]:
    recs = load_table(world, table)
    recs[index][field] = "f" * 32
    save_table(world, table, recs)
    return {"corruption": "dangling_token", "table": table, "token": recs[index]["token"], "field": field,
            "value": "f" * 32}


def duplicate_tokens(world: Path | str, table: str = "sample", index: int = 1) -> dict[str, Any]:
    """Give record `index` the token of record `index - 1` (both kept)."""
    recs = load_table(world, table)
    old = recs[index]["token"]
    recs[index]["token"] = recs[index - 1]["token"]
    save_table(world, table, recs)
    return {"corruption": "duplicate_tokens", "table": table, "token": recs[index]["token"], "field": "token",
            "replaced": old}


def float_second_timestamps(world: Path | str, table: str = "sample_data") -> dict[str, Any]:
    """Every timestamp of `table` as float seconds (loads fine, silently wrong)."""
    recs = load_table(world, table)
    for r in recs:
        r["timestamp"] = r["timestamp"] / 1e6
    save_table(world, table, recs)
    return {"corruption": "float_second_timestamps", "table": table, "field": "timestamp", "count": len(recs)}


def _scene_samples(world: Path | str) -> tuple[list[dict[str, Any]], dict[str, list[int]]]:
    samples = load_table(world, "sample")
    by_scene: dict[str, list[int]] = {}
    for i, s in enumerate(samples):
        by_scene.setdefault(s["scene_token"], []).append(i)
    return samples, by_scene


def next_chain_loop(world: Path | str) -> dict[str, Any]:
    """The last sample of the first scene points `next` back to the scene's first sample."""
    samples, by_scene = _scene_samples(world)
    idx = next(iter(by_scene.values()))
    samples[idx[-1]]["next"] = samples[idx[0]]["token"]
    save_table(world, "sample", samples)
    return {"corruption": "next_chain_loop", "table": "sample", "token": samples[idx[-1]]["token"], "field": "next"}


def next_scene_jump(world: Path | str) -> dict[str, Any]:
    """A mid sample of the first scene points `next` into the second scene."""
    samples, by_scene = _scene_samples(world)
    first, second = list(by_scene.values())[:2]
    k = first[len(first) // 2]
    samples[k]["next"] = samples[second[1 if len(second) > 1 else 0]]["token"]
    save_table(world, "sample", samples)
    return {"corruption": "next_scene_jump", "table": "sample", "token": samples[k]["token"], "field": "next"}


def non_unit_quaternion(world: Path | str, index: int = 0, scale: float = 1.5) -> dict[str, Any]:
    recs = load_table(world, "ego_pose")
    recs[index]["rotation"] = [v * scale for v in recs[index]["rotation"]]
    save_table(world, "ego_pose", recs)
    return {"corruption": "non_unit_quaternion", "table": "ego_pose", "token": recs[index]["token"],
            "field": "rotation"}


def zero_quaternion(world: Path | str, index: int = 0) -> dict[str, Any]:
    recs = load_table(world, "calibrated_sensor")
    recs[index]["rotation"] = [0.0, 0.0, 0.0, 0.0]
    save_table(world, "calibrated_sensor", recs)
    return {"corruption": "zero_quaternion", "table": "calibrated_sensor", "token": recs[index]["token"],
            "field": "rotation"}


def _unkey(world: Path | str, channel: str, sample_index: int, what: str) -> dict[str, Any]:
    sd = keyframe_sd(world, channel, sample_index)
    recs = load_table(world, "sample_data")
    for r in recs:
        if r["token"] == sd["token"]:
            r["is_key_frame"] = False
    save_table(world, "sample_data", recs)
    return {"corruption": what, "table": "sample_data", "token": sd["token"], "sample_token": sd["sample_token"],
            "channel": channel, "field": "is_key_frame"}


def sample_missing_camera(world: Path | str, channel: str = "CAM_BACK", sample_index: int = 0) -> dict[str, Any]:
    """The sample no longer has a keyframe of `channel` (its record becomes a non-key sweep)."""
    return _unkey(world, channel, sample_index, "sample_missing_camera")


def sample_missing_lidar(world: Path | str, sample_index: int = 0) -> dict[str, Any]:
    return _unkey(world, LIDAR, sample_index, "sample_missing_lidar")


def filename_escape(world: Path | str, channel: str = "CAM_FRONT", sample_index: int = 0,
                    value: str = "../../etc/passwd") -> dict[str, Any]:
    sd = keyframe_sd(world, channel, sample_index)
    recs = load_table(world, "sample_data")
    for r in recs:
        if r["token"] == sd["token"]:
            r["filename"] = value
    save_table(world, "sample_data", recs)
    return {"corruption": "filename_escape", "table": "sample_data", "token": sd["token"],
            "sample_token": sd["sample_token"], "field": "filename", "value": value}


def symlink_outside(world: Path | str, channel: str = "CAM_FRONT", sample_index: int = 0) -> dict[str, Any]:
    """Replace a blob by a symlink to a (valid) copy of it OUTSIDE the dataroot."""
    root, _ = dataroot(world)
    sd = keyframe_sd(world, channel, sample_index)
    path = root / sd["filename"]
    outside = root.parent / f"outside_{path.name}"
    outside.write_bytes(path.read_bytes())
    path.unlink()
    path.symlink_to(outside.resolve())
    return {"corruption": "symlink_outside", "file": sd["filename"], "table": "sample_data", "token": sd["token"],
            "sample_token": sd["sample_token"], "channel": channel, "field": "filename", "target": str(outside)}


# -- CAN bus -----------------------------------------------------------------------------------------------

def _can_scene(world: Path | str, scene: str | None) -> tuple[Path, str]:
    root, _ = dataroot(world)
    if scene is None:
        scene = sorted(p.name[: -len("_pose.json")] for p in (root / "can_bus").glob("*_pose.json"))[0]
    return root / "can_bus" / f"{scene}_pose.json", scene


def can_missing(world: Path | str, scene: str | None = None) -> dict[str, Any]:
    """Remove a scene's CAN pose and meta files."""
    path, scene = _can_scene(world, scene)
    path.unlink()
    meta = path.with_name(f"{scene}_meta.json")
    if meta.exists():
        meta.unlink()
    return {"corruption": "can_missing", "file": f"can_bus/{path.name}", "scene": scene}


def can_out_of_order(world: Path | str, scene: str | None = None) -> dict[str, Any]:
    """Swap two messages in the middle (utime no longer increasing)."""
    path, scene = _can_scene(world, scene)
    msgs = json.loads(path.read_text())
    k = len(msgs) // 2
    msgs[k], msgs[k + 1] = msgs[k + 1], msgs[k]
    _replace(path, json.dumps(msgs).encode())
    return {"corruption": "can_out_of_order", "file": f"can_bus/{path.name}", "scene": scene, "field": "utime",
            "index": k}


def can_empty(world: Path | str, scene: str | None = None) -> dict[str, Any]:
    path, scene = _can_scene(world, scene)
    _replace(path, b"[]")
    return {"corruption": "can_empty", "file": f"can_bus/{path.name}", "scene": scene}


#: name -> function, for parametrised bad-input tests.
CORRUPTIONS = {f.__name__: f for f in (
    lidar_zero_bytes, lidar_truncated, lidar_nan, lidar_far, lidar_missing,
    jpeg_zero_bytes, jpeg_truncated, jpeg_not_jpeg, jpeg_wrong_size, jpeg_missing,
    table_missing, dangling_token, duplicate_tokens, float_second_timestamps, next_chain_loop, next_scene_jump,
    non_unit_quaternion, zero_quaternion, sample_missing_camera, sample_missing_lidar, filename_escape,
    symlink_outside, can_missing, can_out_of_order, can_empty,
)}
