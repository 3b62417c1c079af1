"""Stage `shards`: WebDataset tar shards (keyframes and 12 Hz sweeps) with a wids index.json per set.

Partitions are SHARDS, not scenes: `partitions()` (driver) reads the index tables, permutes the
sorted sample keys with `ShardsConfig.assignment_seed` (so a shard mixes scenes) and cuts the order
into shards by count and estimated bytes; each partition's payload records its samples and the
scene partitions they come from. `run()` (one dask task per shard) reads the upstream stages through
their reader APIs, checks every camera JPEG, encodes each sample completely in memory and streams
it into a temporary tar that is renamed when whole. A sample with bad input is quarantined (absent
from the shards); `finalize()` writes each set's index.json last.

Outputs: OUT/<split>/keyframes/keyframes-NNNNNN.tar, OUT/<split>/sweeps/sweeps-NNNNNN.tar, and
index.json in each; manifests and quarantine logs under OUT/<split>/shards/.
"""

from __future__ import annotations

import logging
import os
from collections import OrderedDict
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from pipeline.config import stable_hash
from pipeline.configs import ShardsConfig
from pipeline.constants import CAMERAS
from pipeline.errors import DataError, Quarantine
from pipeline.files import resolve_inside
from pipeline.runner import BuildContext, Partition, PartResult, Stage
from pipeline.shards.format import encode_keyframe, encode_sweep
from pipeline.shards.images import (check_same_size, lidar2img_from_intrinsics, read_camera, reencode_jpeg,
                                    scale_intrinsics)
from pipeline.shards.writer import ShardInfo, assign_shards, index_dict, shard_name, write_index, write_shard

log = logging.getLogger(__name__)

UPSTREAM_QUARANTINE = ("targets", "poses", "text", "augment")
SETS: tuple[str, ...] = ("keyframes", "sweeps")
#: estimated bytes per LiDAR point stored (14) over bytes per point on disk (20), times a ROI keep ratio
_LIDAR_EST = 14 / 20 * 0.8
_TEXT_EST = 32 * 1024
_TEXT_CACHE: "OrderedDict[tuple[Any, ...], dict[str, Any]]" = OrderedDict()
_TEXT_CACHE_SIZE = 8      # scene partitions' text kept per worker process (a shard reads <= mix_partitions)


class ShardsStage(Stage):
    name = "shards"
    deps = ("index", "targets", "poses", "text", "augment")
    config_cls = ShardsConfig

    # ----------------------------------------------------------------------------------------- driver
    def partitions(self, ctx: BuildContext, config: ShardsConfig) -> list[Partition]:
        parts: list[Partition] = []
        for set_name in active_sets(ctx, config):
            plan = plan_keyframes(ctx, config) if set_name == "keyframes" else plan_sweeps(ctx, config)
            pid_of = {p[0]: p[1] for p in plan}
            cut = mixed_shards(plan, config)
            for i, shard in enumerate(cut):
                name = shard_name(set_name, i)
                payload = {"set": set_name, "shard": name, "samples": [[t, pid_of[t]] for t in shard]}
                parts.append(Partition(id=name[:-len(".tar")], payload=payload, units=len(shard)))
        return parts

    # ----------------------------------------------------------------------------------------- worker
    def run(self, ctx: BuildContext, config: ShardsConfig, part: Partition, quarantine: Quarantine) -> PartResult:
        set_name = part.payload["set"]
        samples = [(t, pid) for t, pid in part.payload["samples"]]
        upstream = upstream_quarantine(ctx)
        if set_name == "keyframes":
            gen = keyframe_samples(ctx, config, samples, upstream)
        else:
            gen = sweep_samples(ctx, config, samples, upstream)
        set_dir = ctx.out_path / set_name
        path = set_dir / part.payload["shard"]
        if path.exists():
            path.unlink()   # a stale shard of an earlier run must not survive an all-quarantined rerun
        stream = _quarantining(gen, quarantine)
        info = _write_nonempty(path, stream)
        n_in = len(samples)
        n_out = info.nsamples if info else 0
        n_q = n_in - n_out
        counts: dict[str, Any] = {"in": n_in, "out": n_out, "quarantined": n_q, f"{set_name}_in": n_in,
                                  f"{set_name}_out": n_out, f"{set_name}_quarantined": n_q,
                                  "bytes": info.size if info else 0, "set": set_name,
                                  "shard_url": info.url if info else None}
        outputs = {}
        if info:
            rel = os.path.relpath(path, ctx.stage_dir(self.name))
            outputs[rel] = {"size": info.size, "sha256": info.sha256}
        if len(quarantine.records) != n_q:
            raise RuntimeError(f"{part.id}: accounting broken: {n_in} in, {n_out} written, "
                               f"{len(quarantine.records)} quarantined")
        return PartResult(counts=counts, outputs=outputs)

    # ----------------------------------------------------------------------------------------- driver
    def finalize(self, ctx: BuildContext, config: ShardsConfig, results: dict[str, dict[str, Any]]) -> dict[str, Any]:
        report: dict[str, Any] = {}
        sets = active_sets(ctx, config)
        for set_name in sets:
            mine = [m for m in results.values() if m["counts"].get("set") == set_name]
            infos = [_info_of(m) for m in mine if m["counts"].get("out")]
            n_in = sum(m["counts"]["in"] for m in mine)
            n_q = sum(m["counts"]["quarantined"] for m in mine)
            body = index_dict(set_name, ctx.split, infos, config_hash=config.config_hash(),
                              extra={"assignment_seed": config.assignment_seed, "planned": n_in,
                                     "quarantined": n_q, "stage_configs_hash": stable_hash(dict(ctx.configs))})
            write_index(ctx.out_path / set_name, body)
            report[set_name] = {"in": n_in, "written": body["nsamples"], "quarantined": n_q,
                                "shards": len(infos), "bytes": sum(i.size for i in infos)}
        for stale in set(SETS) - set(sets):
            index = ctx.out_path / stale / "index.json"
            if index.exists():
                index.unlink()
        report["fingerprint"] = stable_hash(report)
        return report


def _info_of(manifest: dict[str, Any]) -> ShardInfo:
    """The ShardInfo of a shard partition's manifest (its tar output; the quarantine log is another)."""
    url = manifest["counts"]["shard_url"]
    entry = next(e for rel, e in manifest["outputs"].items() if Path(rel).name == url)
    return ShardInfo(url=url, nsamples=int(manifest["counts"]["out"]), size=int(entry["size"]),
                     sha256=entry["sha256"])


def _quarantining(gen: Iterator[tuple[str, Any]], quarantine: Quarantine) -> Iterator[tuple[str, dict[str, bytes]]]:
    """Yield encoded samples; a sample whose input is bad (DataError) goes to the quarantine."""
    for token, item in gen:
        if isinstance(item, DataError):
            quarantine.handle(item, token)
            continue
        yield token, item


def _write_nonempty(path: Path, stream: Iterator[tuple[str, dict[str, bytes]]]) -> ShardInfo | None:
    """Write the shard unless every sample was quarantined (then no file, None)."""
    first = next(stream, None)
    if first is None:
        return None

    def chained() -> Iterator[tuple[str, dict[str, bytes]]]:
        yield first
        yield from stream

    return write_shard(path, chained())


def active_sets(ctx: BuildContext, config: ShardsConfig) -> list[str]:
    """The shard sets this build writes: keyframes, and sweeps when asked for and pre-training is on."""
    sets = [s for s in SETS if s in config.sets]
    unknown = set(config.sets) - set(SETS)
    if unknown:
        raise ValueError(f"ShardsConfig.sets: unknown set(s) {sorted(unknown)}; known: {SETS}")
    if "sweeps" in sets and not ctx.config_dict("targets").get("pretrain", True):
        sets.remove("sweeps")
    return sets


def upstream_quarantine(ctx: BuildContext) -> dict[str, tuple[str, str, str | None]]:
    """{unit or record: (stage, reason, file)} from the upstream stages' quarantine logs."""
    from pipeline.errors import read_quarantine

    out: dict[str, tuple[str, str, str | None]] = {}
    for stage in UPSTREAM_QUARANTINE:
        qdir = ctx.stage_dir(stage) / "_quarantine"
        if not qdir.exists():
            continue
        for rec in read_quarantine(sorted(qdir.glob("*.jsonl"))):
            text = rec.reason + (f": {rec.detail}" if rec.detail else "")
            out.setdefault(rec.unit, (stage, text, rec.file))
            if rec.record:
                out.setdefault(rec.record, (stage, text, rec.file))
    return out


# --------------------------------------------------------------------------------------------- planning
def _image_bytes(total: int, config: ShardsConfig, src: tuple[int, int] | None) -> int:
    if config.image_size and src:
        ratio = (config.image_size[0] * config.image_size[1]) / max(1, src[0] * src[1])
        return int(total * ratio)
    return int(total)


def mixed_shards(plan: list[tuple[str, str, int]], config: ShardsConfig) -> list[list[str]]:
    """Cut the plan into shards that mix scenes, each drawing from at most `mix_partitions` scene partitions.

    Scene partitions (sorted ids) are grouped into blocks of `config.mix_partitions`; within a block the
    samples are permuted (seed = (assignment_seed, block)) and cut by count and bytes. A shard task thus
    reads a bounded number of upstream partitions whatever the split size, while still mixing
    `mix_partitions * scenes_per_partition` scenes.
    """
    pids = sorted({p[1] for p in plan})
    block_of = {pid: i // max(1, config.mix_partitions) for i, pid in enumerate(pids)}
    blocks: dict[int, list[tuple[str, str, int]]] = {}
    for item in plan:
        blocks.setdefault(block_of[item[1]], []).append(item)
    shards: list[list[str]] = []
    for b in sorted(blocks):
        items = blocks[b]
        seed = config.assignment_seed if b == 0 else int(stable_hash([config.assignment_seed, b]), 16) % (2 ** 63)
        shards += assign_shards([t for t, _, _ in items], [n for _, _, n in items], seed=seed,
                                max_samples=config.max_samples_per_shard, max_bytes=config.max_bytes_per_shard)
    return shards


def plan_keyframes(ctx: BuildContext, config: ShardsConfig) -> list[tuple[str, str, int]]:
    """[(sample token, scene partition, estimated bytes)] of the split's keyframes."""
    from pipeline.stages.index import read_index

    rows = read_index(ctx, "keyframes", columns=["sample_token", "partition", "cams", "lidar"]).to_pylist()
    out = []
    for r in rows:
        cams = r["cams"] or []
        src = (cams[0]["width"], cams[0]["height"]) if cams else None
        est = _image_bytes(sum(int(c["size"] or 0) for c in cams), config, src)
        est += int(4 * int(r["lidar"]["size"] or 0) * _LIDAR_EST) + _TEXT_EST
        out.append((r["sample_token"], r["partition"], est))
    return out


def plan_sweeps(ctx: BuildContext, config: ShardsConfig) -> list[tuple[str, str, int]]:
    """[(CAM_FRONT sd token, scene partition, estimated bytes)] of the split's 12 Hz frames."""
    from pipeline.stages.index import read_index

    rows = read_index(ctx, "sweeps", columns=["sd_token", "partition", "channel", "size", "width",
                                               "height"]).to_pylist()
    lidar = sorted(int(r["size"] or 0) for r in rows if r["channel"] == "LIDAR_TOP")
    lidar_est = int((lidar[len(lidar) // 2] if lidar else 0) * _LIDAR_EST)
    return [(r["sd_token"], r["partition"],
             _image_bytes(6 * int(r["size"] or 0), config, (r["width"], r["height"])) + lidar_est + 4096)
            for r in rows if r["channel"] == CAMERAS[0]]


# --------------------------------------------------------------------------------------------- cameras
def read_cameras(ctx: BuildContext, cams: list[dict[str, Any]], token: str, table: str,
                 config: ShardsConfig) -> tuple[list[bytes], list[tuple[int, int]]]:
    """The 6 camera JPEGs (checked) in HERMES order, and their sizes; re-encoded when configured."""
    channels = [c["channel"] for c in cams]
    if tuple(channels) != CAMERAS:
        raise DataError("camera list is not the six HERMES cameras in order", table=table, record=token,
                        field="cams", detail=", ".join(channels))
    data, sizes = [], []
    for cam in cams:
        path = resolve_inside(ctx.nuscenes, cam["path"], table=table, record=token,
                              field=f"cams.{cam['channel']}.path")
        blob, size = read_camera(path, rel=cam["path"], channel=cam["channel"], token=token)
        data.append(blob)
        sizes.append(size)
    check_same_size(sizes, channels, [c["path"] for c in cams], token)
    for cam, size in zip(cams, sizes):
        want = (cam.get("width"), cam.get("height"))
        if None not in want and tuple(want) != tuple(size):
            raise DataError("camera JPEG size differs from the table", file=cam["path"], record=token,
                            field=cam["channel"], detail=f"{size[0]}x{size[1]} on disk, {want[0]}x{want[1]} "
                                                         f"in {table}")
    if config.image_size:
        dst = (int(config.image_size[0]), int(config.image_size[1]))
        data = [reencode_jpeg(b, dst, config.jpeg_quality) for b in data]
    return data, sizes


def scaled_calib(calib: dict[str, Any], src: tuple[int, int], config: ShardsConfig) -> dict[str, Any]:
    """Calibration for re-encoded images: intrinsics scaled, lidar2img recomputed."""
    if not config.image_size:
        return calib
    dst = (int(config.image_size[0]), int(config.image_size[1]))
    K = scale_intrinsics(np.asarray(calib["cam_intrinsic"]), src, dst)
    out = dict(calib)
    out.update(cam_intrinsic=K, cam2img=K, lidar2img=lidar2img_from_intrinsics(K, calib["lidar2cam"]))
    return out


def _out_sizes(sizes: list[tuple[int, int]], config: ShardsConfig) -> list[list[int]]:
    if config.image_size:
        return [[int(config.image_size[0]), int(config.image_size[1])] for _ in sizes]
    return [list(s) for s in sizes]


def _upstream_error(what: str, key: str, token: str, upstream: dict[str, tuple[str, str, str | None]],
                    stage_hint: str = "") -> DataError:
    stage, reason, file = upstream.get(key) or upstream.get(token) or (stage_hint, "", None)
    if stage:
        return DataError(f"{what} quarantined upstream in stage {stage}", detail=reason, record=token, file=file)
    return DataError(f"{what} missing from the upstream outputs", detail=key, record=token)


# --------------------------------------------------------------------------------------------- keyframes
class _KeyframeSource:
    """One scene partition's upstream outputs, restricted to the tokens a shard needs."""

    def __init__(self, ctx: BuildContext, pid: str, tokens: set[str]) -> None:
        from pipeline.stages.augment import load_masked
        from pipeline.stages.poses import load_poses
        from pipeline.stages.targets import TargetsReader
        from pipeline.stages.text import load_text

        self.rows = {r["sample_token"]: r for r in _keyframe_rows(ctx, pid, tokens)}
        self.poses = {t: p for t, p in load_poses(ctx, pid).items() if t in tokens}
        self.text = {t: v for t, v in _cached_text(ctx, pid, load_text).items() if t in tokens}
        self.masked = {t: v for t, v in load_masked(ctx, pid).items() if t in tokens}
        self.reader = TargetsReader(ctx, pid)
        self.frames = set(self.reader.frames())
        self.lidar_quarantined = set(self.reader.quarantined())


#: the keyframes.parquet columns a keyframe sample uses (the others, e.g. lidar_sweeps, are not converted)
_KEYFRAME_COLUMNS = ["sample_token", "scene_token", "scene_name", "location", "timestamp", "frame_idx", "cams"]


def _keyframe_rows(ctx: BuildContext, pid: str, tokens: set[str]) -> list[dict[str, Any]]:
    """The index rows of one scene partition's keyframes that a shard needs (only those become dicts)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    from pipeline.stages.index import read_index

    table = read_index(ctx, "keyframes", columns=_KEYFRAME_COLUMNS, partition=pid)
    wanted = pc.is_in(table["sample_token"], value_set=pa.array(sorted(tokens), type=pa.string()))
    return table.filter(wanted).to_pylist()


def _stat_key(path: Path) -> tuple[int, int, int] | None:
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return st.st_ino, st.st_size, st.st_mtime_ns


def _cached_text(ctx: BuildContext, pid: str, load: Any) -> dict[str, Any]:
    """`load_text(ctx, pid)`, cached per worker process: every shard task of a block reads the same scene
    partitions' text. Keyed by the (inode, size, mtime) of each source's jsonl, so a rewritten file
    (atomic rename = new inode) is read again; the records are frozen and only read here."""
    from pipeline.stages.text import SOURCE_ORDER

    base = ctx.stage_dir("text")
    key = (str(base), pid) + tuple(_stat_key(base / source / f"{pid}.jsonl") for source in SOURCE_ORDER)
    hit = _TEXT_CACHE.get(key)
    if hit is None:
        hit = load(ctx, pid)
        _TEXT_CACHE[key] = hit
        while len(_TEXT_CACHE) > _TEXT_CACHE_SIZE:
            _TEXT_CACHE.popitem(last=False)
    else:
        _TEXT_CACHE.move_to_end(key)
    return hit


def _grouped(samples: list[tuple[str, str]]) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for token, pid in samples:
        out.setdefault(pid, set()).add(token)
    return out


def _encoded(samples: list[tuple[str, str]], source_of: Callable[[str, set[str]], Any],
             members_of: Callable[[Any, str], dict[str, bytes]]) -> Iterator[tuple[str, Any]]:
    """(key, members) per sample in shard order, or (key, DataError) for a bad one; the upstream outputs
    of each scene partition are loaded once (`source_of(pid, keys)`)."""
    sources = {pid: source_of(pid, keys) for pid, keys in sorted(_grouped(samples).items())}
    for key, pid in samples:
        try:
            yield key, members_of(sources[pid], key)
        except DataError as err:
            yield key, err


def keyframe_samples(ctx: BuildContext, config: ShardsConfig, samples: list[tuple[str, str]],
                     upstream: dict[str, tuple[str, str, str | None]]) -> Iterator[tuple[str, Any]]:
    return _encoded(samples, lambda pid, toks: _KeyframeSource(ctx, pid, toks),
                    lambda src, token: _keyframe_members(ctx, config, src, token, upstream))


def _keyframe_members(ctx: BuildContext, config: ShardsConfig, src: _KeyframeSource, token: str,
                      upstream: dict[str, tuple[str, str, str | None]]) -> dict[str, bytes]:
    row = src.rows.get(token)
    if row is None:
        raise DataError("keyframe missing from index/keyframes.parquet", record=token, table="keyframes")
    pose = src.poses.get(token)
    if pose is None:
        raise _upstream_error("keyframe poses", token, token, upstream)
    points = {}
    for frame in pose["frames"]:
        lidar_tok = str(pose["frames"][int(frame["src"])]["lidar_sd_token"])
        if lidar_tok not in points:
            if lidar_tok not in src.frames:
                hint = "targets" if lidar_tok in src.lidar_quarantined else ""
                raise _upstream_error(f"LiDAR frame {lidar_tok}", lidar_tok, token, upstream, hint)
            points[lidar_tok] = src.reader.points(lidar_tok)
    images, sizes = read_cameras(ctx, row["cams"], token, "keyframes", config)
    meta = {"token": token, "scene_name": row["scene_name"], "scene_token": row["scene_token"],
            "split": ctx.split, "timestamp": int(row["timestamp"]), "frame_idx": int(row["frame_idx"]),
            "location": row["location"], "cams": list(CAMERAS), "image_size": _out_sizes(sizes, config)}
    records = [r.to_dict() if hasattr(r, "to_dict") else dict(r) for r in src.text.get(token, [])]
    return encode_keyframe(meta=meta, images=images, pose=pose, points=points, records=records,
                           masked=src.masked.get(token, []), calib=scaled_calib(pose["calib"], sizes[0], config))


# --------------------------------------------------------------------------------------------- sweeps
class _SweepSource:
    """One scene partition's pre-training frames (restricted to the keys a shard needs)."""

    def __init__(self, ctx: BuildContext, pid: str, keys: set[str]) -> None:
        from pipeline.stages.index import read_index
        from pipeline.stages.targets import TargetsReader

        self.reader = TargetsReader(ctx, pid)
        self.frames_by_key = {f["key"]: f for f in self.reader.pretrain_frames() if f["key"] in keys}
        self.stored = set(self.reader.frames())
        self.lidar_quarantined = set(self.reader.quarantined())
        rows = read_index(ctx, "sweeps", partition=pid).to_pylist()
        self.rows = {r["sd_token"]: r for r in rows}


def sweep_samples(ctx: BuildContext, config: ShardsConfig, samples: list[tuple[str, str]],
                  upstream: dict[str, tuple[str, str, str | None]]) -> Iterator[tuple[str, Any]]:
    return _encoded(samples, lambda pid, keys: _SweepSource(ctx, pid, keys),
                    lambda src, key: _sweep_members(ctx, config, src, key, upstream))


def _sweep_members(ctx: BuildContext, config: ShardsConfig, src: _SweepSource, key: str,
                   upstream: dict[str, tuple[str, str, str | None]]) -> dict[str, bytes]:
    from pipeline.geometry import transform_from_pose

    frame = src.frames_by_key.get(key)
    if frame is None:
        raise _upstream_error("pre-training frame", key, key, upstream)
    lidar_tok = frame["lidar_sd_token"]
    lidar_row = src.rows.get(lidar_tok)
    if lidar_tok not in src.stored or lidar_row is None:
        hint = "targets" if lidar_tok in src.lidar_quarantined else ""
        raise _upstream_error(f"LiDAR sweep {lidar_tok}", lidar_tok, key, upstream, hint)
    cams = []
    for cam in frame["cams"]:
        row = src.rows.get(cam["sd_token"], {})
        cams.append({**cam, "width": row.get("width"), "height": row.get("height")})
    images, sizes = read_cameras(ctx, cams, key, "sweeps", config)
    K = np.asarray(frame["cam_intrinsic"], np.float64)
    calib = {"cam_intrinsic": K, "cam2img": K, "lidar2cam": frame["lidar2cam"], "lidar2img": frame["lidar2img"],
             "lidar2ego": transform_from_pose(lidar_row["sensor2ego_translation"], lidar_row["sensor2ego_rotation"]),
             "ego2global": transform_from_pose(lidar_row["ego2global_translation"], lidar_row["ego2global_rotation"])}
    meta = {"token": key, "scene_name": frame["scene_name"], "split": ctx.split,
            "timestamp": int(frame["timestamp"]), "cams": list(CAMERAS), "image_size": _out_sizes(sizes, config),
            "lidar_sd_token": lidar_tok, "cam_tokens": [c["sd_token"] for c in frame["cams"]]}
    return encode_sweep(meta=meta, images=images, calib=scaled_calib(calib, sizes[0], config),
                        points=src.reader.points(lidar_tok))
