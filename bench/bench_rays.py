"""Time the ray-target computation for one full-size LIDAR_TOP sweep (~34.7k points).

    /work/venv/bin/python bench/bench_rays.py [--runs 50] [--pcd PATH]

Uses the real keyframe in ../shared/real when present (else 34,688 synthetic points in the same
ranges) and prints the median milliseconds of: validate (`lidar_io.validate_points` +
compact encoding), filter (strict ROI + ego-body removal), rays (origin, direction, depth), and the
total of the three. No file I/O inside the timed region.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from pipeline import geometry as geo
from pipeline.configs import TargetsConfig
from pipeline.lidar_io import points_from_array, validate_points

REAL = Path(__file__).resolve().parents[1] / "../shared/real/nuscenes/samples/LIDAR_TOP"


def sweep(pcd: Path | None) -> tuple[np.ndarray, str]:
    path = pcd if pcd is not None else next(iter(sorted(REAL.glob("*.pcd.bin"))), None)
    if path is not None and path.exists():
        return np.fromfile(path, dtype=np.float32).reshape(-1, 5), str(Path(path).resolve())
    rng = np.random.default_rng(0)
    n = 34688
    xyz = rng.normal(0, 25, (n, 3)).astype(np.float32)
    xyz[:, 2] = rng.uniform(-3, 2, n)
    feats = np.stack([rng.integers(0, 256, n), rng.integers(0, 32, n)], axis=1).astype(np.float32)
    return np.concatenate([xyz, feats], axis=1), "synthetic (34,688 random points)"


def fail(reason: str, detail: str = "") -> Exception:
    return RuntimeError(f"{reason}: {detail}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--pcd", type=Path, default=None)
    args = ap.parse_args(argv)
    pts, source = sweep(args.pcd)
    cfg = TargetsConfig()
    times: dict[str, list[float]] = {"validate": [], "filter": [], "rays": [], "total": []}
    kept = 0
    for _ in range(args.runs):
        t0 = time.perf_counter()
        validate_points(pts, fail, cfg.max_abs_coord)
        p = points_from_array(pts)
        t1 = time.perf_counter()
        p = p.select(geo.target_mask(p.xyz, cfg.roi, cfg.ego_box, cfg.max_range))
        t2 = time.perf_counter()
        origin, direction, depth = geo.rays_from_points(p.xyz)
        t3 = time.perf_counter()
        kept = len(p)
        for k, v in zip(times, (t1 - t0, t2 - t1, t3 - t2, t3 - t0)):
            times[k].append(v * 1e3)
    print(f"sweep: {source}")
    print(f"points: {len(pts)} -> {kept} ray targets; {args.runs} runs")
    for k, v in times.items():
        print(f"{k:>8}: median {statistics.median(v):.3f} ms (min {min(v):.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
