"""Test helper: plain tables + the synthetic text sources + the index tables the text stages read.

The index tables are written here from the plain tables (only the columns the text/augment stages
read: keyframes sample_token/scene_name/partition/cams, scenes, samples_all), so the text stages can be
tested before/without a devkit-loadable world. The last scene is left OUT of the split, so its
records are orphans.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.build import make_context
from pipeline.configs import BuildConfig
from pipeline.runner import BuildContext, run_partition_task
from pipeline.stages import get_stage
from pipeline.synthetic.text import read_world, write_minimal_tables, write_text_sources

VERSION = "v1.0-mini"


def make_text_world(root: Path, *, scenes: int = 3, keyframes: int = 4, seed: int = 0,
                    config: BuildConfig | None = None, on_error: str = "quarantine") -> dict[str, Any]:
    dataroot, text = root / "nuscenes", root / "text"
    write_minimal_tables(dataroot, VERSION, scenes=scenes, keyframes=keyframes, seed=seed)
    summary = write_text_sources(dataroot, VERSION, text, seed)
    world = read_world(dataroot, VERSION)
    split_scenes = world[:-1]
    config = (config or BuildConfig()).merged({"run": {"on_error": on_error, "progress": False}})
    ctx = make_context(config, split="mini_train", nuscenes=dataroot, version=VERSION, text=text, out=root / "out")
    write_index(ctx, world, split_scenes)
    split_tokens = [s["token"] for sc in split_scenes for s in sc["samples"]]
    other = [s["token"] for sc in world[-1:] for s in sc["samples"]]
    return {"ctx": ctx, "config": config, "summary": summary, "dataroot": dataroot, "text": text,
            "split_tokens": split_tokens, "other_tokens": other, "world": world}


def write_index(ctx: BuildContext, world: list[dict], split_scenes: list[dict]) -> None:
    index = ctx.stage_dir("index")
    index.mkdir(parents=True, exist_ok=True)
    kf, scenes = [], []
    for i, sc in enumerate(split_scenes):
        pid = f"p{i:03d}"
        scenes.append({"scene_name": sc["name"], "partition": pid})
        for s in sc["samples"]:
            cams = [{"channel": c, "path": s["cams"][c]} for c in sorted(s["cams"])]
            kf.append({"sample_token": s["token"], "scene_name": sc["name"], "partition": pid, "cams": cams})
    names = {sc["name"] for sc in split_scenes}
    allrows = [{"sample_token": s["token"], "scene_name": sc["name"], "in_split": sc["name"] in names}
               for sc in world for s in sc["samples"]]
    pq.write_table(pa.Table.from_pylist(kf), index / "keyframes.parquet")
    pq.write_table(pa.Table.from_pylist(scenes), index / "scenes.parquet")
    pq.write_table(pa.Table.from_pylist(allrows), index / "samples_all.parquet")


def run_stage_inline(ctx: BuildContext, name: str) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """Run one stage's partitions through the real task wrapper (no dask), then finalize: (report, manifests)."""
    stage = get_stage(name)
    config = stage.config_cls.from_dict(ctx.config_dict(name))
    manifests = {}
    for part in stage.partitions(ctx, config):
        m = run_partition_task(name, ctx, part, key="test")
        if "error" in m:
            raise RuntimeError(m["error"])
        manifests[part.id] = m
    return stage.finalize(ctx, config, manifests), manifests


def quarantine_lines(ctx: BuildContext, stage: str = "text") -> list[dict[str, Any]]:
    out = []
    for p in sorted((ctx.stage_dir(stage) / "_quarantine").glob("*.jsonl")):
        out += [json.loads(line) for line in p.read_text().splitlines() if line]
    return out
