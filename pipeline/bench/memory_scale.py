"""Bounded memory (issue #6): peak RSS of the build workers for a world and one with twice the scenes.

Scenes have their real length (40 keyframes, like nuScenes); a larger split means more scenes, so the
check doubles the scene count. Every task works on a fixed-size partition (scene groups, shards), so
the workers' peak RSS should stay flat; only the index task's devkit tables grow with the metadata.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path
from typing import Any

import psutil

from pipeline.bench.build_bench import split_of, warm_client
from pipeline.bench.measure import RssSampler, ratio

log = logging.getLogger(__name__)


def _peak_worker_rss(world: dict[str, Any], out: Path, workers: int) -> dict[str, Any]:
    from pipeline.build import build
    from pipeline.configs import BuildConfig

    config = BuildConfig().merged({"run": {"progress": False}})
    with warm_client(workers) as (client, _startup, pids):
        procs = [psutil.Process(p) for p in pids]
        with RssSampler(select=lambda _root: procs, interval=0.05) as rss:
            result = build(config, split=split_of(world), nuscenes=world["dataroot"], version=world["version"],
                           text=world["text"], out=out, client=client)
    summary = rss.summary()
    return {"keyframes": result.summaries[0].counts["out"], "peak_mib": summary["peak_mib"],
            "per_process_peak_mib": sorted(v["peak_mib"] for v in summary["per_process"].values())}


def memory_scale(work: Path, *, train_scenes: int = 4, keyframes: int = 40, workers: int = 2,
                 keep: bool = False) -> dict[str, Any]:
    """Default builds of worlds with `train_scenes` and 2x `train_scenes` train scenes: peak worker RSS."""
    from pipeline.bench.harness import world_request
    from pipeline.synthetic.generate import generate

    runs = {}
    for n in (train_scenes, 2 * train_scenes):
        version, scenes = world_request(n)
        path = work / f"mem_world_{n}"
        if path.exists():
            shutil.rmtree(path)
        world = generate(path, version=version, scenes=scenes, keyframes=keyframes, seed=0)
        runs[n] = _peak_worker_rss(world, work / f"mem_build_{n}", workers)
        log.info("memory scale: %d train scenes, %d keyframes, peak worker RSS %.1f MiB", n, runs[n]["keyframes"],
                 runs[n]["peak_mib"])
        if not keep:
            shutil.rmtree(path, ignore_errors=True)
            shutil.rmtree(work / f"mem_build_{n}", ignore_errors=True)
    small, large = runs[train_scenes], runs[2 * train_scenes]
    return {"train_scenes": [train_scenes, 2 * train_scenes], "keyframes_per_scene": keyframes, "workers": workers,
            "small": small, "large": large, "keyframes_ratio": ratio(large["keyframes"], small["keyframes"]),
            "peak_rss_ratio": ratio(large["peak_mib"], small["peak_mib"])}
