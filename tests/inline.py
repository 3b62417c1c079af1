"""Run stages in-process (no dask, no manifests): for unit-level stage tests."""

from __future__ import annotations

from pathlib import Path

from pipeline.build import make_context
from pipeline.configs import BuildConfig
from pipeline.errors import Quarantine
from pipeline.stages import get_stage


def run_stages(dataroot: Path, out: Path, names: list[str], overrides: dict | None = None,
               on_error: str = "quarantine", split: str = "mini_train"):
    """Run stages in-process (no dask): returns (ctx, {stage: [(PartResult, Quarantine)]})."""
    cfg = BuildConfig().merged(overrides or {})
    ctx = make_context(cfg, split=split, nuscenes=dataroot, version="v1.0-mini", text=None, out=out)
    results: dict[str, list] = {}
    for name in names:
        stage, c = get_stage(name), cfg.stage(name)
        for part in stage.partitions(ctx, c):
            q = Quarantine(name, on_error)
            results.setdefault(name, []).append((stage.run(ctx, c, part, q), q))
    return ctx, results
