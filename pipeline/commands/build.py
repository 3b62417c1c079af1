"""`pipeline build`: run the staged build of one split."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from pipeline.configs import BuildConfig, load_job
from pipeline.errors import POLICIES, PipelineError


def add_common_run_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--job", default=None, metavar="NAME|PATH",
                   help="a named job config from jobs/ (e.g. hermes_pp, hermes_v1) or a YAML path; default: hermes_pp")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="STAGE.OPTION=VALUE",
                   help="override one config option (JSON value), e.g. --set targets.sweeps=3; repeatable")
    p.add_argument("--on-error", choices=POLICIES, default=None,
                   help="bad input: 'quarantine' sets the unit aside with a reason (default), 'strict' stops")
    p.add_argument("--workers", type=int, default=None, help="LocalCluster worker processes (default: one per core)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run on an existing dask cluster instead of an embedded LocalCluster")
    p.add_argument("--retries", type=int, default=None, help="task retries on worker failure (default 2)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def add_parser(sub: Any) -> argparse.ArgumentParser:
    p = sub.add_parser("build", help="build a split: index, targets, poses, text, augment, shards",
                       description="Run the staged build of one split. Finished partitions are reused on a re-run; "
                                   "a changed option re-runs exactly the stages it affects.")
    p.add_argument("--split", required=True, help="devkit split: mini_train, mini_val, train, val, test")
    p.add_argument("--nuscenes", required=True, type=Path, help="nuScenes dataroot (holds v1.0-*/, samples/, sweeps/)")
    p.add_argument("--version", default="v1.0-trainval", help="nuScenes version folder (default v1.0-trainval)")
    p.add_argument("--text", type=Path, default=None,
                   help="folder holding omnidrive/, nuinteract/, nuscenes_qa/, drivelm/ (each optional)")
    p.add_argument("--out", required=True, type=Path, help="output folder; the split is written to OUT/SPLIT/")
    p.add_argument("--stages", default=None, help="comma-separated stages to run (with their dependencies)")
    p.add_argument("--image-size", default=None, metavar="WxH", help="re-encode camera JPEGs to this size")
    p.add_argument("--tokenizer", type=Path, default=None,
                   help="local tokenizer folder: measure the conversations' token lengths (nothing is downloaded)")
    p.add_argument("--image-tokens", type=int, default=2025,
                   help="IMG_CONTEXT tokens per image for --tokenizer (2025 HERMES++, 2500 HERMES v1)")
    add_common_run_options(p)
    return p


def parse_set(items: list[str]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise PipelineError(f"--set expects STAGE.OPTION=VALUE, got {item!r}")
        key, raw = item.split("=", 1)
        section, option = key.split(".", 1)
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        out.setdefault(section, {})[option] = value
    return out


def config_from_args(args: argparse.Namespace) -> BuildConfig:
    _, config = load_job(args.job or "hermes_pp")
    overrides = parse_set(args.overrides)
    run: dict[str, Any] = {}
    for key, attr in (("on_error", "on_error"), ("workers", "workers"), ("scheduler", "scheduler"),
                      ("retries", "retries")):
        if getattr(args, attr, None) is not None:
            run[key] = getattr(args, attr)
    if getattr(args, "no_progress", False):
        run["progress"] = False
    if run:
        overrides.setdefault("run", {}).update(run)
    if getattr(args, "image_size", None):
        overrides.setdefault("shards", {})["image_size"] = list(parse_size(args.image_size))
    try:
        return config.merged(overrides)
    except (ValueError, TypeError) as err:
        raise PipelineError(f"bad config: {err}") from None


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = text.lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise PipelineError(f"expected a size WxH such as 800x450, got {text!r}") from None


def run(args: argparse.Namespace) -> int:
    from pipeline.build import build, summary_table

    config = config_from_args(args)
    stages = args.stages.split(",") if args.stages else None
    result = build(config, split=args.split, nuscenes=args.nuscenes, version=args.version, text=args.text,
                   out=args.out, stages=stages, tokenizer=args.tokenizer, image_tokens=args.image_tokens)
    print(summary_table(result.summaries))
    print(f"wrote {result.ctx.out}")
    return 0
