"""`generate(out, ...)`: write a synthetic, devkit-loadable nuScenes world plus its ground truth.

Layout under `out`: `nuscenes/` (the 13 tables in `<version>/`, `samples/`, `sweeps/`, `maps/`,
`can_bus/`), `text/` (the four language sources, via `pipeline.synthetic.text`) and `truth/`.
Same arguments -> byte-identical files.
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import math
import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from pipeline.constants import CAMERAS, CHANNELS, LIDAR, NUSCENES_TABLES, VERSIONS
from pipeline.errors import PipelineError
from pipeline.files import atomic_write_bytes, atomic_write_json
from pipeline.synthetic import canbus, cameras, lidar, tables
from pipeline.synthetic.truth import write_truth
from pipeline.synthetic.world import CATEGORY_PRESETS, SCENE_KINDS, SceneWorld, make_scene_world

log = logging.getLogger(__name__)

KEYFRAME_US = 500_000
LIDAR_US = 50_000
CAMERA_HZ = 12
BASE_TIME_US = 1532402927647951
SCENE_GAP_US = 3_600_000_000
ANNOTATION_RANGE = 50.0
#: Scenes the devkit knows to have no CAN bus data (get_messages raises for them): written without CAN.
CAN_BLACKLIST = set(range(161, 177)) | set(range(309, 315))
STREAMED = ("ego_pose", "sample_data", "sample", "sample_annotation")


@dataclasses.dataclass(frozen=True)
class Options:
    version: str
    keyframes: int
    image_size: tuple[int, int]
    seed: int
    realistic: bool
    blobs: bool

    # Realistic sweeps match the real keyframe's make-up (shared/real: 34,688 points, of which 8,526 are
    # ego-body returns removed by the ego box and 2,424 fall outside the ROI; 23,738 kept): ~26k world
    # returns plus ~8.5k ego-body returns.
    @property
    def lidar_points(self) -> int:
        return 26000 if self.realistic else 8000

    @property
    def ego_returns(self) -> int:
        return 8500 if self.realistic else 40


def scene_names(version: str, n: int | None) -> list[str]:
    """Real scene names, alternating the version's train and val lists."""
    from pipeline.nusc import split_scene_names   # the devkit's split lists (nusc.py is its only importer)

    pairs = {"v1.0-mini": ("mini_train", "mini_val"), "v1.0-trainval": ("train", "val"), "v1.0-test": ("test", None)}
    if version not in pairs:
        raise PipelineError(f"unknown version {version!r}; choose one of {VERSIONS}")
    first, second = pairs[version]
    train = split_scene_names(version, first)
    val = split_scene_names(version, second) if second else []
    order: list[str] = []
    for i in range(max(len(train), len(val))):
        order += ([train[i]] if i < len(train) else []) + ([val[i]] if i < len(val) else [])
    n = 4 if n is None and version == "v1.0-mini" else (len(order) if n is None else n)
    if not 1 <= n <= len(order):
        raise PipelineError(f"--scenes must be 1..{len(order)} for {version}, got {n}")
    return order[:n]


def frame_schedule(t0: int, keyframes: int) -> dict[str, list[tuple[int, bool, int]]]:
    """Per channel: (timestamp, is_key_frame, sample index) from the first to the last keyframe."""
    out: dict[str, list[tuple[int, bool, int]]] = {}
    per_kf = KEYFRAME_US // LIDAR_US
    out[LIDAR] = [(t0 + m * LIDAR_US, m % per_kf == 0, -(-m // per_kf)) for m in range(per_kf * (keyframes - 1) + 1)]
    per_kf = CAMERA_HZ // 2
    for cam in CAMERAS:
        off = tables.CAM_OFFSETS_US[cam]
        out[cam] = [(t0 + off + int(round(k * 1e6 / CAMERA_HZ)), k % per_kf == 0, -(-k // per_kf))
                    for k in range(per_kf * (keyframes - 1) + 1)]
    return out


def generate(out: Path | str, *, version: str = "v1.0-mini", scenes: int | None = None, keyframes: int = 8,
             image_size: tuple[int, int] = (320, 180), seed: int = 0, realistic: bool = False,
             blobs: bool = True, text: bool = True) -> dict[str, Any]:
    """Write the world under `out`; returns {dataroot, text, truth, scenes, keyframes, sample_tokens, version}.

    `keyframes` is per scene; the returned "keyframes" is the total (== len(sample_tokens)).
    """
    if keyframes < 1:
        raise PipelineError(f"--keyframes must be >= 1, got {keyframes}")
    out = Path(out)
    root = out / "nuscenes"
    if realistic:
        image_size = (1600, 900)
    opts = Options(version, keyframes, tuple(int(v) for v in image_size), seed, realistic, blobs)
    names = scene_names(version, scenes)
    no_can = ({names[2]} if len(names) >= 3 else set()) | {n for n in names if int(n[-4:]) in CAN_BLACKLIST}
    logs, calibs, scene_recs, instances, truth_scenes = [], [], [], [], []
    lidar_truth: dict[str, dict[str, int]] = {}
    sample_tokens: list[str] = []
    with tables.table_writers(root / version, STREAMED) as writers:
        for i, name in enumerate(names):
            res = _write_scene(root, opts, i, name, writers, lidar_truth, can=name not in no_can)
            logs.append(res["log"])
            calibs += res["calibrated_sensor"]
            scene_recs.append(res["scene"])
            instances += res["instances"]
            sample_tokens += res["sample_tokens"]
            truth_scenes.append(res["truth"])
    _write_small_tables(root / version, seed, logs, calibs, scene_recs, instances)
    _write_maps(root, seed, logs)
    truth_dir = write_truth(out / "truth", {
        "version": version, "seed": seed, "image_size": list(opts.image_size), "realistic": realistic,
        "blobs": blobs, "ground_rgb": list(cameras.GROUND_RGB), "sky_rgb": list(cameras.SKY_RGB),
        "no_can_scenes": sorted(no_can), "scenes": truth_scenes}, lidar_truth)
    text_dir = _write_text(root, version, out / "text", seed) if text else None
    _make_readable([root / version, root / "can_bus", root / "maps", truth_dir])
    log.info("synthetic world: %d scenes, %d keyframes -> %s", len(names), len(sample_tokens), out)
    return {"dataroot": root, "text": text_dir, "truth": truth_dir, "scenes": names,
            "keyframes": len(sample_tokens), "keyframes_per_scene": keyframes,
            "sample_tokens": sample_tokens, "version": version}


def _write_scene(root: Path, opts: Options, index: int, name: str, writers: dict[str, tables.JsonListWriter],
                 lidar_truth: dict[str, dict[str, int]], can: bool) -> dict[str, Any]:
    seed = opts.seed
    t0 = BASE_TIME_US + index * SCENE_GAP_US + int(np.random.default_rng([seed, index, 9]).integers(0, 10**8))
    duration = (opts.keyframes - 1) * KEYFRAME_US / 1e6
    kind = SCENE_KINDS[index % len(SCENE_KINDS)]
    world = make_scene_world(np.random.default_rng([seed, index, 0]), name, kind, t0, duration, first_box_id=index * 100)
    log_rec = tables.log_record(seed, name, index, t0)
    calib = {c["sensor_token"]: c for c in tables.calibration(np.random.default_rng([seed, index, 2]),
                                                             opts.image_size, seed, name)}
    scene_token = tables.token(seed, "scene", name)
    sample_tok = [tables.token(seed, "sample", name, j) for j in range(opts.keyframes)]
    schedule = frame_schedule(t0, opts.keyframes)
    hits: dict[int, dict[int, int]] = {}
    for channel, frames in schedule.items():
        cs = calib[tables.token("sensor", channel)]
        hits_ch = _write_channel(root, opts, world, index, name, log_rec["logfile"], channel, frames, cs,
                                 sample_tok, writers, lidar_truth)
        if channel == LIDAR:
            hits = hits_ch
    for j, tok in enumerate(sample_tok):
        writers["sample"].write({"token": tok, "timestamp": t0 + j * KEYFRAME_US,
                                 "prev": sample_tok[j - 1] if j else "",
                                 "next": sample_tok[j + 1] if j + 1 < len(sample_tok) else "", "scene_token": scene_token})
    instances = [] if opts.version == "v1.0-test" else _write_annotations(
        opts, world, name, t0, sample_tok, hits, writers["sample_annotation"])
    can_start = _write_can(root, world, index, name, t0, duration) if can else _remove_can(root, name)
    scene_rec = {"token": scene_token, "log_token": log_rec["token"], "nbr_samples": opts.keyframes, "name": name,
                 "description": f"Synthetic, {kind}, {len(world.boxes)} objects",
                 "first_sample_token": sample_tok[0], "last_sample_token": sample_tok[-1]}
    truth = {**world.to_dict(), "token": scene_token, "t_start_us": t0, "t_end_us": t0 + int(duration * 1e6),
             "can_available": can, "can_start_us": can_start, "log": log_rec["logfile"]}
    return {"log": log_rec, "calibrated_sensor": list(calib.values()), "scene": scene_rec, "instances": instances,
            "sample_tokens": sample_tok, "truth": truth}


def _write_blob(path: Path, data: bytes) -> None:
    """Temp name + rename (atomic visibility) without fsync: fixture blobs need no durability, and
    thousands of fsyncs would dominate generation time."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _sensor2global(cs: dict[str, Any], trans: list[float], quat: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """Compose the table values: global <- ego (pose) <- sensor (calibration)."""
    r_e, r_s = tables.quat_matrix(quat), tables.quat_matrix(cs["rotation"])
    return r_e @ r_s, r_e @ np.asarray(cs["translation"]) + np.asarray(trans)


def _write_channel(root: Path, opts: Options, world: SceneWorld, index: int, name: str, logfile: str, channel: str,
                   frames: list[tuple[int, bool, int]], cs: dict[str, Any], sample_tok: list[str],
                   writers: dict[str, tables.JsonListWriter], lidar_truth: dict[str, dict[str, int]]) -> dict[int, dict[int, int]]:
    """ego_pose + sample_data records (and blobs) of one channel; returns LiDAR keyframe box hits."""
    is_lidar = channel == LIDAR
    times = np.array([f[0] for f in frames], dtype=np.int64)
    trans, quats = world.ego.poses(times)
    trans_l, quats_l = trans.tolist(), quats.tolist()
    tokens = [tables.token(opts.seed, "sample_data", name, channel, k) for k in range(len(frames))]
    w, h = (0, 0) if is_lidar else opts.image_size
    hits: dict[int, dict[int, int]] = {}
    for k, (t_us, key, j) in enumerate(frames):
        folder = "samples" if key else "sweeps"
        ext = "pcd.bin" if is_lidar else "jpg"
        filename = f"{folder}/{channel}/{logfile}__{channel}__{t_us}.{ext}"
        writers["ego_pose"].write({"token": tokens[k], "timestamp": t_us, "rotation": quats_l[k],
                                   "translation": trans_l[k]})
        writers["sample_data"].write({
            "token": tokens[k], "sample_token": sample_tok[j], "ego_pose_token": tokens[k],
            "calibrated_sensor_token": cs["token"], "timestamp": t_us, "fileformat": "pcd" if is_lidar else "jpg",
            "is_key_frame": key, "height": h, "width": w, "filename": filename,
            "prev": tokens[k - 1] if k else "", "next": tokens[k + 1] if k + 1 < len(frames) else ""})
        if not opts.blobs:
            continue
        pose = _sensor2global(cs, trans_l[k], quats_l[k])
        rng = np.random.default_rng([opts.seed, index, 1, k, CHANNELS.index(channel)])
        if is_lidar:
            sweep = lidar.cast_sweep(world, pose, t_us, rng, lidar.columns_for(opts.lidar_points), opts.ego_returns)
            _write_blob(root / filename, sweep.points.tobytes())
            lidar_truth[filename] = {"n_points": int(len(sweep.points)), "n_ego": sweep.n_ego, "timestamp": t_us}
            if key:
                hits[j] = sweep.box_hits
        else:
            img = cameras.render(world, pose, np.asarray(cs["camera_intrinsic"]), opts.image_size, t_us)
            if opts.realistic:
                img = cameras.add_texture(img, rng)
            _write_blob(root / filename, cameras.encode_jpeg(img, opts.realistic))
    return hits


def _write_annotations(opts: Options, world: SceneWorld, name: str, t0: int, sample_tok: list[str],
                       hits: dict[int, dict[int, int]], writer: tables.JsonListWriter) -> list[dict[str, Any]]:
    """sample_annotation records (boxes within 50 m of the ego at each keyframe) and their instances."""
    per_box: dict[int, list[dict[str, Any]]] = {}
    times = t0 + np.arange(len(sample_tok), dtype=np.int64) * KEYFRAME_US
    ego_t, _ = world.ego.poses(times)
    for j, tok in enumerate(sample_tok):
        for b, box in enumerate(world.boxes):
            centre = box.centre(int(times[j]))
            dist = float(np.linalg.norm(centre[:2] - ego_t[j, :2]))
            if dist > ANNOTATION_RANGE:
                continue
            n_pts = hits.get(j, {}).get(b, 0) if opts.blobs else _estimate_points(box.size, dist)
            _, moving_attr, still_attr = CATEGORY_PRESETS[box.category]
            attr = moving_attr if box.moving else still_attr
            per_box.setdefault(b, []).append({
                "token": tables.token(opts.seed, "sample_annotation", name, box.id, j), "sample_token": tok,
                "instance_token": tables.token(opts.seed, "instance", name, box.id),
                "visibility_token": _visibility(n_pts), "attribute_tokens": [tables.token("attribute", attr)] if attr else [],
                "translation": [float(v) for v in centre], "size": list(box.size),
                "rotation": [math.cos(box.yaw / 2), 0.0, 0.0, math.sin(box.yaw / 2)],
                "prev": "", "next": "", "num_lidar_pts": int(n_pts), "num_radar_pts": 0})
    instances = []
    for b, anns in sorted(per_box.items()):
        for k, ann in enumerate(anns):
            ann["prev"] = anns[k - 1]["token"] if k else ""
            ann["next"] = anns[k + 1]["token"] if k + 1 < len(anns) else ""
            writer.write(ann)
        instances.append({"token": anns[0]["instance_token"],
                          "category_token": tables.token("category", world.boxes[b].category),
                          "nbr_annotations": len(anns), "first_annotation_token": anns[0]["token"],
                          "last_annotation_token": anns[-1]["token"]})
    return instances


def _estimate_points(size: tuple[float, float, float], dist: float) -> int:
    return int(4000.0 * size[1] * size[2] / max(dist, 1.0) ** 2)


def _visibility(n_pts: int) -> str:
    return "4" if n_pts >= 30 else "3" if n_pts >= 10 else "2" if n_pts >= 3 else "1"


def _write_can(root: Path, world: SceneWorld, index: int, name: str, t0: int, duration: float) -> int:
    """CAN pose + meta; scene 0 (and every 4th) starts slightly AFTER the first keyframe, like the real data."""
    start = t0 + 17155 if index % 4 == 0 else t0 - 240000 - 1000 * (index % 7)
    messages = canbus.pose_messages(world.ego, start, t0 + int(duration * 1e6) + 200000)
    atomic_write_json(root / "can_bus" / f"{name}_pose.json", messages)
    atomic_write_json(root / "can_bus" / f"{name}_meta.json", canbus.meta(messages))
    return start


def _remove_can(root: Path, name: str) -> None:
    """A scene without CAN data: drop files an earlier generation into the same folder may have left."""
    for kind in ("pose", "meta"):
        (root / "can_bus" / f"{name}_{kind}.json").unlink(missing_ok=True)


def _write_small_tables(table_dir: Path, seed: int, logs: list, calibs: list, scenes: list, instances: list) -> None:
    small = {**tables.fixed_tables(), "log": logs, "calibrated_sensor": calibs, "scene": scenes,
             "instance": instances, "map": tables.map_records(seed, logs)}
    for name in NUSCENES_TABLES:
        if name not in STREAMED:
            atomic_write_json(table_dir / f"{name}.json", small[name])


def _write_maps(root: Path, seed: int, logs: list) -> None:
    for rec in tables.map_records(seed, logs):
        rng = np.random.default_rng([seed, int(rec["token"][:8], 16)])
        mask = (rng.uniform(size=(64, 64)) > 0.5).astype(np.uint8) * 255
        ok, buf = cv2.imencode(".png", cv2.resize(mask, (256, 256), interpolation=cv2.INTER_NEAREST))
        atomic_write_bytes(root / rec["filename"], buf.tobytes())


def _make_readable(folders: list[Path]) -> None:
    """atomic_path creates files 0600 (mkstemp); the world's metadata files are meant to be shared."""
    for folder in folders:
        if folder.is_dir():
            for path in folder.iterdir():
                if path.is_file() and path.stat().st_mode & 0o777 == 0o600:
                    path.chmod(0o644)


def _write_text(dataroot: Path, version: str, out: Path, seed: int) -> Path | None:
    try:
        text_mod = importlib.import_module("pipeline.synthetic.text")
    except ModuleNotFoundError as err:
        if err.name != "pipeline.synthetic.text":
            raise
        log.warning("pipeline.synthetic.text is not available: no text sources written")
        return None
    text_mod.write_text_sources(dataroot, version, out, seed)
    return out
