"""`pipeline tokens`: token statistics of the conversations a built split yields (local tokenizer only)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from pipeline.errors import PipelineError
from pipeline.runner import BuildContext
from pipeline.tokens import RECIPES, conversations


def add_parser(sub: Any) -> argparse.ArgumentParser:
    p = sub.add_parser("tokens", help="token length statistics of the assembled conversations",
                       description="Count tokens per assembled conversation of a built split (text + augment "
                                   "stages) with a LOCAL tokenizer folder, including the image placeholder "
                                   "expansion, and report the length distribution and how many exceed the "
                                   "max lengths. Nothing is downloaded.")
    p.add_argument("--out", required=True, type=Path, help="the build's output folder (holds SPLIT/text/)")
    p.add_argument("--split", required=True, help="the built split")
    p.add_argument("--tokenizer", type=Path, default=None,
                   help="local tokenizer folder (e.g. an InternVL2 checkpoint's); required")
    p.add_argument("--recipe", choices=RECIPES, default="stage3",
                   help="stage3 (joint conversation), refine (stage 2-2) or caption (stage 2-1 masked captions)")
    p.add_argument("--image-tokens", type=int, default=2025, help="IMG_CONTEXT tokens per image (2025 or 2500)")
    p.add_argument("--max-length", type=int, action="append", default=None,
                   help="max length(s) to count against (default 4096 and 8192)")
    p.add_argument("--seed", type=int, default=0, help="assembly seed (per keyframe: derived from it and the token)")
    p.add_argument("--json", type=Path, default=None, help="also write the report to this file")
    return p


def run(args: argparse.Namespace) -> int:
    from pipeline.tokens import MAX_LENGTHS, load_tokenizer, token_report

    if args.tokenizer is None:
        raise PipelineError("no tokenizer given: pass --tokenizer PATH (a local tokenizer folder; nothing is downloaded)")
    tokenizer = load_tokenizer(args.tokenizer)
    ctx = BuildContext(split=args.split, out=str(Path(args.out) / args.split), nuscenes="", version="", text=None)
    report = {"split": args.split, "recipe": args.recipe, "seed": args.seed,
              **token_report(tokenizer, conversations(ctx, args.recipe, args.seed), image_tokens=args.image_tokens,
                             max_lengths=tuple(args.max_length or MAX_LENGTHS))}
    text = json.dumps(report, indent=1, sort_keys=True)
    print(text)
    if args.json:
        from pipeline.files import atomic_write_bytes

        atomic_write_bytes(args.json, (text + "\n").encode())
    return 0
