"""`pipeline tokens`: token statistics of the conversations a built split yields (local tokenizer only)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Iterator

from pipeline.errors import PipelineError
from pipeline.runner import BuildContext

RECIPES = ("stage3", "refine", "caption")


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


def conversations(ctx: BuildContext, recipe: str, seed: int) -> Iterator[list[dict[str, str]]]:
    from pipeline.conversation import assemble_conversation, caption_example, keyframe_seed, refine_conversation
    from pipeline.stages.augment import load_masked
    from pipeline.stages.text import load_text

    for pid in partition_ids(ctx, recipe):
        if recipe == "caption":
            for token, examples in sorted(load_masked(ctx, pid).items()):
                for ex in examples:
                    yield caption_example(ex, keyframe_seed(seed, f"{token}:{ex['masked_cam']}"))
            continue
        for token, records in sorted(load_text(ctx, pid).items()):
            fn = assemble_conversation if recipe == "stage3" else refine_conversation
            yield fn(records, seed=keyframe_seed(seed, token))


def partition_ids(ctx: BuildContext, recipe: str) -> list[str]:
    if recipe == "caption":
        base = ctx.stage_dir("augment")
        ids = {p.stem for p in base.glob("*.jsonl")}
    else:
        base = ctx.stage_dir("text")
        ids = {p.stem for p in base.glob("*/*.jsonl")}
    if not base.is_dir():
        raise PipelineError(f"{base} not found: build the split first (pipeline build ... --out {ctx.out_path.parent})")
    return sorted(ids)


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
