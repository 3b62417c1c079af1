"""Statistics of a build, measured from what is on disk (never estimated).

Sources: the shard set's `index.json` (shards, sizes, sha256, counts), the shards themselves (tar
headers for bytes per member; `meta.json`, `text.json` and the `offsets` array of `lidar.npz` for
per-sample facts), the index tables (keyframes and scenes of the split), every stage's
`_manifest.json` and `_quarantine/*.jsonl` (the accounting of bad input), and the text report.
Everything returned is plain JSON-able data; the card renders it, a test recomputes it.
"""

from __future__ import annotations

import json
import logging
import re
import tarfile
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import PipelineError, read_quarantine

log = logging.getLogger(__name__)

QUANTILES: tuple[float, ...] = (0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0)


def read_json(path: Path) -> Any | None:
    path = Path(path)
    if not path.exists():
        return None
    return json.loads(path.read_text())


def distribution(values: list[float] | np.ndarray) -> dict[str, Any]:
    """count, mean, min/p5/p25/median/p75/p95/max of a list of numbers (nulls when empty)."""
    arr = np.asarray(values, dtype=np.float64)
    names = ("min", "p5", "p25", "median", "p75", "p95", "max")
    if arr.size == 0:
        return {"count": 0, "mean": None, **{n: None for n in names}}
    qs = np.quantile(arr, QUANTILES)
    out: dict[str, Any] = {"count": int(arr.size), "mean": round(float(arr.mean()), 3)}
    out.update({n: round(float(q), 3) for n, q in zip(names, qs)})
    return out


# ------------------------------------------------------------------------------------------- shards
def shard_glob(urls: list[str]) -> str:
    """'keyframes-*.tar' when every url is <prefix><digits>.tar with one prefix; else '*.tar'."""
    prefixes = {m.group(1) for u in urls if (m := re.match(r"^(.*?)\d+\.tar$", u))}
    if len(prefixes) == 1 and all(re.match(r"^.*?\d+\.tar$", u) for u in urls):
        return f"{prefixes.pop()}*.tar"
    return "*.tar"


def _member_facts(name: str, f: Any, facts: dict[str, Any]) -> None:
    """Facts of one small member; `f` is the member's (seekable) file object inside the tar, so
    lidar.npz is opened as a zip and only its `offsets` / `frame_of_slot` arrays are read."""
    if name == "meta.json":
        meta = json.loads(f.read())
        facts["scene_name"] = meta.get("scene_name")
        facts["all_futures_valid"] = meta.get("all_futures_valid")
        sizes = meta.get("image_size") or []
        facts["image_size"] = "x".join(str(v) for v in sizes[0]) if sizes else None
    elif name == "text.json":
        text = json.loads(f.read())
        facts["masked"] = len(text.get("masked", []))
        facts["records"] = Counter(r.get("source", "?") for r in text.get("records", []))
    elif name == "lidar.npz":
        with np.load(f, allow_pickle=False) as z:
            offsets = np.asarray(z["offsets"], dtype=np.int64)
            slot = np.asarray(z["frame_of_slot"], dtype=np.int64) if "frame_of_slot" in z.files else np.zeros(1, int)
        f0 = int(slot.reshape(-1)[0])
        facts["points_frame0"] = int(offsets[f0 + 1] - offsets[f0])
        facts["lidar_frames"] = int(len(offsets) - 1)


def read_shard_facts(path: Path) -> list[dict[str, Any]]:
    """One dict per sample of a shard: key, member sizes, and the facts of its small members."""
    samples: list[dict[str, Any]] = []
    try:
        with tarfile.open(path, mode="r:") as tar:
            for info in tar:
                if not info.isfile():
                    continue
                key, _, member = info.name.rsplit("/", 1)[-1].partition(".")
                if not samples or samples[-1]["key"] != key:
                    samples.append({"key": key, "members": {}})
                samples[-1]["members"][member] = info.size
                if member in ("meta.json", "text.json", "lidar.npz"):
                    f = tar.extractfile(info)
                    if f is not None:
                        _member_facts(member, f, samples[-1])
    except (tarfile.TarError, OSError, ValueError, KeyError) as err:
        raise PipelineError(f"cannot read shard {path}: {err}") from err
    return samples


def shard_stats(set_dir: Path, index: dict[str, Any]) -> dict[str, Any]:
    """Shard counts/bytes from index.json, per-sample facts from the shards themselves."""
    shardlist = list(index.get("shardlist", []))
    urls = [s["url"] for s in shardlist]
    samples: list[dict[str, Any]] = []
    for s in shardlist:
        samples.extend(read_shard_facts(set_dir / s["url"]))
    sizes = [int(s["size"]) for s in shardlist]
    by_member: dict[str, list[int]] = {}
    for smp in samples:
        for m, n in smp["members"].items():
            by_member.setdefault(m, []).append(n)
    records: Counter = Counter()
    for smp in samples:
        records.update(smp.get("records", {}))
    per_sample = [sum(smp["members"].values()) for smp in samples]
    return {
        "glob": shard_glob(urls),
        "shards": len(shardlist),
        "bytes": int(sum(sizes)),
        "samples": int(sum(int(s["nsamples"]) for s in shardlist)),
        "samples_read": len(samples),
        "scenes": len({smp.get("scene_name") for smp in samples if smp.get("scene_name")}),
        "shard_bytes": distribution(sizes),
        "shard_samples": distribution([int(s["nsamples"]) for s in shardlist]),
        "sample_bytes": distribution(per_sample),
        "member_bytes": {m: {"samples": len(v), "mean": round(float(np.mean(v)), 1), "min": int(min(v)),
                             "max": int(max(v)), "total": int(sum(v))} for m, v in sorted(by_member.items())},
        "points_per_frame": distribution([smp["points_frame0"] for smp in samples if "points_frame0" in smp]),
        "points_values": [smp["points_frame0"] for smp in samples if "points_frame0" in smp],
        "all_futures_valid": sum(1 for smp in samples if smp.get("all_futures_valid") is True),
        "image_sizes": dict(sorted(Counter(smp["image_size"] for smp in samples if smp.get("image_size")).items())),
        "masked_examples": int(sum(smp.get("masked", 0) for smp in samples)),
        "keyframes_with_masked": sum(1 for smp in samples if smp.get("masked", 0) > 0),
        "text_records": dict(sorted(records.items())),
    }


# -------------------------------------------------------------------------------------- index tables
def split_stats(split_dir: Path) -> dict[str, Any]:
    """Keyframes and scenes of the split from the index tables (None where a table is absent)."""
    out: dict[str, Any] = {"keyframes": None, "scenes": None, "scenes_with_can": None}
    index_dir = split_dir / "index"
    kf, sc = index_dir / "keyframes.parquet", index_dir / "scenes.parquet"
    import pyarrow.parquet as pq

    if kf.exists():
        t = pq.read_table(kf, columns=["scene_name"])
        out["keyframes"] = t.num_rows
        out["scenes"] = len(set(t.column("scene_name").to_pylist()))
    if sc.exists():
        t = pq.read_table(sc)
        out["scenes"] = t.num_rows
        if "can_available" in t.column_names:
            out["scenes_with_can"] = sum(bool(v) for v in t.column("can_available").to_pylist())
    return out


# ------------------------------------------------------------------------------------- accounting
def _source_parts(stage_dir: Path) -> dict[str, dict[str, Any]]:
    """Counts of partitions that are whole sources (the text stage partitions by source)."""
    from pipeline.constants import TEXT_SOURCES

    out = {}
    for path in sorted((stage_dir / "_parts").glob("*.json")):
        part = json.loads(path.read_text())
        if part.get("partition") in TEXT_SOURCES:
            c = part.get("counts", {})
            out[part["partition"]] = {"in": c.get("in"), "out": c.get("out"), "quarantined": c.get("quarantined")}
    return out


def accounting(split_dir: Path, manifests: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Per stage: units in / out / quarantined (manifest totals), per source where the stage's
    partitions are sources, the other counters, and the quarantine records by (source, reason)
    from `_quarantine/*.jsonl`."""
    stages: dict[str, Any] = {}
    for name, m in manifests.items():
        totals = m.get("totals", {})
        recs = read_quarantine(sorted((split_dir / name / "_quarantine").glob("*.jsonl")))
        by = Counter((r.source or "nuscenes", r.reason) for r in recs)
        stages[name] = {
            "in": totals.get("in"), "out": totals.get("out"),
            "quarantined": m.get("quarantined", totals.get("quarantined")),
            "quarantine_records": len(recs),
            "sources": _source_parts(split_dir / name),
            "other": {k: v for k, v in sorted(totals.items()) if k not in ("in", "out", "quarantined")},
            "reasons": [{"source": s, "reason": r, "count": n} for (s, r), n in sorted(by.items())],
        }
    return stages


def text_sources(report: dict[str, Any] | None) -> dict[str, dict[str, Any]]:
    """Per-source numbers of the text report ({source: {metric: number}}), whatever its nesting:
    `report["sources"][name]` or `report[name]`; nested dicts flattened as 'a.b'."""
    if not report:
        return {}
    from pipeline.constants import TEXT_SOURCES

    block = report.get("sources") if isinstance(report.get("sources"), dict) else report
    out = {}
    for name, value in block.items():
        if isinstance(value, dict) and (name in TEXT_SOURCES or block is not report):
            out[name] = {k: v for k, v in value.items() if isinstance(v, (int, float, str)) or v is None}
    return out


def text_reasons(report: dict[str, Any] | None) -> list[dict[str, Any]]:
    """[(source, reason, count)] from the per-source reason mappings of the text report."""
    rows = []
    for name, value in (((report or {}).get("sources") or {}).items()):
        for key, sub in (value.items() if isinstance(value, dict) else []):
            if isinstance(sub, dict):
                rows += [{"source": name, "reason": f"{key}: {r}", "count": n} for r, n in sorted(sub.items())
                         if isinstance(n, int) and not isinstance(n, bool)]
    return rows


def _flat_numbers(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, bool):
            out[key] = v
        elif isinstance(v, (int, float)):
            out[key] = v
        elif isinstance(v, dict) and len(prefix.split(".")) < 3:
            out.update(_flat_numbers(v, f"{key}."))
    return out


def stage_report_numbers(manifests: dict[str, dict[str, Any]], stage: str) -> dict[str, Any]:
    m = manifests.get(stage) or {}
    return _flat_numbers(m.get("report") or {})


def measure(split_dir: Path, set_name: str, manifests: dict[str, dict[str, Any]],
            tokenizer_stats: dict[str, Any] | None = None) -> dict[str, Any]:
    """All statistics of one shard set of a split (see the module docstring for the sources)."""
    set_dir = split_dir / set_name
    text_report = read_json(split_dir / "text" / "report.json")
    index = read_json(set_dir / "index.json")
    if index is None:
        raise PipelineError(f"no index.json in {set_dir}: the shards stage has not written this set")
    return {
        "set": set_name,
        "split": index.get("split", split_dir.name),
        "schema_version": index.get("schema_version"),
        "config_hash": index.get("config_hash"),
        "index_nsamples": index.get("nsamples"),
        "split_tables": split_stats(split_dir),
        "shards": shard_stats(set_dir, index),
        "accounting": accounting(split_dir, manifests),
        "text": text_sources(text_report),
        "text_reasons": text_reasons(text_report),
        "augment": stage_report_numbers(manifests, "augment"),
        "poses": stage_report_numbers(manifests, "poses"),
        "tokens": tokenizer_stats,
    }
