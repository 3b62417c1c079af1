"""Stage `index`: nuScenes tables (through the devkit, loaded once) -> plain Parquet tables of a split.

Outputs under OUT/<split>/index/: keyframes.parquet, sweeps.parquet, scenes.parquet,
samples_all.parquet (schemas in `pipeline.stages.index_tables`, contracts in schemas/index_*.json).
One task loads the devkit and extracts plain records; the downstream stages partition by the
`partition` column (groups of `IndexConfig.scenes_per_partition` scenes).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from pipeline import nusc as nu
from pipeline.configs import IndexConfig
from pipeline.constants import CAMERAS, LIDAR
from pipeline.errors import DataError, Quarantine
from pipeline.files import sha256_file
from pipeline.runner import BuildContext, Partition, PartResult, Stage, output_entry
from pipeline.stages.index_tables import KEYFRAMES, SAMPLES_ALL, SCENES, SWEEPS, write_table

log = logging.getLogger(__name__)

_POSE_KEYS = ("sensor2ego_translation", "sensor2ego_rotation", "ego2global_translation", "ego2global_rotation")


class IndexStage(Stage):
    name = "index"
    deps = ()
    config_cls = IndexConfig

    def input_fingerprint(self, ctx: BuildContext, config: IndexConfig) -> str:
        root = Path(ctx.nuscenes)
        parts = {}
        for p in sorted((root / ctx.version).glob("*.json")):
            parts[p.name] = sha256_file(p)
        can = root / "can_bus"
        if can.is_dir():
            parts["can_bus"] = sorted((p.name, p.stat().st_size, int(p.stat().st_mtime)) for p in can.glob("*_pose.json"))
        return json.dumps(parts, sort_keys=True)

    def partitions(self, ctx: BuildContext, config: IndexConfig) -> list[Partition]:
        names = nu.split_scene_names(ctx.version, ctx.split)
        return [Partition("all", {"version": ctx.version, "split": ctx.split, "scenes": len(names)}, units=0)]

    def run(self, ctx: BuildContext, config: IndexConfig, part: Partition, quarantine: Quarantine) -> PartResult:
        root = Path(ctx.nuscenes)
        nusc = nu.load_nuscenes(ctx.version, root)
        wanted = nu.split_scene_names(ctx.version, ctx.split)
        scenes = list(nu.iter_scenes(nusc, wanted))
        present = {s["name"] for s in scenes}
        partition_of = {s["name"]: f"p{i // config.scenes_per_partition:04d}" for i, s in enumerate(scenes)}
        keyframes: list[dict[str, Any]] = []
        sweeps: list[dict[str, Any]] = []
        scene_rows: list[dict[str, Any]] = []
        counts = {"scenes_in_split": len(wanted), "scenes_present": len(present), "in": 0, "out": 0,
                  "quarantined": 0, "sweep_records": 0, "scenes_without_can": 0}
        scene_of_sample = {s["token"]: s["name"] for s in nusc.scene}
        per_scene: dict[str, list[str]] = {}
        for s in nusc.sample:
            per_scene.setdefault(s["scene_token"], []).append(s["token"])
        for scene in scenes:
            members = per_scene.get(scene["token"], [])
            n_in = len(members)
            counts["in"] += n_in
            rows, sw, srow = self._scene(nusc, root, scene, partition_of[scene["name"]], config, quarantine,
                                         members)
            if rows is None:
                counts["quarantined"] += n_in
                continue
            counts["quarantined"] += n_in - len(rows)
            keyframes += rows
            sweeps += sw
            scene_rows.append({k: v for k, v in srow.items() if k != "quarantined"})
            counts["scenes_without_can"] += 0 if srow["can_available"] else 1
        counts["out"] = len(keyframes)
        counts["sweep_records"] = len(sweeps)
        by_kind = _records_by_kind(quarantine)
        counts["sweeps_quarantined"] = by_kind.get("sweep", 0) + by_kind.get("sweep_chain", 0)
        counts["can_files_quarantined"] = by_kind.get("can_bus", 0)
        split_tokens = {r["sample_token"] for r in keyframes}
        samples_all = sorted(({"sample_token": s["token"], "scene_name": scene_of_sample.get(s["scene_token"], ""),
                               "in_split": s["token"] in split_tokens} for s in nusc.sample),
                             key=lambda r: (r["scene_name"], r["sample_token"]))
        out_dir = ctx.stage_dir(self.name)
        outputs = {}
        for name, rows, schema in (("keyframes", keyframes, KEYFRAMES), ("sweeps", sweeps, SWEEPS),
                                   ("scenes", scene_rows, SCENES), ("samples_all", samples_all, SAMPLES_ALL)):
            path = out_dir / f"{name}.parquet"
            write_table(rows, schema, path)
            rel, entry = output_entry(out_dir, path)
            outputs[rel] = entry
        return PartResult(counts=counts, outputs=outputs, quarantine=keyframe_reasons(quarantine))

    def _scene(self, nusc: Any, root: Path, scene: dict[str, Any], pid: str, config: IndexConfig,
               quarantine: Quarantine, members: list[str]) -> tuple[list[dict[str, Any]] | None, list[dict[str, Any]], dict[str, Any]]:
        """Rows of one scene; a broken chain quarantines every sample of the scene (one record each)."""
        try:
            tokens = nu.scene_sample_tokens(nusc, scene)
        except DataError as err:
            for token in members or [f"scene:{scene['name']}"]:
                quarantine.handle(err, token)
            return None, [], {}
        log_rec = nusc.get("log", scene["log_token"])
        can_msgs, can_reason = self._can(root, scene["name"], quarantine)
        rows: list[dict[str, Any]] = []
        n_bad = 0
        for token in tokens:
            try:
                rows.append(self._keyframe(nusc, root, token, scene, log_rec, pid, config, can_msgs))
            except DataError as err:
                quarantine.handle(err, token)
                n_bad += 1
        on_chain = set(tokens)
        for token in members:
            if token not in on_chain:
                quarantine.handle(DataError("sample is not on its scene's next-chain", table="sample",
                                            record=token, field="next", detail=f"scene {scene['name']}"), token)
        for i, r in enumerate(rows):
            r["frame_idx"] = i
        sw = self._sweeps(nusc, root, rows[0], scene["name"], pid, quarantine) if rows else []
        srow = {"scene_token": scene["token"], "scene_name": scene["name"], "partition": pid,
                "nbr_samples": int(scene["nbr_samples"]), "n_keyframes": len(rows),
                "can_available": can_msgs is not None, "can_reason": can_reason, "quarantined": n_bad}
        return rows, sw, srow

    @staticmethod
    def _can(root: Path, scene_name: str, quarantine: Quarantine) -> tuple[list[dict[str, Any]] | None, str]:
        try:
            return nu.read_can_pose(root, scene_name)
        except DataError as err:
            quarantine.handle(err, f"can_bus:{scene_name}")
            return None, err.reason

    @staticmethod
    def _keyframe(nusc: Any, root: Path, token: str, scene: dict[str, Any], log_rec: dict[str, Any], pid: str,
                  config: IndexConfig, can_msgs: list[dict[str, Any]] | None) -> dict[str, Any]:
        sample = nusc.get("sample", token)
        ts = nu._int_timestamp(sample["timestamp"], "sample", token)
        chans = nu.sample_channels(sample)
        lidar = nu.sd_record(nusc, chans[LIDAR], root)
        cams = []
        for cam in CAMERAS:
            rec = nu.sd_record(nusc, chans[cam], root)
            if len(rec["intrinsic"]) != 9:
                raise DataError("camera has no intrinsic", table="calibrated_sensor", record=chans[cam],
                                field="camera_intrinsic")
            cams.append({"channel": cam, **{k: rec[k] for k in ("sd_token", "path", "timestamp", "size", "width",
                                                                  "height", "intrinsic", *_POSE_KEYS)}})
        sweeps = []
        prev = lidar["prev"]
        while prev and len(sweeps) < config.max_prev_sweeps:
            rec = nu.sd_record(nusc, prev, root)
            sweeps.append(_lidar_struct(rec))
            prev = rec["prev"]
        after = before = None
        if can_msgs is not None:
            after, before = nu.can_choices(can_msgs, ts)
        return {
            "sample_token": token, "scene_token": scene["token"], "scene_name": scene["name"],
            "log_token": scene["log_token"], "location": log_rec.get("location", ""), "timestamp": ts,
            "prev": sample["prev"], "next": sample["next"], "frame_idx": 0, "partition": pid,
            "lidar": _lidar_struct(lidar), "cams": cams, "lidar_sweeps": sweeps,
            "can_available": can_msgs is not None, "can_after": after, "can_at_or_before": before,
        }

    @staticmethod
    def _sweeps(nusc: Any, root: Path, first: dict[str, Any], scene_name: str, pid: str,
                quarantine: Quarantine) -> list[dict[str, Any]]:
        """Every sample_data of the 7 channels, walked from the scene's first GOOD keyframe row (the first
        sample may be the one quarantined); a bad record quarantines that sweep only (unit `sweep:<sd>`)."""
        chans = {LIDAR: first["lidar"]["sd_token"], **{c["channel"]: c["sd_token"] for c in first["cams"]}}
        rows = []
        for channel in sorted(chans):
            try:
                chain = nu.channel_chain(nusc, chans[channel])
            except DataError as err:
                quarantine.handle(err, f"sweep_chain:{scene_name}:{channel}")
                continue
            for sd_token in chain:
                try:
                    rec = nu.sd_record(nusc, sd_token, root)
                except DataError as err:
                    quarantine.handle(err, f"sweep:{sd_token}")
                    continue
                sd = nusc.get("sample_data", sd_token)
                rows.append({"sd_token": sd_token, "sample_token": sd["sample_token"], "scene_name": scene_name,
                             "partition": pid, "channel": channel,
                             **{k: rec[k] for k in ("timestamp", "is_key_frame", "path", "size", "width", "height",
                                                    "intrinsic", *_POSE_KEYS)}})
        rows.sort(key=lambda r: (r["channel"], r["timestamp"], r["sd_token"]))
        return rows

    def finalize(self, ctx: BuildContext, config: IndexConfig, results: dict[str, dict[str, Any]]) -> dict[str, Any]:
        counts = results["all"]["counts"]
        if counts["scenes_present"] < counts["scenes_in_split"]:
            log.warning("split %s: %d of %d scenes present in the dataroot", ctx.split, counts["scenes_present"],
                        counts["scenes_in_split"])
        return {"scenes_in_split": counts["scenes_in_split"], "scenes_present": counts["scenes_present"],
                "keyframes": counts["out"], "partial_split": counts["scenes_present"] < counts["scenes_in_split"]}


def _unit_kind(unit: str) -> str:
    """'keyframe' for a sample token, else the unit's prefix (`sweep`, `sweep_chain`, `can_bus`, `scene`)."""
    return unit.split(":", 1)[0] if ":" in unit else "keyframe"


def _records_by_kind(quarantine: Quarantine) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in quarantine.records:
        out[_unit_kind(r.unit)] = out.get(_unit_kind(r.unit), 0) + 1
    return out


def keyframe_reasons(quarantine: Quarantine) -> dict[str, dict[str, int]]:
    """{'nuscenes': {reason: keyframes}}: the stage's unit is the keyframe, so the manifest's per-reason
    counts add up to `counts["quarantined"]`; sweep and CAN records are counted apart (and all are listed in
    `_quarantine/all.jsonl`)."""
    reasons: dict[str, int] = {}
    for r in quarantine.records:
        if _unit_kind(r.unit) == "keyframe":
            reasons[r.reason] = reasons.get(r.reason, 0) + 1
    return {"nuscenes": dict(sorted(reasons.items()))}  # never empty: the runner falls back to all records


def _lidar_struct(rec: dict[str, Any]) -> dict[str, Any]:
    return {k: rec[k] for k in ("sd_token", "path", "timestamp", "size", *_POSE_KEYS)}


def index_path(ctx: BuildContext, table: str) -> Path:
    return ctx.stage_dir("index") / f"{table}.parquet"


def read_index(ctx: BuildContext, table: str, columns: list[str] | None = None, partition: str | None = None) -> Any:
    """Read an index table (optionally only some columns / one partition) as a pyarrow Table."""
    filters = [("partition", "=", partition)] if partition is not None else None
    return pq.read_table(index_path(ctx, table), columns=columns, filters=filters)


def scene_partitions(ctx: BuildContext) -> dict[str, list[str]]:
    """{partition id: [scene names]} in partition order (from scenes.parquet)."""
    table = pq.read_table(index_path(ctx, "scenes"), columns=["scene_name", "partition"]).to_pylist()
    out: dict[str, list[str]] = {}
    for row in sorted(table, key=lambda r: (r["partition"], r["scene_name"])):
        out.setdefault(row["partition"], []).append(row["scene_name"])
    return out


def keyframe_rows(ctx: BuildContext, partition: str | None = None) -> list[dict[str, Any]]:
    """Keyframe rows (plain dicts), of one partition or all, sorted by (scene_name, timestamp)."""
    return read_index(ctx, "keyframes", partition=partition).to_pylist()
