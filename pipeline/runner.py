"""The stage runner: partitions on dask, atomic outputs, manifests, skip-on-rerun, accounting.

A stage (subclass of `Stage`) declares its name, the stages it depends on, and its config section.
The driver asks it for partitions (small, plain descriptions of work, e.g. a few scene names),
submits one dask task per partition that is not already finished, and gathers small manifests
(counts and output checksums; never data). Layout under the build's split folder:

    <split>/<stage>/...                 outputs, each written atomically by its task
    <split>/<stage>/_parts/<id>.json    partition manifest, written LAST by the task
    <split>/<stage>/_manifest.json      stage manifest, written last by the driver

A partition is reused when its manifest's key (stage config hash, upstream fingerprints, partition
fingerprint) equals the key the driver computes now and all its outputs exist with their recorded
sizes. Re-running after a crash therefore redoes exactly the unfinished partitions.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from pathlib import Path
from typing import Any, ClassVar

from pipeline.config import Config, stable_hash
from pipeline.errors import DataError, PipelineError, Quarantine
from pipeline.files import atomic_write_json

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class BuildContext:
    """Plain, picklable facts every task needs (paths are strings; no dataset objects)."""

    split: str
    out: str                      # the split's output folder: OUT/<split>
    nuscenes: str                 # dataroot
    version: str
    text: str | None
    on_error: str = "quarantine"
    configs: tuple[tuple[str, str], ...] = ()   # (stage, canonical json of its config dict)

    @property
    def out_path(self) -> Path:
        return Path(self.out)

    def stage_dir(self, stage: str) -> Path:
        return self.out_path / stage

    def config_dict(self, stage: str) -> dict[str, Any]:
        return json.loads(dict(self.configs)[stage])


@dataclasses.dataclass(frozen=True)
class Partition:
    """A unit of work: an id (file-name safe) and the plain payload the task reads."""

    id: str
    payload: dict[str, Any]
    units: int = 0                 # how many samples/records it covers (for samples/s)

    def fingerprint(self) -> str:
        return stable_hash(self.payload)


@dataclasses.dataclass
class PartResult:
    """What a task returns and stores as its partition manifest (small)."""

    counts: dict[str, Any]
    outputs: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)  # relpath -> {size, sha256}
    #: per-source, per-reason counts of quarantined UNITS; None = count the quarantine records
    quarantine: dict[str, dict[str, int]] | None = None


class Stage:
    """Base class of a stage. Subclasses set `name`, `deps`, `config_cls` and implement the hooks."""

    name: ClassVar[str]
    deps: ClassVar[tuple[str, ...]] = ()
    config_cls: ClassVar[type[Config]]

    def input_fingerprint(self, ctx: BuildContext, config: Config) -> str:
        """Fingerprint of inputs outside the build (e.g. source file checksums); driver side."""
        return ""

    def partitions(self, ctx: BuildContext, config: Config) -> list[Partition]:
        raise NotImplementedError

    def run(self, ctx: BuildContext, config: Config, part: Partition, quarantine: Quarantine) -> PartResult:
        """Worker side: do the partition's work, write outputs atomically, return the manifest."""
        raise NotImplementedError

    def finalize(self, ctx: BuildContext, config: Config, results: dict[str, dict[str, Any]]) -> dict[str, Any]:
        """Driver side, after every partition: write stage-level outputs, return a small report."""
        return {}


def stage_manifest_path(ctx: BuildContext, stage: str) -> Path:
    return ctx.stage_dir(stage) / "_manifest.json"


def read_stage_manifest(ctx: BuildContext, stage: str) -> dict[str, Any]:
    path = stage_manifest_path(ctx, stage)
    if not path.exists():
        raise PipelineError(f"stage {stage!r} has not been built: {path} is missing")
    return json.loads(path.read_text())


def output_entry(root: Path, path: Path, sha256: str | None = None) -> tuple[str, dict[str, Any]]:
    """(path relative to `root`, {size, sha256}); `sha256` when the writer hashed the bytes as it wrote them
    (then the file is not read again)."""
    from pipeline.files import sha256_file

    rel = str(path.relative_to(root))
    return rel, {"size": path.stat().st_size, "sha256": sha256 if sha256 is not None else sha256_file(path)}


def run_partition_task(stage_name: str, ctx: BuildContext, part: Partition, key: str) -> dict[str, Any]:
    """The dask task: run one partition, write its manifest last. Data errors under strict are
    returned (not raised) so dask does not retry them; bugs raise and are retried, then surface."""
    from pipeline.stages import get_stage

    stage = get_stage(stage_name)
    config = stage.config_cls.from_dict(ctx.config_dict(stage_name))
    quarantine = Quarantine(stage_name, ctx.on_error)  # type: ignore[arg-type]
    t0, c0 = time.perf_counter(), time.process_time()
    _fault_delay(stage_name)
    try:
        result = stage.run(ctx, config, part, quarantine)
    except DataError as err:
        return {"error": err.message(), "partition": part.id}
    stage_dir = ctx.stage_dir(stage_name)
    if quarantine.records:
        qpath = stage_dir / "_quarantine" / f"{part.id}.jsonl"
        quarantine.write_jsonl(qpath)
        rel, entry = output_entry(stage_dir, qpath)
        result.outputs[rel] = entry
    manifest = {
        "stage": stage_name, "partition": part.id, "key": key, "units": part.units,
        "counts": result.counts, "outputs": result.outputs,
        "quarantine": result.quarantine if result.quarantine is not None else quarantine.counts(),
        "wall_s": round(time.perf_counter() - t0, 4), "cpu_s": round(time.process_time() - c0, 4),
    }
    atomic_write_json(stage_dir / "_parts" / f"{part.id}.json", manifest)
    return manifest


def _fault_delay(stage_name: str) -> None:
    """Fault injection for the resilience tests: `PIPELINE_FAULT_DELAY=stage:seconds` (set in a worker's
    environment) makes every task of that stage sleep first, so a test can kill the worker mid-task."""
    spec = os.environ.get("PIPELINE_FAULT_DELAY", "")
    for item in filter(None, spec.split(",")):
        name, _, seconds = item.partition(":")
        if name == stage_name:
            time.sleep(float(seconds))


def reusable(stage_dir: Path, part_id: str, key: str) -> dict[str, Any] | None:
    path = stage_dir / "_parts" / f"{part_id}.json"
    if not path.exists():
        return None
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    if manifest.get("key") != key:
        return None
    for rel, entry in manifest.get("outputs", {}).items():
        p = stage_dir / rel
        if not p.exists() or p.stat().st_size != entry["size"]:
            return None
    return manifest
