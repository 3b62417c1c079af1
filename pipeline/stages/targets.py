"""Stage `targets`: LIDAR_TOP points -> filtered ray targets, once per LiDAR sample_data.

Per partition (a group of scenes) one dask task writes under `targets/<pid>/`:
- `points.bin`: packed records (x, y, z float32, intensity uint8, ring uint8) = 14 bytes/point,
  little-endian, frame after frame (read with one positioned read per frame: random access, memory bounded);
- `index.json`: {frames: {sd_token: {start, count, own, sweeps, raw, ...}}, quarantined: {sd_token: reason},
  future_frame, config}; with TargetsConfig.sweeps > 0 a keyframe's entry is the aggregate whose first
  `own` points are the frame's own sweep (the pre-training set reads those: `points(t, current_only=True)`);
- `pretrain.json` + `pretrain.npz` (TargetsConfig.pretrain): one entry per CAM_FRONT sweep.
Schema: schemas/targets.json.

Points stay in their frame's own LiDAR coordinates. Rays: origin 0, depth = |p|, dir = p / depth
(`pipeline.geometry.rays_from_points`), recovered at load time. With `future_frame="frame0"` the
stored points are unchanged: consumers map frame k with the poses stage's `lidar0_from_lidark`
(`TargetsReader.future_frame` says which; the loader applies it).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from pipeline import geometry as geo
from pipeline.configs import TargetsConfig
from pipeline.constants import CAMERAS, LIDAR
from pipeline.errors import DataError, Quarantine
from pipeline.files import atomic_path, atomic_write_json, resolve_inside
from pipeline.lidar_io import Points, load_points
from pipeline.schema import check_compatible
from pipeline.runner import BuildContext, Partition, PartResult, Stage, output_entry
from pipeline.stages.poses import camera_calibration, global_from_sensor, scene_work, write_npz

log = logging.getLogger(__name__)

POINT_DTYPE = np.dtype([("xyz", "<f4", (3,)), ("intensity", "u1"), ("ring", "u1")])
assert POINT_DTYPE.itemsize == 14
FUTURE_FRAMES = ("own", "frame0")
SCHEMA_VERSION = "1.0.0"    # schemas/targets.json


# ---------------------------------------------------------------- per-frame computation
def _load(dataroot: Path, rec: dict[str, Any], config: TargetsConfig) -> Points:
    path = resolve_inside(dataroot, rec["path"], table="sample_data", record=rec["sd_token"], field="filename")
    return load_points(path, sd_token=rec["sd_token"], max_abs_coord=config.max_abs_coord)


def filter_points(pts: Points, config: TargetsConfig) -> Points:
    """ROI (strict), ego-body removal, optional range cap, in the points' own LiDAR frame."""
    return pts.select(geo.target_mask(pts.xyz, config.roi, config.ego_box, config.max_range))


def frame_targets(dataroot: Path, lidar: dict[str, Any], prev_sweeps: list[dict[str, Any]],
                  config: TargetsConfig) -> tuple[Points, int, int]:
    """Filtered points of one LiDAR frame (+ `config.sweeps` previous sweeps motion-compensated into
    its LiDAR frame via global, ego-removed in their own frame first). Returns (points, raw count,
    own count): the frame's own filtered points come first (filters are per point)."""
    own = _load(dataroot, lidar, config)
    raw = len(own)
    parts = [own]
    if config.sweeps > 0:
        g_key = global_from_sensor(lidar)
        for rec in prev_sweeps[:config.sweeps]:
            sw = _load(dataroot, rec, config)
            raw += len(sw)
            sw = sw.select(~geo.ego_mask(sw.xyz, config.ego_box))
            key_from_sweep = geo.a_from_b_via_global(g_key, global_from_sensor(rec))
            parts.append(Points(geo.apply(key_from_sweep, sw.xyz), sw.intensity, sw.ring))
    own_kept = int(geo.target_mask(own.xyz, config.roi, config.ego_box, config.max_range).sum())
    return filter_points(Points.concat(parts), config), raw, own_kept


# ---------------------------------------------------------------- pre-training (12 Hz) set
def _nearest(ts: np.ndarray, t: int) -> int:
    i = int(np.searchsorted(ts, t))
    if i == 0:
        return 0
    if i == len(ts):
        return len(ts) - 1
    return i if ts[i] - t < t - ts[i - 1] else i - 1


def pretrain_entries(sweep_rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per CAM_FRONT sample_data of each scene: the 6 cameras nearest in time (HERMES order),
    the nearest LIDAR_TOP sample_data, and the calibration relative to that LiDAR sweep."""
    by_scene: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for r in sweep_rows:
        by_scene.setdefault(r["scene_name"], {}).setdefault(r["channel"], []).append(r)
    out = []
    for scene in sorted(by_scene):
        chans = {c: sorted(rs, key=lambda r: r["timestamp"]) for c, rs in by_scene[scene].items()}
        if any(c not in chans for c in (*CAMERAS, LIDAR)):
            log.warning("scene %s lacks a channel for the pre-training set; skipped", scene)
            continue
        stamps = {c: np.array([r["timestamp"] for r in rs], dtype=np.int64) for c, rs in chans.items()}
        for front in chans["CAM_FRONT"]:
            t = int(front["timestamp"])
            cams = [chans[c][_nearest(stamps[c], t)] for c in CAMERAS]
            lidar = chans[LIDAR][_nearest(stamps[LIDAR], t)]
            calib = camera_calibration(lidar, cams)
            out.append({"key": front["sd_token"], "scene_name": scene, "timestamp": t,
                        "lidar_sd_token": lidar["sd_token"], "lidar": lidar,
                        "cams": [{"channel": c, "sd_token": r["sd_token"], "path": r["path"],
                                  "timestamp": int(r["timestamp"])} for c, r in zip(CAMERAS, cams)],
                        "cam_intrinsic": calib["cam_intrinsic"], "lidar2cam": calib["lidar2cam"],
                        "lidar2img": calib["lidar2img"]})
    return out


# ---------------------------------------------------------------- writing
class PointWriter:
    """Appends frames to an open `points.bin`, keeps their index and the sha256 of the bytes written."""

    def __init__(self, f: BinaryIO) -> None:
        self.f = f
        self.n = 0
        self.frames: dict[str, dict[str, Any]] = {}
        self.hash = hashlib.sha256()

    def add(self, token: str, pts: Points, **meta: Any) -> None:
        rec = np.empty(len(pts), dtype=POINT_DTYPE)
        rec["xyz"], rec["intensity"], rec["ring"] = pts.xyz, pts.intensity, pts.ring
        data = rec.view(np.uint8)
        self.f.write(data)
        self.hash.update(data)
        self.frames[token] = {"start": self.n, "count": len(pts), **meta}
        self.n += len(pts)


def build_partition(dataroot: Path, keyframes: list[dict[str, Any]], sweep_rows: list[dict[str, Any]],
                    config: TargetsConfig, quarantine: Quarantine, out_dir: Path) -> dict[str, Any]:
    """Compute and write one partition's outputs; return counts (in = out + quarantined LiDAR frames)."""
    if config.future_frame not in FUTURE_FRAMES:
        raise ValueError(f"unknown future_frame {config.future_frame!r}; choose one of {FUTURE_FRAMES}")
    entries = pretrain_entries(sweep_rows) if config.pretrain else []
    extra = {e["lidar_sd_token"]: e["lidar"] for e in entries}
    key_tokens = {k["lidar"]["sd_token"] for k in keyframes}
    counts = {"in": 0, "out": 0, "quarantined": 0, "points_raw": 0, "points_kept": 0, "keyframe_frames": 0,
              "sweep_frames": 0, "pretrain_frames": 0}
    quarantined: dict[str, str] = {}
    with atomic_path(out_dir / "points.bin") as tmp, open(tmp, "wb") as f:
        w = PointWriter(f)
        for k in keyframes:
            lidar = k["lidar"]
            _one(w, counts, quarantined, quarantine, dataroot, lidar, k.get("lidar_sweeps") or [], config,
                 kind="keyframe", scene_name=k["scene_name"])
        for token, lidar in extra.items():
            if token not in key_tokens:
                _one(w, counts, quarantined, quarantine, dataroot, lidar, [], config.replace(sweeps=0),
                     kind="sweep", scene_name=lidar["scene_name"])
        f.flush()
    pre = [e for e in entries if e["lidar_sd_token"] not in quarantined]
    counts["pretrain_frames"] = len(pre)
    counts["pretrain_dropped"] = len(entries) - len(pre)
    _write_pretrain(out_dir, pre)
    atomic_write_json(out_dir / "index.json", {
        "schema_version": SCHEMA_VERSION, "frames": w.frames, "quarantined": quarantined,
        "future_frame": config.future_frame, "point_bytes": POINT_DTYPE.itemsize, "config": config.to_dict(),
        "counts": counts})
    counts["points_sha256"] = w.hash.hexdigest()
    return counts


def _one(w: PointWriter, counts: dict[str, int], quarantined: dict[str, str], quarantine: Quarantine,
         dataroot: Path, lidar: dict[str, Any], prev: list[dict[str, Any]], config: TargetsConfig, *,
         kind: str, scene_name: str) -> None:
    counts["in"] += 1
    try:
        pts, raw, own = frame_targets(dataroot, lidar, prev, config)
    except DataError as err:
        quarantine.handle(err, lidar["sd_token"])
        quarantined[lidar["sd_token"]] = err.reason
        counts["quarantined"] += 1
        return
    w.add(lidar["sd_token"], pts, timestamp=int(lidar["timestamp"]), scene_name=scene_name, kind=kind, raw=raw,
          own=own, sweeps=min(config.sweeps, len(prev)))
    counts["out"] += 1
    counts[f"{kind}_frames"] += 1
    counts["points_raw"] += raw
    counts["points_kept"] += len(pts)


def _write_pretrain(out_dir: Path, entries: list[dict[str, Any]]) -> None:
    meta = [{k: e[k] for k in ("key", "scene_name", "timestamp", "lidar_sd_token", "cams")} for e in entries]
    arrays = {name: (np.stack([e[name] for e in entries]) if entries else np.zeros((0, 6) + shape))
              for name, shape in (("cam_intrinsic", (3, 3)), ("lidar2cam", (4, 4)), ("lidar2img", (4, 4)))}
    write_npz(out_dir / "pretrain.npz", arrays)
    atomic_write_json(out_dir / "pretrain.json", {"frames": meta})


# ---------------------------------------------------------------- reading
class TargetsReader:
    """Random access to one partition's ray targets (one positioned read per frame; reads only what is asked for)."""

    def __init__(self, ctx: BuildContext | Path | str, partition_id: str) -> None:
        base = ctx.stage_dir("targets") if isinstance(ctx, BuildContext) else Path(ctx)
        self.dir = base / partition_id
        self._index = json.loads((self.dir / "index.json").read_text())
        check_compatible(self._index.get("schema_version", "0.0.0"), "targets")

    @property
    def future_frame(self) -> str:
        """"own" (every frame in its own LiDAR frame) or "frame0" (consumers map frame k with the
        poses stage's `lidar0_from_lidark`); the stored points are always own-frame."""
        return self._index["future_frame"]

    def frames(self) -> list[str]:
        """LiDAR sample_data tokens stored (keyframes and pre-training sweeps)."""
        return list(self._index["frames"])

    def quarantined(self) -> set[str]:
        """LiDAR sample_data tokens whose blob was bad (their keyframes must be left out)."""
        return set(self._index["quarantined"])

    def points(self, lidar_sd_token: str, current_only: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(xyz float32 (N, 3), intensity uint8 (N,), ring uint8 (N,)) in the frame's own LiDAR frame.
        `current_only`: the keyframe's own sweep even when targets aggregate previous sweeps."""
        entry = self._index["frames"].get(lidar_sd_token)
        if entry is None:
            reason = self._index["quarantined"].get(lidar_sd_token)
            raise KeyError(f"LiDAR frame {lidar_sd_token} not in partition {self.dir.name}"
                           + (f" (quarantined: {reason})" if reason else ""))
        count = entry["own"] if current_only else entry["count"]
        rec = self._read_records(int(entry["start"]), int(count))
        return (np.ascontiguousarray(rec["xyz"]), np.ascontiguousarray(rec["intensity"]),
                np.ascontiguousarray(rec["ring"]))

    def _read_records(self, start: int, count: int) -> np.ndarray:
        """`count` records from record `start`, read with one pread into a fresh array (no memory-map
        page faults, one copy instead of the memory map's copy-out)."""
        rec = np.empty(count, dtype=POINT_DTYPE)
        if count == 0:
            return rec
        want = count * POINT_DTYPE.itemsize
        view = memoryview(rec.view(np.uint8))
        fd = os.open(self.dir / "points.bin", os.O_RDONLY)
        try:
            got = os.preadv(fd, [view], start * POINT_DTYPE.itemsize)
        finally:
            os.close(fd)
        if got != want:
            raise DataError("targets points.bin shorter than its index", file=self.dir / "points.bin",
                            detail=f"{got} of {want} bytes at record {start}")
        return rec

    def rays(self, lidar_sd_token: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(origin (3,), direction (N, 3), depth (N,)) float64 of the stored points."""
        return geo.rays_from_points(self.points(lidar_sd_token)[0])

    def pretrain_frames(self) -> list[dict[str, Any]]:
        """One dict per CAM_FRONT sweep (see ARCHITECTURE.md) with its calibration arrays."""
        meta = json.loads((self.dir / "pretrain.json").read_text())["frames"]
        with np.load(self.dir / "pretrain.npz", allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        return [{**m, **{k: arrays[k][i] for k in arrays}} for i, m in enumerate(meta)]


# ---------------------------------------------------------------- the stage
class TargetsStage(Stage):
    name = "targets"
    deps = ("index",)
    config_cls = TargetsConfig

    def partitions(self, ctx: BuildContext, config: TargetsConfig) -> list[Partition]:
        return scene_work(ctx)

    def run(self, ctx: BuildContext, config: TargetsConfig, part: Partition, quarantine: Quarantine) -> PartResult:
        from pipeline.stages.index import keyframe_rows, read_index

        keyframes = keyframe_rows(ctx, part.id)
        sweeps = read_index(ctx, "sweeps", partition=part.id).to_pylist() if config.pretrain else []
        out_dir = ctx.stage_dir(self.name) / part.id
        counts = build_partition(Path(ctx.nuscenes), keyframes, sweeps, config, quarantine, out_dir)
        root = ctx.stage_dir(self.name)
        points_sha = counts.pop("points_sha256")       # hashed while written: points.bin is not read back
        outputs = dict([output_entry(root, out_dir / "points.bin", sha256=points_sha)]
                       + [output_entry(root, out_dir / n) for n in ("index.json", "pretrain.json", "pretrain.npz")])
        return PartResult(counts=counts, outputs=outputs)

    def finalize(self, ctx: BuildContext, config: TargetsConfig, results: dict[str, dict[str, Any]]) -> dict[str, Any]:
        tot: dict[str, int] = {}
        for m in results.values():
            for k, v in m["counts"].items():
                tot[k] = tot.get(k, 0) + int(v)
        kept = tot.get("points_kept", 0)
        return {"lidar_frames": tot.get("out", 0), "quarantined": tot.get("quarantined", 0),
                "pretrain_frames": tot.get("pretrain_frames", 0), "points_kept": kept,
                "bytes_per_point": 14, "points_bytes": kept * 14, "future_frame": config.future_frame}

