"""`pipeline bench`: measure the build and the loader against their baselines on a synthetic world."""

from __future__ import annotations

import argparse
import json
import shlex
import tempfile
from pathlib import Path
from typing import Any

from pipeline.errors import PipelineError


def add_parser(sub: Any) -> argparse.ArgumentParser:
    p = sub.add_parser("bench", help="benchmark the build and the loader against their baselines",
                       description="Generate a realistic synthetic world (1600x900 JPEGs, ~34k-point LiDAR sweeps), "
                                   "then measure, side by side: build cost and I/O vs a nuscenes-devkit script, "
                                   "1 vs 2 workers, growth with keyframes, loader throughput vs the JPEG decode "
                                   "bound, memory; optionally the index stage at trainval scale. Prints medians "
                                   "and ratios; writes JSON and a Markdown report (BENCHMARKS.md).")
    p.add_argument("--scenes", type=int, default=8, help="train-split scenes in the world (default 8)")
    p.add_argument("--keyframes", type=int, default=25, help="keyframes per scene (default 25: 200 keyframes)")
    p.add_argument("--repeat", type=int, default=3, help="runs per measurement; medians are reported (default 3)")
    p.add_argument("--loader-repeat", type=int, default=None,
                   help="runs per loader measurement (default: --repeat; an epoch of `align` takes a while)")
    p.add_argument("--small", action="store_true", help="small 320x180 images / 8k-point sweeps instead of realistic")
    p.add_argument("--work", type=Path, default=None, help="scratch folder (default: a temporary folder)")
    p.add_argument("--json", type=Path, default=Path("bench_results.json"), help="JSON results (default ./bench_results.json)")
    p.add_argument("--md", type=Path, default=Path("BENCHMARKS.md"), help="Markdown report (default ./BENCHMARKS.md)")
    p.add_argument("--notes", type=Path, default=None, help="a Markdown file appended to the report")
    p.add_argument("--index-scale", action="store_true",
                   help="also time the index stage on trainval-scale metadata (850 scenes, ~34k keyframes; minutes)")
    p.add_argument("--index-scenes", type=int, default=850, help="scenes of the --index-scale world (default 850)")
    p.add_argument("--index-keyframes", type=int, default=40, help="keyframes per scene there (default 40)")
    p.add_argument("--index-scale-only", action="store_true",
                   help="run only the index-scale measurement and write its JSON (--json); no report")
    p.add_argument("--index-scale-from", type=Path, default=None, metavar="JSON",
                   help="embed an earlier --index-scale-only result in this report instead of re-measuring")
    p.add_argument("--memory-scale-only", action="store_true",
                   help="run only the bounded-memory check (peak worker RSS, world vs twice the scenes) and write "
                        "its JSON (--json)")
    p.add_argument("--memory-scale-from", type=Path, default=None, metavar="JSON",
                   help="embed an earlier --memory-scale-only result in this report")
    p.add_argument("--render-from", type=Path, default=None, metavar="JSON",
                   help="measure nothing: re-render the Markdown (--md, with --notes) from a saved results JSON")
    p.add_argument("--no-full-build", action="store_true", help="skip the default build (pre-training set, sweeps)")
    p.add_argument("--no-growth", action="store_true", help="skip the half-size world (linear growth check)")
    p.add_argument("--no-loader", action="store_true", help="skip the loader measurements")
    p.add_argument("--no-profile", action="store_true", help="skip the cProfile of the slowest stage")
    p.add_argument("--keep", action="store_true", help="keep worlds and builds under --work")
    p.add_argument("--reuse-world", action="store_true",
                   help="reuse worlds kept under --work by an earlier run with the same sizes (skips generation)")
    p.add_argument("--dataloader-workers", default="1,2", metavar="N,M",
                   help="DataLoader worker counts to time (default 1,2; empty: skip the DataLoader)")
    return p


def _print_summary(result: dict[str, Any]) -> None:
    b = result["build"]
    med = {k: b[k]["median"] for k in ("baseline", "pipeline_1w", "pipeline_2w")}
    print(f"keyframes: {b['pipeline_2w']['keyframes']}")
    for k, m in med.items():
        print(f"{k:<12} {m.get('keyframes_per_s', 0):>9.2f} keyframes/s {m.get('core_ms_per_keyframe', 0):>9.2f} "
              f"core-ms/keyframe  wall {m.get('wall_s', 0):.2f} s")
    for k, v in b["ratios"].items():
        print(f"{k}: {v}")
    print(f"shard bytes vs source: {b['bytes']['shard_vs_source']}")
    print(f"output check: {'ok' if b['output_check']['ok'] else 'MISMATCH'} ({b['output_check']['equal']} equal)")
    if "growth" in result:
        print(f"time ratio per 2x keyframes: {result['growth']['time_ratio_per_2x_keyframes']}")
    lo = result.get("loader")
    if lo:
        print(f"decode bound: {lo['decode_bound']['keyframes_per_s']} keyframes/s")
        for name, r in lo["recipes"].items():
            print(f"loader {name}: {r['samples_per_s']} samples/s, {r['keyframes_per_s']} keyframes/s, "
                  f"x{r['vs_decode_bound']} of the bound")
        for name, d in lo.get("dataloader", {}).items():
            if isinstance(d, dict):
                print(f"DataLoader {name}: 2 vs 1 workers x{d.get('speedup_2_vs_1')}")
        print(f"reduced decode speedup: x{lo['reduced_decode']['speedup']}")
    if "index_scale" in result:
        ix = result["index_scale"]
        print(f"index at scale: {ix['wall_s']} s, worker peak RSS {ix['worker_peak_rss_mib']} MiB")


def run(args: argparse.Namespace) -> int:
    from pipeline.bench.harness import BenchOptions, run_bench
    from pipeline.bench.report import write

    if args.scenes < 1 or args.keyframes < 2:
        raise PipelineError("--scenes must be >= 1 and --keyframes >= 2")
    notes = args.notes.read_text() if args.notes else None
    if args.index_scale_only:
        return _index_only(args)
    if args.memory_scale_only:
        return _memory_only(args)
    if args.render_from:
        from pipeline.bench.report import render
        from pipeline.files import atomic_write_bytes

        saved = json.loads(args.render_from.read_text())
        _embed(saved, args)
        atomic_write_bytes(args.md, render(saved, command=saved["command"], notes=notes).encode())
        print(f"wrote {args.md} from {args.render_from}")
        return 0
    with tempfile.TemporaryDirectory(prefix="pipeline-bench-") as tmp:
        work = args.work or Path(tmp)
        opts = BenchOptions(work=work, scenes=args.scenes, keyframes=args.keyframes, realistic=not args.small,
                            repeat=args.repeat, full_build=not args.no_full_build, growth=not args.no_growth,
                            loader=not args.no_loader, profile=not args.no_profile, index_scale=args.index_scale,
                            index_scenes=args.index_scenes, index_keyframes=args.index_keyframes, keep=args.keep,
                            reuse_world=args.reuse_world, loader_repeat=args.loader_repeat or args.repeat,
                            dataloader_workers=_ints(args.dataloader_workers))
        result = run_bench(opts)
    command = _command(args)
    _embed(result, args)
    write(result, json_path=args.json, md_path=args.md, command=command, notes=notes)
    _print_summary(result)
    print(f"wrote {args.json} and {args.md}")
    return 0


def _command(args: argparse.Namespace) -> str:
    argv = getattr(args, "_argv", None)
    return "pipeline " + shlex.join(argv) if argv else "pipeline bench " + _args_text(args)


def _index_only(args: argparse.Namespace) -> int:
    from pipeline.bench.index_scale import index_scale
    from pipeline.bench.machine import describe
    from pipeline.files import atomic_write_json

    with tempfile.TemporaryDirectory(prefix="pipeline-bench-") as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        ix = index_scale(work, scenes=args.index_scenes, keyframes=args.index_keyframes, keep=args.keep)
    atomic_write_json(args.json, {"command": _command(args), "machine": describe(), "index_scale": ix})
    print(json.dumps(ix, indent=1))
    print(f"wrote {args.json}")
    return 0


def _memory_only(args: argparse.Namespace) -> int:
    from pipeline.bench.machine import describe
    from pipeline.bench.memory_scale import memory_scale
    from pipeline.files import atomic_write_json

    with tempfile.TemporaryDirectory(prefix="pipeline-bench-") as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        ms = memory_scale(work, train_scenes=max(1, min(args.scenes, 4)), keep=args.keep)
    atomic_write_json(args.json, {"command": _command(args), "machine": describe(), "memory_scale": ms})
    print(json.dumps(ms, indent=1))
    print(f"wrote {args.json}")
    return 0


def _embed(result: dict[str, Any], args: argparse.Namespace) -> None:
    """Put earlier --index-scale-only / --memory-scale-only results into this report."""
    for flag, key in (("index_scale_from", "index_scale"), ("memory_scale_from", "memory_scale")):
        path = getattr(args, flag, None)
        if path:
            earlier = json.loads(Path(path).read_text())
            result[key] = {**earlier[key], "command": earlier.get("command")}


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise PipelineError(f"expected comma-separated integers, got {text!r}") from None


def _args_text(args: argparse.Namespace) -> str:
    parts = [f"--scenes {args.scenes}", f"--keyframes {args.keyframes}", f"--repeat {args.repeat}"]
    parts += [flag for flag, on in (("--small", args.small), ("--index-scale", args.index_scale),
                                    ("--no-full-build", args.no_full_build), ("--no-growth", args.no_growth),
                                    ("--no-loader", args.no_loader)) if on]
    return " ".join(parts)
