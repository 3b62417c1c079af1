"""Stage `text`: read the four language sources once and join their records onto the split's keyframes.

Partitioning: ONE partition per source present (the sources are read and normalised exactly once;
reading every source in every scene partition would multiply the cost by the partition count). The
task reads the index tables (keyframes: token -> scene partition, camera paths; samples_all: every
token of the dataroot), writes the joined records as JSON lines per scene partition
(`text/<source>/<scene partition>.jsonl`, read back with `load_text`) and the covered tokens
(`text/<source>/_covered.json`). finalize() writes `text/report.json` and returns it.

Accounting per source: `read` = `joined` + `quarantined` + `orphaned`, where `read` counts records
yielded plus quarantine entries (a bad file or keyframe is one entry), `orphaned` counts valid
records whose token is not a keyframe of the split (`orphaned_unknown`: of those, tokens not in
the dataroot at all). Orphans are normal (a train build sees the val records) and never stop a build;
each is listed in `text/<source>/_orphans.jsonl` (token, kind, position, file, in_dataroot).
"""

from __future__ import annotations

import json
import logging
from collections import defaultdict
from pathlib import Path
from typing import Any, Callable, Iterator

import pyarrow.parquet as pq

from pipeline.config import stable_hash
from pipeline.configs import TextConfig
from pipeline.errors import Quarantine
from pipeline.files import atomic_write_bytes, atomic_write_json, atomic_write_jsonl, sha256_file
from pipeline.runner import BuildContext, Partition, PartResult, Stage, output_entry
from pipeline.sources.records import TextRecord

log = logging.getLogger(__name__)
SOURCE_ORDER: tuple[str, ...] = ("omnidrive", "nuinteract", "nuscenes_qa", "drivelm")


def reader(source: str) -> Callable[..., Iterator[TextRecord]]:
    from pipeline.sources import drivelm, nuinteract, nuscenes_qa, omnidrive

    return {"omnidrive": omnidrive.read_omnidrive, "nuinteract": nuinteract.read_nuinteract,
            "nuscenes_qa": nuscenes_qa.read_nuscenes_qa, "drivelm": drivelm.read_drivelm}[source]


def source_root(ctx: BuildContext, source: str) -> Path | None:
    if not ctx.text:
        return None
    root = Path(ctx.text) / source
    return root if root.is_dir() else None


def source_digest(root: Path) -> str:
    """Hash of (relative path, size, sha256) of every file below root (mtime-free)."""
    entries = [(str(p.relative_to(root)), p.stat().st_size, sha256_file(p))
               for p in sorted(root.rglob("*")) if p.is_file()]
    return stable_hash(entries)


class TextStage(Stage):
    name = "text"
    deps = ("index",)
    config_cls = TextConfig

    def __init__(self) -> None:
        self._digests: dict[tuple[str, str], str] = {}

    def _digest(self, ctx: BuildContext, source: str) -> str:
        root = source_root(ctx, source)
        if root is None:
            return "absent"
        key = (str(root), source)
        if key not in self._digests:
            self._digests[key] = source_digest(root)
        return self._digests[key]

    def input_fingerprint(self, ctx: BuildContext, config: TextConfig) -> str:
        return stable_hash({s: self._digest(ctx, s) for s in config.sources})

    def partitions(self, ctx: BuildContext, config: TextConfig) -> list[Partition]:
        parts = []
        for source in config.sources:
            if source not in SOURCE_ORDER:
                raise ValueError(f"unknown text source {source!r}; known: {SOURCE_ORDER}")
            if source_root(ctx, source) is not None:
                parts.append(Partition(id=source, payload={"source": source, "digest": self._digest(ctx, source)}))
        return parts

    def run(self, ctx: BuildContext, config: TextConfig, part: Partition, quarantine: Quarantine) -> PartResult:
        source = part.payload["source"]
        keyframes = _keyframes(ctx)
        in_dataroot = _dataroot_tokens(ctx)
        kwargs: dict[str, Any] = {"max_text_chars": config.max_text_chars}
        if source == "drivelm" and config.drivelm_check_image_paths:
            kwargs["image_paths"] = {t: kf["cams"] for t, kf in keyframes.items()}
        by_part: dict[str, list[TextRecord]] = defaultdict(list)
        counts = {"yielded": 0, "joined": 0, "orphaned": 0, "orphaned_unknown": 0}
        orphans: list[dict[str, Any]] = []
        for rec in reader(source)(source_root(ctx, source), quarantine, **kwargs):
            counts["yielded"] += 1
            kf = keyframes.get(rec.sample_token)
            if kf is None:
                counts["orphaned"] += 1
                counts["orphaned_unknown"] += rec.sample_token not in in_dataroot
                orphans.append({"sample_token": rec.sample_token, "kind": rec.kind, "position": rec.position,
                                "file": rec.file, "in_dataroot": rec.sample_token in in_dataroot})
                continue
            counts["joined"] += 1
            by_part[kf["partition"]].append(rec)
        return self._write(ctx, source, by_part, counts, len(quarantine.records), orphans)

    def _write(self, ctx: BuildContext, source: str, by_part: dict[str, list[TextRecord]], counts: dict[str, int],
               n_quarantined: int, orphans: list[dict[str, Any]]) -> PartResult:
        out_dir = ctx.stage_dir(self.name) / source
        outputs: dict[str, dict[str, Any]] = {}
        orphan_path = out_dir / "_orphans.jsonl"   # listed, never silently dropped
        atomic_write_jsonl(orphan_path, orphans)
        rel, entry = output_entry(ctx.stage_dir(self.name), orphan_path)
        outputs[rel] = entry
        covered: set[str] = set()
        for pid in sorted(by_part):
            path = out_dir / f"{pid}.jsonl"
            atomic_write_bytes(path, "".join(r.to_json() + "\n" for r in by_part[pid]).encode())
            rel, entry = output_entry(ctx.stage_dir(self.name), path)
            outputs[rel] = entry
            covered.update(r.sample_token for r in by_part[pid])
        cov_path = out_dir / "_covered.json"
        atomic_write_json(cov_path, sorted(covered))
        rel, entry = output_entry(ctx.stage_dir(self.name), cov_path)
        outputs[rel] = entry
        read = counts["yielded"] + n_quarantined
        result = {"in": read, "out": counts["joined"], "read": read, "joined": counts["joined"],
                  "quarantined": n_quarantined, "orphaned": counts["orphaned"],
                  "orphaned_unknown": counts["orphaned_unknown"], "keyframes_covered": len(covered)}
        log.info("text %s: %s", source, result)
        return PartResult(counts=result, outputs=outputs)

    def finalize(self, ctx: BuildContext, config: TextConfig, results: dict[str, dict[str, Any]]) -> dict[str, Any]:
        n_keyframes = len(_keyframes(ctx))
        covered: set[str] = set()
        sources: dict[str, Any] = {}
        for source in config.sources:
            manifest = results.get(source)
            if manifest is None:
                sources[source] = {"status": "absent"}
                log.warning("text source %s absent: the build has no %s records", source, source)
                continue
            c = manifest["counts"]
            sources[source] = {"status": "ok", **{k: c[k] for k in ("read", "joined", "quarantined", "orphaned",
                                                                    "orphaned_unknown", "keyframes_covered")},
                               "quarantine_reasons": manifest.get("quarantine", {}).get(source, {})}
            covered.update(json.loads((ctx.stage_dir(self.name) / source / "_covered.json").read_text()))
        report = {"split": ctx.split, "keyframes": n_keyframes, "keyframes_with_text": len(covered),
                  "keyframes_without_text": n_keyframes - len(covered), "sources": sources}
        atomic_write_json(ctx.stage_dir(self.name) / "report.json", report)
        return report


def _keyframes(ctx: BuildContext) -> dict[str, dict[str, Any]]:
    """sample token -> {partition, cams {channel: path}} of the split's keyframes."""
    rows = pq.read_table(ctx.stage_dir("index") / "keyframes.parquet",
                         columns=["sample_token", "partition", "cams"]).to_pylist()
    return {r["sample_token"]: {"partition": r["partition"],
                                "cams": {c["channel"]: c["path"] for c in (r["cams"] or [])}} for r in rows}


def _dataroot_tokens(ctx: BuildContext) -> set[str]:
    path = ctx.stage_dir("index") / "samples_all.parquet"
    return set(pq.read_table(path, columns=["sample_token"]).column("sample_token").to_pylist())


def load_text(ctx: BuildContext, partition_id: str) -> dict[str, list[TextRecord]]:
    """The joined records of one scene partition: {sample_token: [records, source order then position]}."""
    out: dict[str, list[TextRecord]] = defaultdict(list)
    base = ctx.stage_dir("text")
    for source in SOURCE_ORDER:
        path = base / source / f"{partition_id}.jsonl"
        if not path.exists():
            continue
        for line in path.read_text(encoding="utf-8").splitlines():
            if line:
                rec = TextRecord.from_dict(json.loads(line))
                out[rec.sample_token].append(rec)
    return dict(out)
