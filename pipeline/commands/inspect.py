"""`pipeline inspect DIR [--key TOKEN] --out sample.png`: draw one shard sample."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def add_parser(sub: Any) -> argparse.ArgumentParser:
    p = sub.add_parser("inspect", help="draw one shard sample (cameras + projected LiDAR, BEV, text) as a PNG",
                       description="Draw one sample: the six cameras with frame-0 LiDAR points projected "
                                   "(coloured by depth), a bird's-eye view of the ray targets of all frames in "
                                   "frame 0 with the future ego trajectory, and the conversation/captions.")
    p.add_argument("dir", type=Path, help="a shard set dir or a split dir (keyframes first)")
    p.add_argument("--key", default=None, help="sample key (sample token; sweeps: CAM_FRONT sd token); "
                                               "default: the first sample")
    p.add_argument("--out", type=Path, default=Path("sample.png"), help="PNG to write (default sample.png)")
    return p


def run(args: argparse.Namespace) -> int:
    from pipeline.shards.inspect import inspect

    shard, key = inspect(args.dir, args.out, key=args.key)
    print(f"wrote {args.out} (sample {key} from {shard})")
    return 0
