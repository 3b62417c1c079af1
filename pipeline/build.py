"""The build driver: runs stages in order on a dask client and writes the build report."""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from contextlib import nullcontext
from pathlib import Path
from typing import Any, Iterable

from pipeline.config import canonical_json, stable_hash
from pipeline.configs import BuildConfig
from pipeline.errors import PipelineError
from pipeline.files import atomic_write_json
from pipeline.runner import (BuildContext, Partition, Stage, read_stage_manifest, reusable,
                             run_partition_task, stage_manifest_path)

log = logging.getLogger(__name__)


@dataclasses.dataclass
class StageSummary:
    stage: str
    partitions_run: int
    partitions_reused: int
    units: int
    counts: dict[str, Any]
    quarantined: int
    wall_s: float
    cpu_s: float
    skipped: bool = False

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def make_context(config: BuildConfig, *, split: str, nuscenes: str | Path, version: str,
                 text: str | Path | None, out: str | Path) -> BuildContext:
    configs = tuple((name, canonical_json(config.stage(name))) for name in BuildConfig.STAGE_FIELDS)
    return BuildContext(split=split, out=str(Path(out) / split), nuscenes=str(nuscenes), version=version,
                        text=str(text) if text else None, on_error=config.run.on_error, configs=configs)


def _sum_counts(manifests: Iterable[dict[str, Any]]) -> dict[str, Any]:
    total: dict[str, Any] = {}
    for m in manifests:
        for k, v in m.get("counts", {}).items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                total[k] = total.get(k, 0) + v
    return total


def _quarantined(manifests: Iterable[dict[str, Any]]) -> int:
    return sum(n for m in manifests for reasons in m.get("quarantine", {}).values() for n in reasons.values())


def run_stage(client: Any, stage: Stage, ctx: BuildContext, config: BuildConfig) -> StageSummary:
    from pipeline.progress import track

    cfg = config.stage(stage.name)
    t0 = time.perf_counter()
    upstream = {d: read_stage_manifest(ctx, d)["fingerprint"] for d in stage.deps}
    base = stable_hash({"stage": stage.name, "config": cfg.config_hash(), "upstream": upstream,
                        "input": stage.input_fingerprint(ctx, cfg)})
    parts: list[Partition] = stage.partitions(ctx, cfg)
    stage_dir = ctx.stage_dir(stage.name)
    keys = {p.id: stable_hash({"base": base, "part": p.fingerprint()}) for p in parts}
    if len(keys) != len(parts):
        raise RuntimeError(f"stage {stage.name}: duplicate partition ids")
    done: dict[str, dict[str, Any]] = {}
    for p in parts:
        m = reusable(stage_dir, p.id, keys[p.id])
        if m is not None:
            done[p.id] = m
    reused = len(done)
    todo = [p for p in parts if p.id not in done]
    previous = _previous_manifest(ctx, stage.name)
    if not todo and previous and previous.get("base") == base and set(previous.get("partitions", {})) == set(keys):
        m_all = list(done.values())
        return StageSummary(stage.name, 0, reused, sum(p.units for p in parts), _sum_counts(m_all),
                            _quarantined(m_all), 0.0, 0.0, skipped=True)
    if todo:
        futures = [client.submit(run_partition_task, stage.name, ctx, p, keys[p.id], pure=False,
                                 retries=config.run.retries, key=f"{stage.name}-{p.id}-{keys[p.id][:10]}")
                   for p in todo]
        errors = []
        for manifest in track(client, futures, stage.name, total_units=sum(p.units for p in todo),
                              enabled=config.run.progress):
            if "error" in manifest:
                errors.append(manifest)
                continue
            done[manifest["partition"]] = manifest
        if errors:
            for f in futures:
                f.cancel()
            first = errors[0]
            raise PipelineError(f"stage {stage.name}, partition {first['partition']}: {first['error']}"
                                + (f" (and {len(errors) - 1} more partitions failed)" if len(errors) > 1 else ""))
    ordered = {p.id: done[p.id] for p in parts}
    report = stage.finalize(ctx, cfg, ordered)
    _remove_stale(stage_dir, set(keys))
    fingerprint = stable_hash({"base": base, "parts": {pid: m["outputs"] for pid, m in ordered.items()},
                               "report": report.get("fingerprint", "")})
    m_all = list(ordered.values())
    summary = StageSummary(stage.name, len(todo), reused, sum(p.units for p in parts), _sum_counts(m_all),
                           _quarantined(m_all), round(time.perf_counter() - t0, 3),
                           round(sum(m.get("cpu_s", 0.0) for m in m_all if m["partition"] in {p.id for p in todo}), 3))
    atomic_write_json(stage_manifest_path(ctx, stage.name), {
        "stage": stage.name, "config": cfg.to_dict(), "config_hash": cfg.config_hash(),
        "upstream": upstream, "base": base, "fingerprint": fingerprint, "partitions": keys,
        "totals": summary.counts, "quarantined": summary.quarantined, "report": report,
    })
    return summary


def _previous_manifest(ctx: BuildContext, stage: str) -> dict[str, Any] | None:
    path = stage_manifest_path(ctx, stage)
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:
        return None


def _remove_stale(stage_dir: Path, current: set[str]) -> None:
    """Delete partition manifests (and their outputs) of partitions that no longer exist."""
    parts_dir = stage_dir / "_parts"
    if not parts_dir.exists():
        return
    keep: set[str] = set()
    stale: list[dict[str, Any]] = []
    for path in sorted(parts_dir.glob("*.json")):
        m = json.loads(path.read_text())
        (keep.update(m.get("outputs", {})) if path.stem in current else stale.append(m))
        if path.stem not in current:
            path.unlink()
    for m in stale:
        for rel in m.get("outputs", {}):
            if rel not in keep and (stage_dir / rel).exists():
                (stage_dir / rel).unlink()


@dataclasses.dataclass
class BuildResult:
    ctx: BuildContext
    summaries: list[StageSummary]
    report: dict[str, Any]


def selected_stages(stages: Iterable[str] | None) -> list[str]:
    """The stages to run, in dependency order: the given ones (and what they need), or all available."""
    from pipeline.stages import ORDER, available, get_stage

    have = available()
    if stages is None:
        return have
    wanted: set[str] = set()
    todo = list(stages)
    while todo:
        name = todo.pop()
        if name not in ORDER:
            raise PipelineError(f"unknown stage {name!r}; known: {', '.join(ORDER)}")
        if name not in have:
            raise PipelineError(f"stage {name!r} is not available in this installation")
        if name not in wanted:
            wanted.add(name)
            todo.extend(get_stage(name).deps)
    return [s for s in ORDER if s in wanted]


def build(config: BuildConfig, *, split: str, nuscenes: str | Path, version: str, text: str | Path | None,
          out: str | Path, stages: Iterable[str] | None = None, client: Any = None,
          tokenizer: str | Path | None = None, image_tokens: int = 2025) -> BuildResult:
    """Run the build's stages in order on `client` (or a fresh cluster from `config.run`).

    With `tokenizer` (a local tokenizer folder) the stage-3 conversations' token lengths are measured
    (with `image_tokens` per image) and go into build_summary.json and the data card.
    """
    from pipeline.cluster import dask_client
    from pipeline.stages import get_stage

    if not Path(nuscenes).is_dir():
        raise PipelineError(f"nuScenes dataroot not found: {nuscenes}")
    if text is not None and not Path(text).is_dir():
        raise PipelineError(f"text sources folder not found: {text}")
    ctx = make_context(config, split=split, nuscenes=Path(nuscenes).resolve(), version=version,
                       text=Path(text).resolve() if text else None, out=Path(out).resolve())
    names = selected_stages(stages)
    t0 = time.perf_counter()
    session = nullcontext(client) if client is not None else dask_client(config.run.scheduler, config.run.workers)
    with session as c:
        summaries = [run_stage(c, get_stage(name), ctx, config) for name in names]
    report = {"split": split, "version": version, "stages": [s.to_dict() for s in summaries],
              "wall_s": round(time.perf_counter() - t0, 3), "config_hash": config.config_hash()}
    token_stats = None
    if tokenizer is not None and "text" in names:
        from pipeline.tokens import build_token_stats

        token_stats = build_token_stats(ctx, tokenizer, image_tokens=image_tokens)
        report["tokens"] = {k: v for k, v in token_stats.items() if k != "lengths"}
    report.update(_build_outputs(ctx, config, summaries, token_stats))
    atomic_write_json(ctx.out_path / "build_summary.json", report)
    return BuildResult(ctx, summaries, report)


def _build_outputs(ctx: BuildContext, config: BuildConfig, summaries: list[StageSummary],
                   token_stats: dict[str, Any] | None = None) -> dict[str, Any]:
    """Cards, croissant and build.json (pipeline.cards), when that module is installed."""
    try:
        from pipeline.cards import write_build_outputs
    except ImportError:
        log.info("pipeline.cards not available: no data card written")
        return {}
    return {"cards": write_build_outputs(ctx, config, summaries, tokenizer_stats=token_stats)}


def summary_table(summaries: list[StageSummary]) -> str:
    """The final per-stage table: partitions run/reused, records in/out/quarantined, wall and CPU time."""
    head = (f"{'stage':<8} {'run':>4} {'reused':>6} {'in':>8} {'out':>8} {'quar.':>6} {'wall s':>8} {'cpu s':>8}"
            "  other counts")
    lines = [head, "-" * len(head)]
    shown = {"in", "out", "quarantined"}
    for s in summaries:
        c = s.counts
        other = ", ".join(f"{k}={v}" for k, v in sorted(c.items()) if k not in shown and k in _SUMMARY_EXTRA)
        lines.append(f"{s.stage:<8} {s.partitions_run:>4} {s.partitions_reused:>6} {c.get('in', s.units):>8} "
                     f"{c.get('out', ''):>8} {s.quarantined:>6} {s.wall_s:>8.2f} {s.cpu_s:>8.2f}  {other}")
    return "\n".join(lines)


#: extra counts worth a glance in the summary table (units differ from in/out there)
_SUMMARY_EXTRA = ("orphaned", "sweep_records", "scenes_without_can", "examples", "skipped", "frames",
                  "pretrain_frames", "shards", "all_futures_valid")
