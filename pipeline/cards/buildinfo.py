"""build.json: the machine-readable record of one split's build (`OUT/<split>/build.json`).

Holds the package version, the git commit of the package source (when it is a git checkout),
the config and its hashes, cheap fingerprints of the inputs, every stage's `_manifest.json`
as written by the driver, and timings. Validated against `schemas/build_info.json`.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import subprocess
from pathlib import Path
from typing import Any, Iterable

from pipeline.config import stable_hash
from pipeline.files import atomic_write_json

log = logging.getLogger(__name__)

SCHEMA = "build_info"


def package_source_dir() -> Path:
    import pipeline

    return Path(pipeline.__file__).resolve().parent


def git_info(source_dir: Path | None = None) -> dict[str, Any]:
    """{commit, dirty, source_dir}: `git rev-parse HEAD` in the package's source dir, or nulls
    when that directory is not inside a git checkout (an installed wheel) or git is missing."""
    source_dir = Path(source_dir or package_source_dir())
    info: dict[str, Any] = {"commit": None, "dirty": None, "source_dir": str(source_dir)}
    commit = _git(source_dir, "rev-parse", "HEAD")
    if commit is None:
        return info
    info["commit"] = commit
    status = _git(source_dir, "status", "--porcelain", "--untracked-files=no")
    info["dirty"] = None if status is None else bool(status)
    return info


def _git(cwd: Path, *args: str) -> str | None:
    if not cwd.is_dir():
        return None
    env = dict(os.environ, GIT_CEILING_DIRECTORIES=str(cwd.parent.parent))
    try:
        res = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=20, env=env)
    except (OSError, subprocess.TimeoutExpired) as err:
        log.info("git %s unavailable in %s: %s", args[0], cwd, err)
        return None
    if res.returncode != 0:
        log.info("not a git checkout (%s): %s", cwd, res.stderr.strip()[:200])
        return None
    return res.stdout.strip()


def tree_fingerprint(root: Path | str, patterns: Iterable[str] = ("**/*",)) -> dict[str, Any]:
    """A cheap fingerprint of a folder: hash of every file's (relative path, size, mtime_ns).

    Reading whole datasets (hundreds of GB) to hash them is not affordable per build; a changed,
    added or removed file still changes this. `fingerprint` is None when the folder is absent.
    """
    root = Path(root)
    out: dict[str, Any] = {"path": str(root), "fingerprint": None, "files": 0, "bytes": 0,
                           "method": "sha256 of sorted (relpath, size, mtime_ns)"}
    if not root.exists():
        return out
    entries = []
    for pattern in patterns:
        for p in root.glob(pattern):
            if p.is_file():
                st = p.stat()
                entries.append((str(p.relative_to(root)), st.st_size, st.st_mtime_ns))
    entries = sorted(set(entries))
    out.update(fingerprint=stable_hash(entries, length=32), files=len(entries),
               bytes=sum(e[1] for e in entries))
    return out


def input_fingerprints(ctx: Any) -> dict[str, Any]:
    """nuScenes: the version's tables + CAN bus + maps (blobs are covered by the tables' sizes/paths
    and checked per file by the stages). Text: every file of each source folder."""
    nus = tree_fingerprint(ctx.nuscenes, (f"{ctx.version}/*.json", "can_bus/*.json", "maps/*"))
    text = None
    if ctx.text and Path(ctx.text).exists():
        text = {d.name: tree_fingerprint(d) for d in sorted(Path(ctx.text).iterdir()) if d.is_dir()}
    return {"nuscenes": nus, "text": text}


def read_manifests(split_dir: Path) -> dict[str, dict[str, Any]]:
    """Every `<split>/<stage>/_manifest.json` present, in stage order when known."""
    from pipeline.stages import ORDER

    found = {p.parent.name: p for p in sorted(split_dir.glob("*/_manifest.json"))}
    names = [s for s in ORDER if s in found] + sorted(set(found) - set(ORDER))
    return {name: json.loads(found[name].read_text()) for name in names}


def _summary_dict(s: Any) -> dict[str, Any]:
    return s.to_dict() if hasattr(s, "to_dict") else dict(s)


def timings(summaries: Iterable[Any]) -> dict[str, Any]:
    stages = {}
    for s in summaries:
        d = _summary_dict(s)
        stages[d["stage"]] = {k: d.get(k) for k in ("wall_s", "cpu_s", "partitions_run", "partitions_reused",
                                                     "skipped", "units", "quarantined")}
    return {"stages": stages,
            "total_wall_s": round(sum(float(v["wall_s"] or 0) for v in stages.values()), 3),
            "total_cpu_s": round(sum(float(v["cpu_s"] or 0) for v in stages.values()), 3)}


def build_info(ctx: Any, config: Any, summaries: Iterable[Any],
               outputs: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """The build.json document (not written)."""
    import pipeline
    from pipeline.resources import load_schema

    split_dir = Path(ctx.out)
    manifests = read_manifests(split_dir)
    return {
        "schema_version": load_schema(SCHEMA)["version"],
        "package": {"name": "hermes-shards", "version": pipeline.__version__},
        "git": git_info(),
        "split": ctx.split,
        "nuscenes_version": ctx.version,
        "inputs": input_fingerprints(ctx),
        "config": config.to_dict(),
        "config_hash": config.config_hash(),
        "stage_config_hashes": {name: config.stage(name).config_hash() for name in config.STAGE_FIELDS},
        "stages": manifests,
        "stage_order": list(manifests),
        "timings": timings(summaries),
        "outputs": outputs or {},
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }


def write_build_json(ctx: Any, config: Any, summaries: Iterable[Any],
                     outputs: dict[str, dict[str, Any]] | None = None) -> Path:
    """Validate and atomically write `OUT/<split>/build.json`; returns its path."""
    from pipeline.schema import validate_json

    doc = build_info(ctx, config, summaries, outputs)
    validate_json(doc, SCHEMA)
    path = Path(ctx.out) / "build.json"
    atomic_write_json(path, doc)
    log.info("wrote %s", path)
    return path
