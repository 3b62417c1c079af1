"""The benchmark run: generate a synthetic world, measure the pipeline and its baselines side by side.

`run_bench(BenchOptions(...)) -> dict` returns every figure (JSON-able); `pipeline.bench.report`
turns it into BENCHMARKS.md. Each measurement runs `repeat` times; medians are reported.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
import time
from pathlib import Path
from typing import Any

from pipeline.bench import build_bench as bb
from pipeline.bench.baseline import compare_with_targets
from pipeline.bench.measure import medians, ratio
from pipeline.errors import PipelineError
from pipeline.files import atomic_write_json

log = logging.getLogger(__name__)

RUN_KEYS = ("wall_s", "cpu_s", "keyframes_per_s", "core_ms_per_keyframe", "task_cpu_s", "load_s", "loop_s",
            "process_wall_s", "process_cpu_s")


@dataclasses.dataclass(frozen=True)
class BenchOptions:
    """What to run. `scenes` x `keyframes` are TRAIN-split scenes x keyframes per scene."""

    work: Path
    scenes: int = 8
    keyframes: int = 25
    realistic: bool = True
    repeat: int = 3
    seed: int = 0
    full_build: bool = True          # also time the default build (pre-training set, sweeps shards)
    growth: bool = True              # half-keyframes world for the linear-growth check
    loader: bool = True
    profile: bool = True
    index_scale: bool = False
    index_scenes: int = 850
    index_keyframes: int = 40
    keep: bool = False               # keep the worlds and builds under `work`
    reuse_world: bool = False        # reuse a world generated earlier under `work` with the same request
    dataloader_workers: tuple[int, ...] = (1, 2)
    loader_repeat: int = 3

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["work"] = str(self.work)
        return d


def world_request(train_scenes: int) -> tuple[str, int]:
    """(version, scenes to generate) so that the world holds `train_scenes` scenes of one train split
    (the generator alternates train and val scene names)."""
    from pipeline.nusc import split_scene_names
    from pipeline.synthetic.generate import scene_names

    version = "v1.0-mini" if train_scenes <= 8 else "v1.0-trainval"
    train = set(split_scene_names(version, "mini_train" if version == "v1.0-mini" else "train"))
    n = train_scenes
    while sum(s in train for s in scene_names(version, n)) < train_scenes:
        n += 1
    return version, n


def make_world(path: Path, opts: BenchOptions, keyframes: int) -> dict[str, Any]:
    """Generate the world (or, with `reuse_world`, load one generated before with the same request)."""
    from pipeline.synthetic.generate import generate

    version, n = world_request(opts.scenes)
    request = {"version": version, "scenes": n, "keyframes": keyframes, "seed": opts.seed,
               "realistic": opts.realistic}
    summary = path / "bench_world.json"
    if opts.reuse_world and summary.exists():
        saved = json.loads(summary.read_text())
        if saved.get("request") == request:
            log.info("reusing the world in %s", path)
            return saved["world"]
    if path.exists():
        shutil.rmtree(path)
    t0 = time.perf_counter()
    world = generate(path, **request)
    world = {k: (str(v) if isinstance(v, Path) else v) for k, v in world.items()}
    world["generate_s"] = round(time.perf_counter() - t0, 2)
    world["split"] = bb.split_of(world)
    atomic_write_json(summary, {"request": request, "world": world})
    return world


def _summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Medians over runs, the per-stage medians, I/O of the median run, runs kept without contexts."""
    out: dict[str, Any] = {"median": medians(runs, RUN_KEYS), "repeat": len(runs)}
    by_stage: dict[str, list[dict[str, Any]]] = {}
    for r in runs:
        for s in r.get("stages", []):
            by_stage.setdefault(s["stage"], []).append(s)
    out["stages"] = {k: medians(v, ("wall_s", "cpu_s", "keyframes_per_s", "core_ms_per_keyframe"))
                     for k, v in by_stage.items()}
    mid = sorted(runs, key=lambda r: r["wall_s"])[(len(runs) - 1) // 2]
    out["keyframes"] = mid["keyframes"]
    out["io"] = mid.get("io", {})
    out["io_per_keyframe"] = {k: round(v / mid["keyframes"]) for k, v in out["io"].items()} if mid["keyframes"] else {}
    if "worker_rss" in mid:
        out["worker_rss"] = {k: v for k, v in mid["worker_rss"].items() if k != "per_process"}
        out["worker_rss"]["per_process"] = mid["worker_rss"]["per_process"]
    if "worker_rss_end_mib" in mid:
        out["worker_rss_end_mib_per_run"] = [r["worker_rss_end_mib"] for r in runs]
    if "max_rss_mib" in mid:
        out["max_rss_mib"] = mid["max_rss_mib"]
    out["runs"] = [{k: v for k, v in r.items() if k not in ("ctx", "stages", "worker_rss")} for r in runs]
    return out


def pipeline_series(world: dict[str, Any], work: Path, workers: int, overrides: dict[str, Any], repeat: int,
                    label: str) -> tuple[dict[str, Any], Any]:
    """`repeat` fresh builds on one warm cluster of `workers`; (summary, ctx of the last build)."""
    runs = []
    with bb.warm_client(workers) as (client, startup, pids):
        for i in range(repeat):
            r = bb.pipeline_run(world, work / f"{label}", client, pids, world["split"], overrides)
            log.info("%s run %d/%d: %.2f s, %.1f keyframes/s, %.2f core-ms/keyframe", label, i + 1, repeat,
                     r["wall_s"], r["keyframes_per_s"], r["core_ms_per_keyframe"])
            runs.append(r)
    out = _summarise(runs)
    out.update({"workers": workers, "cluster_startup_s": startup, "config_overrides": overrides})
    return out, runs[-1]["ctx"]


def baseline_series(world: dict[str, Any], work: Path, repeat: int) -> dict[str, Any]:
    from pipeline.configs import TargetsConfig

    t = TargetsConfig()
    runs = []
    for i in range(repeat):
        r = bb.baseline_run(world, work / "baseline.tar", world["split"], t.roi, t.ego_box)
        log.info("baseline run %d/%d: %.2f s, %.1f keyframes/s", i + 1, repeat, r["wall_s"], r["keyframes_per_s"])
        runs.append(r)
    return _summarise(runs)


def build_section(world: dict[str, Any], opts: BenchOptions) -> dict[str, Any]:
    """Baseline, pipeline (keyframes-only) on 1 and 2 workers, the default build, checks, bytes, profile."""
    work = opts.work
    sec: dict[str, Any] = {"baseline": baseline_series(world, work, opts.repeat)}
    sec["pipeline_2w"], ctx = pipeline_series(world, work, 2, bb.KEYFRAMES_ONLY, opts.repeat, "build_kf_2w")
    sec["output_check"] = compare_with_targets(ctx, work / "baseline.tar")
    sec["pipeline_1w"], ctx_1w = pipeline_series(world, work, 1, bb.KEYFRAMES_ONLY, opts.repeat, "build_kf_1w")
    if opts.full_build:
        sec["pipeline_full_2w"], full_ctx = pipeline_series(world, work, 2, bb.FULL, max(1, opts.repeat - 1),
                                                            "build_full_2w")
        sec["sweeps_shards"] = bb.shard_bytes(full_ctx, "sweeps")
    src = bb.source_bytes(ctx)
    kf = bb.shard_bytes(ctx, "keyframes")
    sec["bytes"] = {"source_per_keyframe": src, "keyframe_shards": kf,
                    "shard_vs_source": ratio(kf["bytes_per_sample"], src["total"])}
    base_kfps = sec["baseline"]["median"].get("keyframes_per_s")
    p2, p1 = sec["pipeline_2w"]["median"], sec["pipeline_1w"]["median"]
    sec["ratios"] = {"pipeline_2w_vs_baseline_keyframes_per_s": ratio(p2.get("keyframes_per_s"), base_kfps),
                     "pipeline_1w_vs_baseline_keyframes_per_s": ratio(p1.get("keyframes_per_s"), base_kfps),
                     "speedup_2w_vs_1w": ratio(p1.get("wall_s"), p2.get("wall_s")),
                     "baseline_vs_pipeline_core_ms": ratio(sec["baseline"]["median"].get("core_ms_per_keyframe"),
                                                           p2.get("core_ms_per_keyframe"))}
    if opts.profile:
        slow = max(sec["pipeline_1w"]["stages"].items(), key=lambda kv: kv[1].get("wall_s", 0.0))[0]
        sec["profile"] = bb.profile_stage(ctx_1w, slow)
    return sec


def growth_section(opts: BenchOptions, full: dict[str, Any]) -> dict[str, Any]:
    """Same scenes with half the keyframes per scene: time(2x keyframes) / time(1x)."""
    half_k = max(1, opts.keyframes // 2)
    world = make_world(opts.work / "world_half", opts, half_k)
    half, _ = pipeline_series(world, opts.work, 2, bb.KEYFRAMES_ONLY, opts.repeat, "build_kf_half")
    kf_ratio = ratio(full["keyframes"], half["keyframes"])
    t_ratio = ratio(full["median"]["wall_s"], half["median"]["wall_s"])
    cpu_ratio = ratio(full["median"]["cpu_s"], half["median"]["cpu_s"])
    norm = round(t_ratio * 2 / kf_ratio, 3) if t_ratio and kf_ratio else None
    rss_full = (full.get("worker_rss") or {}).get("peak_mib")
    rss_half = (half.get("worker_rss") or {}).get("peak_mib")
    return {"half": {k: half[k] for k in ("median", "keyframes", "stages")}, "keyframes_ratio": kf_ratio,
            "time_ratio": t_ratio, "cpu_ratio": cpu_ratio, "time_ratio_per_2x_keyframes": norm,
            "world_generate_s": world["generate_s"],
            "worker_peak_rss_mib": {"half": rss_half, "full": rss_full, "ratio": ratio(rss_full, rss_half)}}


def run_bench(opts: BenchOptions) -> dict[str, Any]:
    from pipeline.bench.machine import busy_cpu_s, describe, other_processes, own_cpu_s, sharing

    if opts.repeat < 1:
        raise PipelineError("--repeat must be >= 1")
    opts.work.mkdir(parents=True, exist_ok=True)
    t0, busy0, own0 = time.perf_counter(), busy_cpu_s(), own_cpu_s()
    result: dict[str, Any] = {"options": opts.to_dict(), "machine": describe(),
                              "other_processes_at_start": other_processes()}
    world = make_world(opts.work / "world", opts, opts.keyframes)
    result["world"] = {k: world[k] for k in ("version", "split", "keyframes", "generate_s")}
    result["world"]["scenes"] = len(world["scenes"])
    result["build"] = build_section(world, opts)
    if opts.growth:
        result["growth"] = growth_section(opts, result["build"]["pipeline_2w"])
    if opts.loader:
        from pipeline.bench.loader_bench import loader_bench

        result["loader"] = loader_bench(opts.work / "build_kf_2w", world["split"], repeat=opts.loader_repeat,
                                        dataloader_workers=opts.dataloader_workers)
    if opts.index_scale:
        from pipeline.bench.index_scale import index_scale

        result["index_scale"] = index_scale(opts.work, scenes=opts.index_scenes, keyframes=opts.index_keyframes)
    result["other_processes_at_end"] = other_processes()
    result["machine"]["load_average_end"] = describe()["load_average"]
    result["total_s"] = round(time.perf_counter() - t0, 1)
    result["machine"]["sharing"] = sharing(busy0, own0, result["total_s"])
    if not opts.keep:
        # the builds go; the worlds stay when they were reused (they were not ours to delete)
        worlds = () if opts.reuse_world else ("world", "world_half")
        for name in (*worlds, "build_kf_1w", "build_kf_2w", "build_full_2w", "build_kf_half", "baseline.tar"):
            p = opts.work / name
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
    return result
