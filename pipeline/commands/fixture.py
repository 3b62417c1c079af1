"""`pipeline fixture OUT`: generate a synthetic, devkit-loadable nuScenes world with its ground truth."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from pipeline.errors import PipelineError


def parse_size(text: str) -> tuple[int, int]:
    """'WxH' -> (W, H)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"image size must look like 320x180, got {text!r}") from None
    if w < 16 or h < 16:
        raise argparse.ArgumentTypeError(f"image size too small: {text!r}")
    return w, h


def add_parser(sub: Any) -> argparse.ArgumentParser:
    p = sub.add_parser("fixture", help="generate a synthetic nuScenes world (tables, blobs, CAN bus, text, truth)",
                       description="Write OUT/nuscenes (a dataroot NuScenes(version, dataroot) loads: 13 tables, "
                                   "samples/ and sweeps/ for 6 cameras at 12 Hz and LIDAR_TOP at 20 Hz, keyframes "
                                   "at 2 Hz, CAN bus pose at 50 Hz, maps), OUT/text (the four language sources) "
                                   "and OUT/truth (the analytic world). Same arguments give identical bytes.")
    p.add_argument("out", type=Path, help="output folder")
    p.add_argument("--version", default="v1.0-mini", choices=("v1.0-mini", "v1.0-trainval", "v1.0-test"),
                   help="table folder and scene-name list: mini uses the mini_train/mini_val names, trainval "
                        "alternates train and val names (default v1.0-mini)")
    p.add_argument("--scenes", type=int, default=None,
                   help="number of scenes (default 4 for mini, every name of the version otherwise)")
    p.add_argument("--keyframes", type=int, default=8, help="keyframes per scene, 0.5 s apart (default 8)")
    p.add_argument("--image-size", type=parse_size, default=(320, 180), metavar="WxH",
                   help="camera image size; intrinsics are scaled from 1600x900 (default 320x180)")
    p.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    p.add_argument("--realistic", action="store_true",
                   help="benchmark mode: 1600x900 textured JPEGs (~100-200 KB) and ~34k-point sweeps")
    p.add_argument("--no-blobs", action="store_true",
                   help="tables, CAN bus and truth only (no JPEG/.pcd.bin), for metadata benchmarks at full scale")
    p.add_argument("--no-text", action="store_true", help="do not write the language sources under OUT/text")
    return p


def run(args: argparse.Namespace) -> int:
    from pipeline.synthetic import generate

    if args.keyframes < 1:
        raise PipelineError(f"--keyframes must be >= 1, got {args.keyframes}")
    t0 = time.perf_counter()
    res = generate(args.out, version=args.version, scenes=args.scenes, keyframes=args.keyframes,
                   image_size=args.image_size, seed=args.seed, realistic=args.realistic,
                   blobs=not args.no_blobs, text=not args.no_text)
    print(f"synthetic world {res['version']}: {len(res['scenes'])} scenes, {res['keyframes']} keyframes "
          f"({res['keyframes_per_scene']} per scene) in {time.perf_counter() - t0:.1f} s")
    print(f"  dataroot: {res['dataroot']}")
    print(f"  text:     {res['text'] if res['text'] else '(none)'}")
    print(f"  truth:    {res['truth']}")
    names = res["scenes"]
    more = f" ... ({len(names) - 8} more)" if len(names) > 8 else ""
    print(f"  scenes:   {', '.join(names[:8])}{more}")
    return 0
