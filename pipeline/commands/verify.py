"""`pipeline verify DIR`: check shards against index.json and every sample against the schema."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def add_parser(sub: Any) -> argparse.ArgumentParser:
    p = sub.add_parser("verify", help="verify shard sets (sizes, sha256, counts, every sample's members)",
                       description="Check every shard of a shard set dir (holding index.json) or of a split dir "
                                   "(its keyframes/ and sweeps/) against index.json (size, sha256, sample count, "
                                   "missing or extra shards) and every sample against the schema (members, dtypes, "
                                   "shapes, finite values, JPEGs decode). Exit 1 naming shard and sample on any "
                                   "problem.")
    p.add_argument("dir", type=Path, help="a shard set dir (OUT/SPLIT/keyframes) or a split dir (OUT/SPLIT)")
    p.add_argument("--no-decode", action="store_true", help="check JPEG structure only (skip full decodes)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--max-problems", type=int, default=50, help="problems printed (default 50)")
    return p


def run(args: argparse.Namespace) -> int:
    from pipeline.shards.verify import verify

    report = verify(args.dir, decode_images=not args.no_decode)
    if args.json:
        print(json.dumps(report.to_dict(), indent=1))
    else:
        for problem in report.problems[:args.max_problems]:
            print(f"FAIL {problem}", file=sys.stderr)
        if len(report.problems) > args.max_problems:
            print(f"... and {len(report.problems) - args.max_problems} more problems", file=sys.stderr)
        status = "OK" if report.ok else f"FAILED ({len(report.problems)} problems)"
        print(f"verify {status}: {len(report.set_dirs)} shard set(s), {report.shards} shards, "
              f"{report.samples} samples")
    return 0 if report.ok else 1
