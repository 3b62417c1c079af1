"""The index stage on metadata at full trainval scale (850 scenes, ~34k keyframes, every sweep record),
blobs skipped: wall time and peak RSS of the worker that loads the devkit tables."""

from __future__ import annotations

import logging
import shutil
import time
from pathlib import Path
from typing import Any

import psutil

from pipeline.bench.build_bench import count_keyframes, warm_client
from pipeline.bench.measure import RssSampler, counters_delta, tree_counters

log = logging.getLogger(__name__)


def index_scale(work: Path, *, scenes: int = 850, keyframes: int = 40, workers: int = 1,
                keep: bool = False) -> dict[str, Any]:
    """Generate the metadata-only trainval world, then time the index stage of split `train`."""
    from pipeline.build import build
    from pipeline.configs import BuildConfig
    from pipeline.synthetic.generate import generate

    world_dir = work / "index_world"
    if world_dir.exists():
        shutil.rmtree(world_dir)
    t0 = time.perf_counter()
    world = generate(world_dir, version="v1.0-trainval", scenes=scenes, keyframes=keyframes, blobs=False,
                     text=False)
    gen_s = time.perf_counter() - t0
    table_bytes = sum(p.stat().st_size for p in (Path(world["dataroot"]) / "v1.0-trainval").glob("*.json"))
    config = BuildConfig().merged({"run": {"progress": False}})
    with warm_client(workers) as (client, _startup, pids):
        procs = [psutil.Process(p) for p in pids]
        before = tree_counters()
        with RssSampler(select=lambda root: [root, *procs], interval=0.1) as rss:
            t1 = time.perf_counter()
            result = build(config, split="train", nuscenes=world["dataroot"], version=world["version"], text=None,
                           out=work / "index_build", stages=["index"], client=client)
            wall = time.perf_counter() - t1
        delta = counters_delta(before, tree_counters())
        kf = count_keyframes(result.ctx)
    per = rss.summary()["per_process"]
    me = str(psutil.Process().pid)
    out = {"scenes_generated": len(world["scenes"]), "keyframes_generated": world["keyframes"],
           "keyframes_train": kf, "table_json_bytes": table_bytes, "generate_s": round(gen_s, 2),
           "wall_s": round(wall, 3), "cpu_s": delta["cpu_s"],
           "worker_peak_rss_mib": max((v["peak_mib"] for k, v in per.items() if k != me), default=None),
           "driver_peak_rss_mib": per.get(me, {}).get("peak_mib"), "workers": workers}
    if not keep:
        shutil.rmtree(world_dir, ignore_errors=True)
        shutil.rmtree(work / "index_build", ignore_errors=True)
    return out
