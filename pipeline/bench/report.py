"""Render a benchmark result (the dict of `pipeline.bench.harness.run_bench`) as Markdown, and write
the JSON and Markdown files atomically."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable

from pipeline.files import atomic_write_bytes, atomic_write_json

MIB = 2**20


def _f(v: Any, digits: int = 2) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:,.{digits}f}"
    if isinstance(v, int):
        return f"{v:,}"
    return str(v)


def verdict(value: float | None, *, at_least: float | None = None, at_most: float | None = None) -> str:
    if value is None:
        return "not measured"
    ok = (at_least is None or value >= at_least) and (at_most is None or value <= at_most)
    return "**met**" if ok else "**missed**"


def _stage_rank(name: str) -> int:
    from pipeline.stages import ORDER

    return ORDER.index(name) if name in ORDER else len(ORDER)


def table(head: list[str], rows: Iterable[list[Any]]) -> list[str]:
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    out += ["| " + " | ".join(_f(c) for c in row) + " |" for row in rows]
    return out + [""]


def _machine(r: dict[str, Any]) -> list[str]:
    m = r["machine"]
    busy = r.get("other_processes_at_start", []) + r.get("other_processes_at_end", [])
    lines = ["## Machine", "",
             f"- CPU: {m['cpu_model']} ({m['logical_cores']} logical cores, {m['usable_cores']} usable), "
             f"{m['memory_gib']} GiB memory; {m['platform']}, Python {m['python']}",
             "- libraries: " + ", ".join(f"{k} {v}" for k, v in sorted(m["versions"].items()) if v),
             f"- load average at start {m['load_average']}, at end {m.get('load_average_end')}"]
    share = m.get("sharing")
    if share:
        lines.append(f"- during the run other processes used {_f(share['other_cpu_s'], 0)} CPU s "
                     f"({_f(100 * (share['other_share_of_machine'] or 0), 0)}% of the machine's capacity over the run); "
                     f"this run used {_f(share['own_cpu_s'], 0)} CPU s")
    if busy or (share and (share["other_share_of_machine"] or 0) > 0.05):
        names = sorted({f"{p['name']}" for p in busy}) or ["see above"]
        lines.append(f"- **the machine was shared**: other processes used CPU during the run ({', '.join(names[:8])}); "
                     "wall-clock figures and ratios are affected, CPU core-ms much less")
    return lines + [""]


def _build(r: dict[str, Any]) -> list[str]:
    b = r["build"]
    base, p1, p2 = b["baseline"]["median"], b["pipeline_1w"]["median"], b["pipeline_2w"]["median"]
    rat = b["ratios"]
    rows = [["devkit baseline (1 process)", base.get("keyframes_per_s"), base.get("core_ms_per_keyframe"),
             base.get("wall_s"), base.get("cpu_s"), 1.0],
            ["pipeline, 1 worker", p1.get("keyframes_per_s"), p1.get("core_ms_per_keyframe"), p1.get("wall_s"),
             p1.get("cpu_s"), rat.get("pipeline_1w_vs_baseline_keyframes_per_s")],
            ["pipeline, 2 workers", p2.get("keyframes_per_s"), p2.get("core_ms_per_keyframe"), p2.get("wall_s"),
             p2.get("cpu_s"), rat.get("pipeline_2w_vs_baseline_keyframes_per_s")]]
    if "pipeline_full_2w" in b:
        pf = b["pipeline_full_2w"]["median"]
        rows.append(["pipeline default build (+ 12 Hz pre-training set, sweeps shards), 2 workers",
                     pf.get("keyframes_per_s"), pf.get("core_ms_per_keyframe"), pf.get("wall_s"), pf.get("cpu_s"),
                     None])
    chk = b["output_check"]
    lines = ["## 1. Build cost", "",
             f"{b['pipeline_2w']['keyframes']} keyframes, medians of {b['baseline']['repeat']} runs. "
             "Pipeline runs build only keyframe targets and keyframe shards (what the baseline writes) unless noted; "
             "a warm LocalCluster is used (start-up "
             f"{_f(b['pipeline_2w']['cluster_startup_s'])} s for 2 workers, not included). CPU = user + system of "
             "the driver (scheduler thread) and every worker process; baseline from `python -m pipeline.bench.baseline` "
             f"(its wall time includes NuScenes() table loading, median {_f(base.get('load_s'))} s).", ""]
    lines += table(["run", "keyframes/s", "core-ms / keyframe", "wall s", "CPU s", "keyframes/s vs baseline"], rows)
    kf2, st2 = b["pipeline_2w"]["keyframes"], b["pipeline_2w"]["cluster_startup_s"]
    e2e = kf2 / (p2["wall_s"] + st2) if p2.get("wall_s") else None
    base_e2e = kf2 / base["process_wall_s"] if base.get("process_wall_s") else None
    lines += [f"- end to end including start-up (cluster start + warm-up for the pipeline, interpreter + imports for "
              f"the baseline): pipeline 2 workers {_f(e2e)} keyframes/s, baseline {_f(base_e2e)} keyframes/s",
              f"- target >= 5x the baseline's keyframes/s on 2 workers: {_f(rat.get('pipeline_2w_vs_baseline_keyframes_per_s'))}x "
              f"({verdict(rat.get('pipeline_2w_vs_baseline_keyframes_per_s'), at_least=5)})",
              f"- target <= 10 core-ms per keyframe (no re-encoding): {_f(p2.get('core_ms_per_keyframe'))} "
              f"({verdict(p2.get('core_ms_per_keyframe'), at_most=10)}); the baseline spends "
              f"{_f(base.get('core_ms_per_keyframe'))} core-ms per keyframe",
              f"- same output as the baseline: {chk['equal']} of {chk['equal'] + chk['different'] + chk['missing_in_baseline']} "
              f"keyframes have identical kept points (count, xyz, intensity) in the baseline tar and in "
              f"`TargetsReader(...).points` ({'ok' if chk['ok'] else 'MISMATCH: ' + json.dumps(chk['examples'])})", ""]
    lines += ["Per stage (medians; `StageSummary` wall and task CPU):", ""]
    s1, s2 = b["pipeline_1w"]["stages"], b["pipeline_2w"]["stages"]
    lines += table(["stage", "wall s (2 w)", "task CPU s (2 w)", "keyframes/s (2 w)", "core-ms / keyframe",
                    "wall s (1 w)"],
                   [[k, v.get("wall_s"), v.get("cpu_s"), v.get("keyframes_per_s"), v.get("core_ms_per_keyframe"),
                     s1.get(k, {}).get("wall_s")] for k, v in sorted(s2.items(), key=lambda kv: _stage_rank(kv[0]))])
    return lines


def _io(r: dict[str, Any]) -> list[str]:
    b = r["build"]
    pio, bio = b["pipeline_2w"]["io_per_keyframe"], b["baseline"]["io_per_keyframe"]
    rows = [[k, pio.get(k), bio.get(k)] for k in ("read_chars", "write_chars", "read_bytes", "write_bytes")]
    by = b["bytes"]
    src, kf = by["source_per_keyframe"], by["keyframe_shards"]
    lines = ["## 2. Build I/O", "",
             "Bytes per keyframe. `*_chars` = bytes through read()/write() syscalls (page cache included, "
             "memory-mapped reads not counted); `*_bytes` = bytes that reached the storage layer "
             "(reads are ~0 when the sources sit in the page cache).", ""]
    lines += table(["counter", "pipeline (2 workers)", "devkit baseline"], rows)
    lines += [f"Shards vs source: a keyframe's sources (6 JPEGs + 1 LiDAR file) are {_f(src['total'] / MIB, 3)} MiB "
              f"(JPEGs {_f(src['jpeg'] / MIB, 3)}, LiDAR {_f(src['lidar'] / MIB, 3)}); its keyframe-shard sample is "
              f"{_f(kf['bytes_per_sample'] / MIB, 3)} MiB = **{_f(by['shard_vs_source'], 3)}x** (target <= 1.5x, "
              f"{verdict(by['shard_vs_source'], at_most=1.5)}). The sample holds the unique valid LiDAR frames of "
              "0/+1/+2/+3 s (lossless, 14 bytes/point), so LiDAR appears up to 4 times. Members (bytes per sample):", ""]
    lines += table(["member", "bytes"], [[k, v] for k, v in kf["member_bytes_per_sample"].items()])
    if "sweeps_shards" in b:
        sw = b["sweeps_shards"]
        lines += [f"The default build also writes the 12 Hz sweeps set: {sw['samples']} samples, "
                  f"{_f(sw['bytes_per_sample'] / MIB, 3)} MiB each.", ""]
    return lines


def _parallel(r: dict[str, Any]) -> list[str]:
    rat = r["build"]["ratios"]
    lines = ["## 3. Parallel efficiency", "",
             f"- 2 workers vs 1 (wall time, same build): **{_f(rat.get('speedup_2w_vs_1w'))}x** (target >= 1.7x, "
             f"{verdict(rat.get('speedup_2w_vs_1w'), at_least=1.7)})"]
    g = r.get("growth")
    if g:
        lines.append(f"- growth with keyframes: {r['build']['pipeline_2w']['keyframes']} vs {g['half']['keyframes']} "
                     f"keyframes (x{_f(g['keyframes_ratio'])}) took x{_f(g['time_ratio'])} the wall time and "
                     f"x{_f(g['cpu_ratio'])} the CPU; per 2x keyframes: **{_f(g['time_ratio_per_2x_keyframes'])}x** "
                     f"(target 1.8x-2.2x, {verdict(g['time_ratio_per_2x_keyframes'], at_least=1.8, at_most=2.2)})")
        rss = g.get("worker_peak_rss_mib") or {}
        if rss.get("ratio") is not None:
            lines.append(f"- bounded memory: peak build-worker RSS {_f(rss['full'], 1)} MiB with x{_f(g['keyframes_ratio'])} "
                         f"the keyframes vs {_f(rss['half'], 1)} MiB: **x{_f(rss['ratio'])}** (target <= 1.10x, "
                         f"{verdict(rss['ratio'], at_most=1.1)})")
    else:
        lines.append("- growth with keyframes: not run (`--no-growth`)")
    return lines + [""]


def _loader(r: dict[str, Any]) -> list[str]:
    lo = r.get("loader")
    if not lo:
        return ["## 4. Loader throughput", "", "Not run (`--no-loader`).", ""]
    bound = lo["decode_bound"]
    lines = ["## 4. Loader throughput", "",
             f"One full epoch of the 2-worker build's keyframes set per run, medians of "
             f"{r['options'].get('loader_repeat', r['options']['repeat'])} runs. Decode bound (6 x `cv2.imdecode` of the same JPEGs, bytes in memory, one process): "
             f"**{_f(bound['keyframes_per_s'])} keyframes/s** (image {bound['image_shape']}).", ""]
    rows = []
    for name, rec in sorted(lo["recipes"].items()):
        rows.append([name, rec["samples_per_s"], rec["keyframes_per_s"], rec["vs_decode_bound"],
                     verdict(rec["vs_decode_bound"], at_least=0.85), json.dumps(rec["options"]) if rec["options"] else ""])
    lines += table(["recipe (in one process)", "samples/s", "keyframes/s", "vs decode bound", "target >= 0.85x",
                    "options"], rows)
    dl = lo.get("dataloader", {})
    if "skipped" in dl:
        lines += [f"DataLoader: {dl['skipped']}.", ""]
    elif dl:
        rows = [[name, d.get("1", {}).get("samples_per_s"), d.get("2", {}).get("samples_per_s"), d.get("speedup_2_vs_1"),
                 verdict(d.get("speedup_2_vs_1"), at_least=1.7)] for name, d in sorted(dl.items())]
        lines += ["`torch.utils.data.DataLoader` (`pipeline.loader.torch.make_loader`, batch 1, `as_torch=True`, worker start included):", ""]
        lines += table(["recipe", "samples/s, 1 worker", "samples/s, 2 workers", "2 vs 1", "target >= 1.7x"], rows)
    red = lo["reduced_decode"]
    lines += [f"Reduced-size decode (half size): `cv2.IMREAD_REDUCED_COLOR_2` (JPEG DCT scaling) "
              f"{_f(red['reduced_color_2']['keyframes_per_s'])} keyframes/s vs full decode + `cv2.resize` (INTER_AREA) "
              f"{_f(red['full_then_resize']['keyframes_per_s'])} keyframes/s: **{_f(red['speedup'])}x**."]
    lj = red.get("loader_joint_image_reduce_2")
    if lj:
        lines.append(f"The loader's own option (`ShardDataset(..., image_reduce=2)`, recipe `joint`): "
                     f"{_f(lj['keyframes_per_s'])} keyframes/s = {_f(lj['vs_full_decode_resize_bound'])}x the full decode + "
                     f"resize bound and {_f(lj['vs_full_size_joint'])}x the full-size `joint` recipe.")
    lines.append("")
    return lines


def _memory(r: dict[str, Any]) -> list[str]:
    b = r["build"]
    w2 = b["pipeline_2w"].get("worker_rss", {})
    lines = ["## 5. Memory", "",
             f"- build worker (2-worker build, sampled every 50 ms): peak RSS **{_f(w2.get('peak_mib'), 1)} MiB**, "
             f"largest growth from the first to the last quarter of the build {_f(w2.get('max_growth_mib'), 1)} MiB "
             f"(the devkit baseline process: max RSS {_f(b['baseline'].get('max_rss_mib'), 1)} MiB)",
             f"- build worker RSS after each of {b['pipeline_2w']['repeat']} consecutive builds on the same workers: "
             f"{b['pipeline_2w'].get('worker_rss_end_mib_per_run')} MiB (no growth across builds = no leak)"]
    lo = r.get("loader", {}).get("dataloader", {})
    for name, d in sorted(lo.items()):
        if isinstance(d, dict) and "1" in d:
            rss = d["1"]["worker_rss"]
            lines.append(f"- loader worker, recipe `{name}`, one full epoch (1 DataLoader worker): peak RSS "
                         f"**{_f(rss['peak_mib'], 1)} MiB**, first-to-last-quarter growth {_f(rss['max_growth_mib'], 1)} MiB "
                         f"({verdict(rss['max_growth_mib'], at_most=32)} flat within 32 MiB)")
    ms = r.get("memory_scale")
    if ms:
        lines.append(f"- bounded memory, twice the scenes ({ms['train_scenes'][0]} vs {ms['train_scenes'][1]} train "
                     f"scenes of {ms['keyframes_per_scene']} keyframes, default build incl. the sweeps set, "
                     f"{ms['workers']} workers): peak worker RSS {_f(ms['small']['peak_mib'], 1)} -> "
                     f"{_f(ms['large']['peak_mib'], 1)} MiB = **x{_f(ms['peak_rss_ratio'])}** (target <= 1.10x, "
                     f"{verdict(ms['peak_rss_ratio'], at_most=1.1)}); measured by `{ms.get('command', 'pipeline bench --memory-scale-only')}`")
    return lines + [""]


def _index(r: dict[str, Any]) -> list[str]:
    ix = r.get("index_scale")
    lines = ["## 6. Index stage at trainval scale", ""]
    if not ix:
        return lines + ["Not run in this invocation (`pipeline bench --index-scale`, takes minutes).", ""]
    return lines + [f"{ix['scenes_generated']} scenes, {ix['keyframes_generated']} keyframes generated "
                    f"({_f(ix['table_json_bytes'] / MIB, 1)} MiB of table JSON, blobs skipped); split `train` = "
                    f"{ix['keyframes_train']} keyframes. Index stage: **{_f(ix['wall_s'])} s** wall, {_f(ix['cpu_s'])} CPU s, "
                    f"worker peak RSS **{_f(ix['worker_peak_rss_mib'], 1)} MiB** (driver {_f(ix['driver_peak_rss_mib'], 1)} MiB). "
                    f"Generating the metadata took {_f(ix['generate_s'])} s."
                    + (f" Measured separately by `{ix['command']}`." if ix.get("command") else ""), ""]


def _profile(r: dict[str, Any], notes: str | None) -> list[str]:
    lines = ["## Where the time goes", ""]
    prof = r["build"].get("profile")
    if prof and prof.get("top"):
        stages = r["build"]["pipeline_1w"]["stages"]
        total = sum(v.get("wall_s", 0.0) for v in stages.values()) or 1.0
        share = stages.get(prof["stage"], {}).get("wall_s", 0.0) / total
        top = prof["top"][:5]
        lines.append(f"The slowest stage on 1 worker is `{prof['stage']}` ({share:.0%} of the stage wall time). "
                     f"cProfile of its largest partition ({prof['units']} units, {_f(prof['wall_s'])} s in process), "
                     "self time: " + "; ".join(f"`{t['function']}` {t['share']:.0%}" for t in top) + ".")
        lines.append("")
        lines += table(["function (by self time)", "calls", "self s", "cumulative s", "share of self time"],
                       [[t["function"], t["calls"], t["tottime_s"], t["cumtime_s"], t["share"]] for t in prof["top"]])
        own = prof.get("top_pipeline_cumulative", [])
        if own:
            lines += ["The pipeline's own functions in that partition, by cumulative time:", ""]
            lines += table(["function", "calls", "cumulative s", "share of the partition's wall"],
                           [[t["function"], t["calls"], t["cumtime_s"], t["share_of_wall"]] for t in own])
    if notes:
        lines += [notes.strip(), ""]
    return lines


def render(r: dict[str, Any], *, command: str, notes: str | None = None) -> str:
    w = r["world"]
    lines = ["# Benchmarks", "",
             "Produced by the harness (`pipeline bench`, see [bench/README.md](bench/README.md)); every figure "
             "is a median over repeated runs, with its baseline measured in the same run.", "",
             f"Command: `{command}` (total {_f(r['total_s'], 0)} s)", "",
             f"World: synthetic `{w['version']}`, "
             + ("realistic (1600x900 JPEGs of realistic byte size, ~34k-point LiDAR sweeps)" if r["options"]["realistic"]
                else "small (320x180 JPEGs, ~8k-point LiDAR sweeps)")
             + f", {w['scenes']} scenes generated, split `{w['split']}` "
             f"built, {w['keyframes']} keyframes in the world (generated in {_f(w['generate_s'])} s).", ""]
    lines += _machine(r) + _build(r) + _io(r) + _parallel(r) + _loader(r) + _memory(r) + _index(r) + _profile(r, notes)
    return "\n".join(lines).rstrip() + "\n"


def write(result: dict[str, Any], *, json_path: Path, md_path: Path, command: str, notes: str | None = None) -> None:
    atomic_write_json(json_path, {**result, "command": command})
    atomic_write_bytes(md_path, render(result, command=command, notes=notes).encode())
