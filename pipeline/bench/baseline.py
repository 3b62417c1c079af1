"""The baseline: a straightforward single-process nuscenes-devkit script, the way it is written today.

For every keyframe of the split: `LidarPointCloud.from_file`, the same ROI (strict) and ego-box
(inclusive, no z test) filter as the pipeline's targets stage, then one tar sample holding the six
camera JPEG bytes and the kept points (`points.npy`: (N, 4) float32 x, y, z, intensity; the devkit
drops the ring column). Run as its own process so its CPU, RSS and I/O are its alone:

    python -m pipeline.bench.baseline --dataroot D --version V --split S --out baseline.tar

It prints one JSON line with its timings (phases), counts and resource usage. This module imports
the devkit on purpose (it IS the devkit baseline); it is never imported by the pipeline itself.
`compare_with_targets` checks the tar against the pipeline's `TargetsReader(...).points`.
"""

from __future__ import annotations

import argparse
import io
import json
import logging
import resource
import sys
import tarfile
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

log = logging.getLogger(__name__)

CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")


def keep_mask(points: np.ndarray, roi: Sequence[float], ego_box: Sequence[float]) -> np.ndarray:
    """(4, N) devkit points -> (N,) bool: strict ROI and outside the ego box (x lateral, y forward)."""
    x, y, z = points[0], points[1], points[2]
    inside = (x > roi[0]) & (x < roi[3]) & (y > roi[1]) & (y < roi[4]) & (z > roi[2]) & (z < roi[5])
    ego = (x >= ego_box[0]) & (x <= ego_box[2]) & (y >= ego_box[1]) & (y <= ego_box[3])
    return inside & ~ego


def _add(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size = len(data)
    info.mtime = 0
    tar.addfile(info, io.BytesIO(data))


def run_baseline(dataroot: str, version: str, split: str, out: Path, roi: Sequence[float],
                 ego_box: Sequence[float]) -> dict[str, Any]:
    """Write `out` (one tar) for every keyframe of `split`; return timings and counts."""
    from nuscenes.nuscenes import NuScenes
    from nuscenes.utils.data_classes import LidarPointCloud
    from nuscenes.utils.splits import create_splits_scenes

    t0, c0 = time.perf_counter(), time.process_time()
    nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
    t_load = time.perf_counter() - t0
    scenes = set(create_splits_scenes()[split])
    samples: dict[str, dict[str, Any]] = {}
    t1 = time.perf_counter()
    with open(out, "wb") as f, tarfile.open(fileobj=f, mode="w") as tar:
        for scene in nusc.scene:
            if scene["name"] not in scenes:
                continue
            token = scene["first_sample_token"]
            while token:
                sample = nusc.get("sample", token)
                lidar_token = sample["data"]["LIDAR_TOP"]
                pc = LidarPointCloud.from_file(nusc.get_sample_data_path(lidar_token))
                pts = pc.points[:, keep_mask(pc.points, roi, ego_box)]
                for cam in CAMERAS:
                    with open(nusc.get_sample_data_path(sample["data"][cam]), "rb") as img:
                        _add(tar, f"{token}.{cam.lower()}.jpg", img.read())
                buf = io.BytesIO()
                np.save(buf, np.ascontiguousarray(pts.T), allow_pickle=False)
                _add(tar, f"{token}.points.npy", buf.getvalue())
                samples[token] = {"lidar_sd_token": lidar_token, "raw": int(pc.points.shape[1]),
                                  "kept": int(pts.shape[1])}
                token = sample["next"]
    t_loop = time.perf_counter() - t1
    return {"keyframes": len(samples), "load_s": round(t_load, 4), "loop_s": round(t_loop, 4),
            "cpu_s": round(time.process_time() - c0, 4),
            "wall_s": round(t_load + t_loop, 4), "samples": samples, "out_bytes": out.stat().st_size}


def _self_usage() -> dict[str, Any]:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    usage: dict[str, Any] = {"cpu_s": round(ru.ru_utime + ru.ru_stime, 4), "max_rss_mib": round(ru.ru_maxrss / 1024, 1)}
    try:
        for line in Path("/proc/self/io").read_text().splitlines():
            key, value = line.split(":")
            usage[key.strip()] = int(value)
    except OSError:
        pass
    return usage


def read_baseline_tar(path: Path) -> dict[str, np.ndarray]:
    """{sample token: (N, 4) float32 points} from a baseline tar."""
    out = {}
    with tarfile.open(path) as tar:
        for m in tar:
            if m.name.endswith(".points.npy"):
                data = tar.extractfile(m).read()  # type: ignore[union-attr]
                out[m.name.split(".", 1)[0]] = np.load(io.BytesIO(data), allow_pickle=False)
    return out


def compare_with_targets(ctx: Any, baseline_tar: Path) -> dict[str, Any]:
    """Per keyframe: the baseline's kept points equal the pipeline's `TargetsReader(...).points`
    (same count, identical xyz, same intensity). Returns counts of equal / different / missing."""
    from pipeline.stages.index import keyframe_rows
    from pipeline.stages.targets import TargetsReader

    base = read_baseline_tar(baseline_tar)
    readers: dict[str, TargetsReader] = {}
    equal, differ, missing = 0, [], []
    for row in keyframe_rows(ctx):
        token, pid, sd = row["sample_token"], row["partition"], row["lidar"]["sd_token"]
        if token not in base:
            missing.append(token)
            continue
        reader = readers.setdefault(pid, TargetsReader(ctx, pid))
        xyz, intensity, _ = reader.points(sd)
        b = base.pop(token)
        same = (b.shape[0] == xyz.shape[0] and np.array_equal(b[:, :3], xyz)
                and np.array_equal(b[:, 3].astype(np.uint8), intensity))
        if same:
            equal += 1
        else:
            differ.append({"sample": token, "baseline": int(b.shape[0]), "pipeline": int(xyz.shape[0])})
    return {"equal": equal, "different": len(differ), "missing_in_baseline": len(missing),
            "extra_in_baseline": len(base), "examples": differ[:5], "ok": not differ and not missing and not base}


def main(argv: list[str] | None = None) -> int:
    t_start = time.perf_counter()
    p = argparse.ArgumentParser(prog="python -m pipeline.bench.baseline", description=__doc__.split("\n")[0])
    p.add_argument("--dataroot", required=True)
    p.add_argument("--version", required=True)
    p.add_argument("--split", required=True)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--roi", default="-51.2,-51.2,-5.0,51.2,51.2,3.0")
    p.add_argument("--ego-box", default="-0.8,-1.5,0.8,2.5")
    p.add_argument("--keep-samples", action="store_true", help="print per-sample counts too")
    args = p.parse_args(argv)
    roi = [float(v) for v in args.roi.split(",")]
    ego = [float(v) for v in args.ego_box.split(",")]
    result = run_baseline(args.dataroot, args.version, args.split, args.out, roi, ego)
    if not args.keep_samples:
        result.pop("samples")
    result["process_wall_s"] = round(time.perf_counter() - t_start, 4)
    result["usage"] = _self_usage()
    print(json.dumps(result, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
