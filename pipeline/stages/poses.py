"""Stage `poses`: future frames (hold-last fill), camera calibration, the 18-d can_bus, planning labels.

Works on the index stage's keyframe rows (plain dicts, see ARCHITECTURE.md); no devkit, no blobs.
Per partition it writes `poses/<pid>/poses.json` (per keyframe: tokens, flags, CAN bookkeeping)
and `poses/<pid>/poses.npz` (stacked float64 arrays, row i = keyframe i of the JSON list); schema in
schemas/poses.json. `load_poses(ctx, pid)` returns the per-keyframe dicts of the contract.

Frames: slot j is the keyframe `offsets[j]` steps along `sample['next']`; past the scene's end the
slot is invalid and takes the data of the last valid slot (`src`), as the reference training does.
can_bus (BEVFormer layout): [0:3] pos, [3:7] quat (w, x, y, z) from the LIDAR_TOP ego pose,
[7:10] accel, [10:13] rotation_rate, [13:16] vel from the chosen CAN message, [16] yaw rad,
[17] yaw deg in [0, 360); then pos minus frame-0 pos (global axes) and yaw deg minus frame-0 yaw deg.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from pipeline import geometry as geo
from pipeline.configs import PosesConfig
from pipeline.constants import CAMERAS
from pipeline.errors import DataError, Quarantine
from pipeline.files import atomic_path, atomic_write_json
from pipeline.runner import BuildContext, Partition, PartResult, Stage, output_entry

log = logging.getLogger(__name__)

CAN_RULES = ("bevformer", "last_at_or_before")
SCHEMA_VERSION = "1.0.0"    # schemas/poses.json
_FRAME_ARRAYS = ("ego2global", "lidar2ego", "lidar0_from_lidark", "can_bus")
_CALIB_ARRAYS = ("cam_intrinsic", "lidar2cam", "lidar2img", "cam2img", "lidar2ego", "ego2global")


# ---------------------------------------------------------------- per-row geometry
def ego_from_sensor(row: dict[str, Any]) -> np.ndarray:
    """(4, 4) sensor -> ego from a row's sensor2ego_translation / sensor2ego_rotation."""
    return geo.transform_from_pose(row["sensor2ego_translation"], row["sensor2ego_rotation"])


def global_from_ego(row: dict[str, Any]) -> np.ndarray:
    """(4, 4) ego (at that sample_data's time) -> global."""
    return geo.transform_from_pose(row["ego2global_translation"], row["ego2global_rotation"])


def global_from_sensor(row: dict[str, Any]) -> np.ndarray:
    return global_from_ego(row) @ ego_from_sensor(row)


def camera_calibration(lidar: dict[str, Any], cams: Sequence[dict[str, Any]]) -> dict[str, np.ndarray]:
    """mmdet3d calibration of cameras relative to one LiDAR sample_data, composed through global with
    each camera's own ego pose. Returns cam_intrinsic/cam2img (C,3,3), lidar2cam/lidar2img (C,4,4),
    lidar2ego, ego2global (4,4) of the LiDAR."""
    g_lidar, e_lidar = global_from_ego(lidar), ego_from_sensor(lidar)
    k = np.stack([np.asarray(c["intrinsic"], dtype=np.float64).reshape(3, 3) for c in cams])
    l2c = np.stack([geo.cam_from_lidar(g_lidar, e_lidar, global_from_ego(c), ego_from_sensor(c)) for c in cams])
    l2i = np.stack([geo.img_from_lidar(k[i], l2c[i]) for i in range(len(cams))])
    return {"cam_intrinsic": k, "cam2img": k.copy(), "lidar2cam": l2c, "lidar2img": l2i,
            "lidar2ego": e_lidar, "ego2global": g_lidar}


# ---------------------------------------------------------------- future frames
def walk_next(rows_by_token: dict[str, dict[str, Any]], token: str, steps: int) -> list[str]:
    """[token, next, next-next, ...] up to `steps` steps along `sample['next']` (shorter at the scene end)."""
    chain = [token]
    for _ in range(steps):
        nxt = rows_by_token[chain[-1]]["next"]
        if not nxt or nxt not in rows_by_token:
            break
        chain.append(nxt)
    return chain


def future_slots(rows_by_token: dict[str, dict[str, Any]], token: str, offsets: Sequence[int]) -> list[dict[str, Any]]:
    """Slots for `offsets` (offsets[0] == 0) keyframe steps along `next`: {token, valid, src},
    an invalid slot filled with the last valid slot's frame ("hold last")."""
    if not offsets or offsets[0] != 0:
        raise ValueError(f"offsets must start with 0 (the sample itself), got {tuple(offsets)}")
    chain = walk_next(rows_by_token, token, max(offsets))
    slots: list[dict[str, Any]] = []
    for j, off in enumerate(offsets):
        if off < len(chain):
            slots.append({"token": chain[off], "valid": True, "src": j})
        else:
            src = slots[-1]["src"]
            slots.append({"token": slots[src]["token"], "valid": False, "src": src})
    return slots


# ---------------------------------------------------------------- can_bus
def can_message(row: dict[str, Any], rule: str) -> dict[str, Any] | None:
    if rule not in CAN_RULES:
        raise ValueError(f"unknown can_bus_rule {rule!r}; choose one of {CAN_RULES}")
    return row.get("can_after") if rule == "bevformer" else row.get("can_at_or_before")


def can_bus_absolute(row: dict[str, Any], rule: str) -> tuple[np.ndarray, bool]:
    """The 18-d BEVFormer can_bus of one keyframe before the frame-0 relativisation, and whether CAN
    data fed [7:16] (zeros there when the scene has none)."""
    v = np.zeros(18)
    msg = can_message(row, rule) if row.get("can_available") else None
    if msg is not None:
        v[7:10] = msg["accel"]
        v[10:13] = msg["rotation_rate"]
        v[13:16] = msg["vel"]
    lidar = row["lidar"]
    v[0:3] = lidar["ego2global_translation"]
    v[3:7] = lidar["ego2global_rotation"]
    deg = geo.yaw_degrees_0_360(lidar["ego2global_rotation"])
    v[16] = deg / 180.0 * np.pi
    v[17] = deg
    return v, msg is not None


def can_bus_relative(absolute: Sequence[np.ndarray]) -> np.ndarray:
    """(F, 18) can_bus made relative to frame 0: pos minus frame-0 pos, yaw deg minus frame-0 yaw deg
    (not wrapped); frame 0 gets zeros there."""
    out = np.array(absolute, dtype=np.float64)
    out[:, 0:3] -= out[0, 0:3].copy()
    out[:, 17] -= out[0, 17].copy()
    out[0, 0:3] = 0.0
    out[0, 17] = 0.0
    return out


# ---------------------------------------------------------------- planning
def plan_labels(rows_by_token: dict[str, dict[str, Any]], token: str, config: PosesConfig) -> dict[str, Any]:
    """6 future ego (x, y, yaw) at keyframe steps in the current ego frame (LIDAR_TOP ego pose), mask,
    command 0 LEFT / 1 RIGHT / 2 FORWARD by the last valid y."""
    future = walk_next(rows_by_token, token, config.plan_steps)[1:]
    ego0_from_global = geo.invert(global_from_ego(rows_by_token[token]["lidar"]))
    mask = np.zeros(config.plan_steps, dtype=bool)
    mask[:len(future)] = True
    way = np.zeros((config.plan_steps, 3))
    if future:
        way[:len(future)] = geo.xy_yaw_in_frame(
            ego0_from_global, [global_from_ego(rows_by_token[t]["lidar"]) for t in future])
    command = geo.command_from_waypoints(way, mask, config.command_threshold_m)
    return {"waypoints": way, "mask": mask, "command": int(command)}


# ---------------------------------------------------------------- one keyframe
def keyframe_poses(rows_by_token: dict[str, dict[str, Any]], token: str, config: PosesConfig) -> dict[str, Any]:
    """The full per-keyframe record of the contract (see `load_poses`) from plain index rows."""
    row = rows_by_token[token]
    slots = future_slots(rows_by_token, token, config.offsets)
    g_lidar0 = global_from_sensor(row["lidar"])
    absolute, frames = [], []
    for s in slots:
        r = rows_by_token[s["token"]]
        vec, _ = can_bus_absolute(r, config.can_bus_rule)
        absolute.append(vec)
        frames.append({"token": s["token"], "timestamp": int(r["timestamp"]), "valid": s["valid"], "src": s["src"],
                       "lidar_sd_token": r["lidar"]["sd_token"], "ego2global": global_from_ego(r["lidar"]),
                       "lidar2ego": ego_from_sensor(r["lidar"]),
                       "lidar0_from_lidark": geo.a_from_b_via_global(g_lidar0, global_from_sensor(r["lidar"]))})
    for f, vec in zip(frames, can_bus_relative(absolute)):
        f["can_bus"] = vec
    cams = {c["channel"]: c for c in row["cams"]}
    missing = [c for c in CAMERAS if c not in cams]
    if missing:
        raise DataError("keyframe lacks cameras", table="sample", record=token, field="data", detail=str(missing))
    calib = camera_calibration(row["lidar"], [cams[c] for c in CAMERAS])
    return {"frames": frames, "calib": {"cams": list(CAMERAS), **calib},
            "plan": plan_labels(rows_by_token, token, config),
            "can_available": bool(row.get("can_available")) and can_message(row, config.can_bus_rule) is not None,
            "all_futures_valid": all(s["valid"] for s in slots)}


# ---------------------------------------------------------------- storage
def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """An uncompressed .npz (np.load-able, allow_pickle=False) written atomically and byte-deterministic
    (fixed zip timestamps, sorted members), unlike np.savez."""
    import io
    import zipfile

    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_STORED) as z:
        for name in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asanyarray(arrays[name]), allow_pickle=False)
            z.writestr(zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0)), buf.getvalue())


def _pack(records: list[tuple[str, dict[str, Any]]]) -> tuple[list[dict[str, Any]], dict[str, np.ndarray]]:
    meta, arrays = [], {}
    for name in _FRAME_ARRAYS:
        arrays[f"frames_{name}"] = np.stack([np.stack([f[name] for f in rec["frames"]]) for _, rec in records])
    for name in _CALIB_ARRAYS:
        arrays[f"calib_{name}"] = np.stack([rec["calib"][name] for _, rec in records])
    arrays["plan_waypoints"] = np.stack([rec["plan"]["waypoints"] for _, rec in records])
    arrays["plan_mask"] = np.stack([rec["plan"]["mask"] for _, rec in records])
    arrays["plan_command"] = np.array([rec["plan"]["command"] for _, rec in records], dtype=np.int64)
    for token, rec in records:
        meta.append({"sample_token": token, "cams": rec["calib"]["cams"], "can_available": rec["can_available"],
                     "all_futures_valid": rec["all_futures_valid"],
                     "frames": [{k: f[k] for k in ("token", "timestamp", "valid", "src", "lidar_sd_token")}
                                for f in rec["frames"]]})
    return meta, arrays


def _unpack(meta: list[dict[str, Any]], arrays: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    out = {}
    for i, m in enumerate(meta):
        frames = []
        for j, f in enumerate(m["frames"]):
            frames.append({**f, **{name: arrays[f"frames_{name}"][i, j] for name in _FRAME_ARRAYS}})
        calib = {"cams": list(m["cams"]), **{name: arrays[f"calib_{name}"][i] for name in _CALIB_ARRAYS}}
        plan = {"waypoints": arrays["plan_waypoints"][i], "mask": arrays["plan_mask"][i].astype(bool),
                "command": int(arrays["plan_command"][i])}
        out[m["sample_token"]] = {"frames": frames, "calib": calib, "plan": plan,
                                  "can_available": bool(m["can_available"]),
                                  "all_futures_valid": bool(m["all_futures_valid"])}
    return out


def load_poses(ctx: BuildContext, partition_id: str) -> dict[str, dict[str, Any]]:
    """{sample_token: {frames (4 dicts), calib, plan, can_available, all_futures_valid}} (contract in
    ARCHITECTURE.md "Stage outputs"); arrays float64, masks bool."""
    import json

    from pipeline.schema import check_compatible

    d = ctx.stage_dir("poses") / partition_id
    doc = json.loads((d / "poses.json").read_text())
    check_compatible(doc.get("schema_version", "0.0.0"), "poses")
    meta = doc["keyframes"]
    if not meta:
        return {}
    with np.load(d / "poses.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    return _unpack(meta, arrays)


# ---------------------------------------------------------------- the stage
def scene_work(ctx: BuildContext) -> list[Partition]:
    """One partition per scene group of the index (`scene_partitions`); units = its keyframes."""
    from pipeline.stages.index import read_index, scene_partitions

    n_kf: dict[str, int] = {}
    for r in read_index(ctx, "scenes", columns=["scene_name", "n_keyframes"]).to_pylist():
        n_kf[r["scene_name"]] = int(r["n_keyframes"])
    return [Partition(pid, {"scenes": names}, units=sum(n_kf.get(n, 0) for n in names))
            for pid, names in scene_partitions(ctx).items()]


class PosesStage(Stage):
    name = "poses"
    deps = ("index",)
    config_cls = PosesConfig

    def partitions(self, ctx: BuildContext, config: PosesConfig) -> list[Partition]:
        return scene_work(ctx)

    def run(self, ctx: BuildContext, config: PosesConfig, part: Partition, quarantine: Quarantine) -> PartResult:
        from pipeline.stages.index import keyframe_rows

        if config.can_bus_rule not in CAN_RULES:
            raise ValueError(f"unknown can_bus_rule {config.can_bus_rule!r}; choose one of {CAN_RULES}")
        rows = keyframe_rows(ctx, part.id)
        records, counts = poses_for_rows(rows, config, quarantine)
        counts["can_files_missing"] = check_can_files(Path(ctx.nuscenes), rows, quarantine)
        meta, arrays = _pack(records) if records else ([], {})
        out_dir = ctx.stage_dir(self.name) / part.id
        write_npz(out_dir / "poses.npz", arrays)
        atomic_write_json(out_dir / "poses.json", {"schema_version": SCHEMA_VERSION, "partition": part.id,
                                                    "config": config.to_dict(),
                                                    "keyframes": meta, "counts": counts})
        outputs = dict(output_entry(ctx.stage_dir(self.name), out_dir / n) for n in ("poses.npz", "poses.json"))
        return PartResult(counts=counts, outputs=outputs)

    def finalize(self, ctx: BuildContext, config: PosesConfig, results: dict[str, dict[str, Any]]) -> dict[str, Any]:
        tot: dict[str, int] = {}
        for m in results.values():
            for k, v in m["counts"].items():
                tot[k] = tot.get(k, 0) + int(v)
        report = {"keyframes": tot.get("out", 0), "eval_subset_all_futures_valid": tot.get("all_futures_valid", 0),
                  "scenes_without_can": tot.get("scenes_without_can", 0),
                  "keyframes_without_can": tot.get("keyframes_without_can", 0), "can_bus_rule": config.can_bus_rule}
        log.info("poses: %d keyframes, %d with all futures valid (eval subset), %d scenes without CAN",
                 report["keyframes"], report["eval_subset_all_futures_valid"], report["scenes_without_can"])
        return report


def poses_for_rows(rows: list[dict[str, Any]], config: PosesConfig,
                   quarantine: Quarantine) -> tuple[list[tuple[str, dict[str, Any]]], dict[str, int]]:
    """Records of every keyframe row (sorted by scene, timestamp) plus counts that add up:
    in == out + quarantined."""
    by_token = {r["sample_token"]: r for r in rows}
    records = []
    counts = {"in": len(rows), "out": 0, "quarantined": 0, "all_futures_valid": 0,
              "keyframes_without_can": 0, "scenes_without_can": 0}
    no_can_scenes = set()
    for r in rows:
        try:
            rec = keyframe_poses(by_token, r["sample_token"], config)
        except DataError as err:
            quarantine.handle(err, r["sample_token"])
            counts["quarantined"] += 1
            continue
        records.append((r["sample_token"], rec))
        counts["out"] += 1
        counts["all_futures_valid"] += int(rec["all_futures_valid"])
        if not rec["can_available"]:
            counts["keyframes_without_can"] += 1
            no_can_scenes.add(r["scene_name"])
    counts["scenes_without_can"] = len(no_can_scenes)
    return records, counts


def check_can_files(dataroot: Path, rows: list[dict[str, Any]], quarantine: Quarantine) -> int:
    """Scenes without CAN data (no `<scene>_pose.json` and no `<scene>_meta.json`, an empty message
    list, or no `can_bus/` at all) get zeros + flag. A scene whose `<scene>_meta.json` exists but whose
    `<scene>_pose.json` is missing has lost its file: a DataError naming it (unit `can_bus:<scene>`),
    its keyframes still get zeros + flag. Returns how many such scenes."""
    can_dir = dataroot / "can_bus"
    missing = 0
    for scene in sorted({r["scene_name"] for r in rows if not r.get("can_available")}):
        path = can_dir / f"{scene}_pose.json"
        if path.exists() or not (can_dir / f"{scene}_meta.json").exists():
            continue
        missing += 1
        quarantine.handle(DataError("can_bus pose file missing", file=path, record=scene,
                                    detail=f"{scene}_meta.json exists but the pose messages do not; "
                                           "its keyframes get zeros + can_available=false"), f"can_bus:{scene}")
    return missing
