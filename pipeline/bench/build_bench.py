"""Build measurements: the pipeline's build on a warm dask cluster vs the devkit baseline script.

Every pipeline run builds into a fresh folder (nothing reused), on a LocalCluster started (and its
workers' imports warmed) before the clock starts; cluster start-up is reported on its own. CPU and
I/O are summed over this process and all its descendants (scheduler thread, nannies, workers).
"""

from __future__ import annotations

import cProfile
import importlib
import io
import json
import logging
import os
import pstats
import shutil
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import psutil

from pipeline.bench.measure import RssSampler, counters_delta, tree_counters

log = logging.getLogger(__name__)

#: the pipeline config producing what the baseline produces (keyframe targets + keyframe shards)
KEYFRAMES_ONLY: dict[str, Any] = {"targets": {"pretrain": False}, "shards": {"sets": ["keyframes"]}}
FULL: dict[str, Any] = {}
WARM_MODULES = ("nuscenes.nuscenes", "pipeline.nusc", "pipeline.build", "pipeline.stages.index", "pipeline.stages.targets", "pipeline.stages.poses",
                "pipeline.stages.text", "pipeline.stages.augment", "pipeline.stages.shards", "pyarrow.parquet",
                "cv2", "numpy")


def split_of(world: dict[str, Any]) -> str:
    """The devkit split holding most of the world's scenes (the generator names scenes like nuScenes)."""
    from pipeline.nusc import split_scene_names

    names = set(world.get("scenes") or [])
    version = world.get("version", "v1.0-mini")
    candidates = ("mini_train", "mini_val") if version == "v1.0-mini" else ("train", "val")
    return max(candidates, key=lambda s: len(names & set(split_scene_names(version, s))))


def _warm(modules: tuple[str, ...]) -> list[str]:
    loaded = []
    for m in modules:
        try:
            importlib.import_module(m)
            loaded.append(m)
        except ImportError:
            continue
    return loaded


@contextmanager
def warm_client(workers: int) -> Iterator[tuple[Any, float, list[int]]]:
    """(client, start-up seconds, worker pids) of a fresh LocalCluster with imports warmed."""
    from pipeline.cluster import dask_client

    t0 = time.perf_counter()
    with dask_client(None, workers) as client:
        client.run(_warm, WARM_MODULES)
        pids = sorted(client.run(os.getpid).values())
        yield client, round(time.perf_counter() - t0, 3), pids


def count_keyframes(ctx: Any) -> int:
    import pyarrow.parquet as pq

    from pipeline.stages.index import index_path

    return pq.ParquetFile(index_path(ctx, "keyframes")).metadata.num_rows


def pipeline_run(world: dict[str, Any], out: Path, client: Any, worker_pids: list[int], split: str,
                 overrides: dict[str, Any]) -> dict[str, Any]:
    """One build of `world` into a fresh `out` on `client`; wall, tree CPU/I/O, worker RSS, per stage."""
    from pipeline.build import build
    from pipeline.configs import BuildConfig

    if out.exists():
        shutil.rmtree(out)
    config = BuildConfig().merged({"run": {"progress": False}, **overrides})
    procs = {pid: psutil.Process(pid) for pid in worker_pids}
    before = tree_counters()
    with RssSampler(select=lambda _root: list(procs.values()), interval=0.05) as rss:
        t0 = time.perf_counter()
        result = build(config, split=split, nuscenes=world["dataroot"], version=world["version"],
                       text=world.get("text"), out=out, client=client)
        wall = time.perf_counter() - t0
    delta = counters_delta(before, tree_counters())
    kf = count_keyframes(result.ctx)
    rss_end = [round(p.memory_info().rss / 2**20, 1) for p in procs.values()]
    stages = [{"stage": s.stage, "wall_s": s.wall_s, "cpu_s": s.cpu_s, "units": s.units,
               "partitions": s.partitions_run, "quarantined": s.quarantined,
               "keyframes_per_s": round(kf / s.wall_s, 2) if s.wall_s else None,
               "core_ms_per_keyframe": round(1000 * s.cpu_s / kf, 3) if kf else None} for s in result.summaries]
    return {"keyframes": kf, "wall_s": round(wall, 4), "cpu_s": delta["cpu_s"], "io": delta["io"],
            "keyframes_per_s": round(kf / wall, 3), "core_ms_per_keyframe": round(1000 * delta["cpu_s"] / kf, 3),
            "task_cpu_s": round(sum(s.cpu_s for s in result.summaries), 4),
            "worker_rss": rss.summary(), "worker_rss_end_mib": max(rss_end, default=0.0), "stages": stages,
            "ctx": result.ctx}


def baseline_run(world: dict[str, Any], out_tar: Path, split: str, roi: tuple[float, ...],
                 ego_box: tuple[float, ...]) -> dict[str, Any]:
    """The devkit baseline in its own process; wall measured here and by the script itself."""
    cmd = [sys.executable, "-m", "pipeline.bench.baseline", "--dataroot", str(world["dataroot"]),
           "--version", world["version"], "--split", split, "--out", str(out_tar),
           "--roi=" + ",".join(map(str, roi)), "--ego-box=" + ",".join(map(str, ego_box))]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"baseline failed ({proc.returncode}): {proc.stderr[-2000:]}")
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    kf = res["keyframes"]
    usage = res["usage"]
    return {"keyframes": kf, "wall_s": res["wall_s"], "process_wall_s": round(wall, 4),
            "load_s": res["load_s"], "loop_s": res["loop_s"], "cpu_s": res["cpu_s"],
            "process_cpu_s": usage["cpu_s"],
            "keyframes_per_s": round(kf / res["wall_s"], 3) if res["wall_s"] else None,
            "core_ms_per_keyframe": round(1000 * res["cpu_s"] / kf, 3) if kf else None,
            "max_rss_mib": usage["max_rss_mib"], "out_bytes": res["out_bytes"],
            "io": {"read_chars": usage.get("rchar", 0), "write_chars": usage.get("wchar", 0),
                   "read_bytes": usage.get("read_bytes", 0), "write_bytes": usage.get("write_bytes", 0)}}


# ------------------------------------------------------------------------------------ bytes
def source_bytes(ctx: Any) -> dict[str, float]:
    """Mean bytes per keyframe of its source files: 6 camera JPEGs + its LIDAR_TOP blob."""
    from pipeline.stages.index import read_index

    rows = read_index(ctx, "keyframes", columns=["lidar", "cams"]).to_pylist()
    n = max(1, len(rows))
    jpeg = sum(c["size"] for r in rows for c in r["cams"])
    lidar = sum(r["lidar"]["size"] for r in rows)
    return {"jpeg": jpeg / n, "lidar": lidar / n, "total": (jpeg + lidar) / n}


def shard_bytes(ctx: Any, set_name: str = "keyframes") -> dict[str, Any]:
    """Bytes per sample of a shard set: whole tars, and per member kind (tar headers excluded)."""
    import tarfile

    set_dir = ctx.out_path / set_name
    index = json.loads((set_dir / "index.json").read_text())
    shards = index.get("shardlist", [])
    n = sum(int(s["nsamples"]) for s in shards)
    total = sum((set_dir / Path(s["url"]).name).stat().st_size for s in shards)
    members: dict[str, int] = {}
    for s in shards:
        with tarfile.open(set_dir / Path(s["url"]).name) as tar:
            for m in tar:
                kind = m.name.split(".", 1)[1] if "." in m.name else m.name
                kind = "jpg" if kind.endswith(".jpg") else kind
                members[kind] = members.get(kind, 0) + m.size
    return {"samples": n, "shards": len(shards), "bytes_per_sample": total / n if n else 0.0,
            "member_bytes_per_sample": {k: round(v / n, 1) for k, v in sorted(members.items())} if n else {}}


# ------------------------------------------------------------------------------------ profile
def profile_stage(ctx: Any, stage: str, top: int = 12) -> dict[str, Any]:
    """cProfile one partition of `stage` run in this process (its outputs are rewritten in place)."""
    from pipeline.runner import run_partition_task
    from pipeline.stages import get_stage

    st = get_stage(stage)
    cfg = st.config_cls.from_dict(ctx.config_dict(stage))
    parts = st.partitions(ctx, cfg)
    if not parts:
        return {"stage": stage, "partition": None, "top": []}
    part = max(parts, key=lambda p: p.units)
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.runcall(run_partition_task, stage, ctx, part, "bench-profile")
    wall = time.perf_counter() - t0
    stats = pstats.Stats(prof, stream=io.StringIO())
    rows, own = [], []
    pkg = str(Path(__file__).resolve().parents[1])
    for (file, line, func), (cc, nc, tt, ct, _callers) in stats.stats.items():  # type: ignore[attr-defined]
        row = {"function": f"{Path(file).name}:{line}({func})", "calls": nc, "tottime_s": round(tt, 4),
               "cumtime_s": round(ct, 4)}
        rows.append(row)
        if file.startswith(pkg) and func not in ("run_partition_task", "run") and "/bench/" not in file:
            own.append(dict(row, share_of_wall=round(ct / wall, 3) if wall else None))
    rows.sort(key=lambda r: -r["tottime_s"])
    total = sum(r["tottime_s"] for r in rows) or 1.0
    for r in rows:
        r["share"] = round(r["tottime_s"] / total, 3)
    own.sort(key=lambda r: -r["cumtime_s"])
    return {"stage": stage, "partition": part.id, "units": part.units, "wall_s": round(wall, 3),
            "top": rows[:top], "top_pipeline_cumulative": own[:top]}
