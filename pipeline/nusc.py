"""The ONLY module that imports nuscenes-devkit: load a dataroot once, extract plain records.

Everything downstream works on the Parquet tables the index stage writes from these records; dask
workers never receive the `NuScenes` object.

Raw table records (v1.0-*/sample_data.json), for orientation:

    {"token": "03bea5...", "sample_token": "ca9a28...", "ego_pose_token": "03bea5...",
     "calibrated_sensor_token": "4ff47c...", "timestamp": 1532402927637525, "fileformat": "jpg",
     "is_key_frame": true, "height": 900, "width": 1600,
     "filename": "samples/CAM_BACK/n015-2018-07-24-11-22-45+0800__CAM_BACK__1532402927637525.jpg",
     "prev": "", "next": ""}

CAN bus expansion (can_bus/scene-0061_pose.json, 50 Hz):

    [{"utime": 1532402927665106, "pos": [411.2, 1180.7, 0.0], "orientation": [0.572, 0.0, 0.0, -0.820],
      "vel": [8.98, 0.0, 0.0], "accel": [-0.57, -0.21, 10.01], "rotation_rate": [0.004, 0.028, 0.017]}, ...]
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any, Iterator

from pipeline.constants import CHANNELS, NUSCENES_TABLES
from pipeline.errors import DataError, PipelineError
from pipeline.files import resolve_inside

log = logging.getLogger(__name__)

QUAT_TOL = 1e-3
CAN_FIELDS = ("pos", "orientation", "vel", "accel", "rotation_rate")
#: Tables whose timestamps the pipeline reads (checked for float seconds table-wide at load).
TIMESTAMP_TABLES = ("sample", "sample_data")


def split_scene_names(version: str, split: str) -> list[str]:
    """Scene names of a devkit split (`create_splits_scenes`), checked against the version."""
    from nuscenes.utils.splits import create_splits_scenes

    allowed = {
        "v1.0-mini": ("mini_train", "mini_val"),
        "v1.0-trainval": ("train", "val", "train_detect", "train_track"),
        "v1.0-test": ("test",),
    }
    if version not in allowed:
        raise PipelineError(f"unknown nuScenes version {version!r}; known: {', '.join(allowed)}")
    if split not in allowed[version]:
        raise PipelineError(f"split {split!r} is not a split of {version}; choose one of {', '.join(allowed[version])}")
    return list(create_splits_scenes()[split])


def load_nuscenes(version: str, dataroot: str | Path) -> Any:
    """`NuScenes(version, dataroot)`, with every table problem turned into a `DataError` naming the file,
    table, record and field: missing table files, invalid JSON, records without a token, duplicate tokens,
    references to tokens that do not exist, a table whose timestamps are all non-integer (float seconds).

    These are whole-dataset problems (no unit can be set aside), so they stop the build in both modes.
    """
    from nuscenes.nuscenes import NuScenes

    root = Path(dataroot)
    table_dir = root / version
    if not table_dir.is_dir():
        raise DataError("nuScenes table folder missing", file=table_dir)
    for name in NUSCENES_TABLES:
        path = table_dir / f"{name}.json"
        if not path.exists():
            raise DataError("nuScenes table file missing", file=path, table=name)
    try:
        nusc = NuScenes(version=version, dataroot=str(root), verbose=False)
    except (KeyError, AssertionError, ValueError, TypeError, IndexError, AttributeError, UnicodeDecodeError) as err:
        # The devkit's own message names no table: find the first problem ourselves, from the raw files.
        check_tables(read_raw_tables(table_dir), table_dir)
        raise DataError("the devkit could not load the tables", detail=f"{type(err).__name__}: {err}",
                        file=table_dir) from None
    check_tables({name: getattr(nusc, name) for name in NUSCENES_TABLES}, table_dir)
    return nusc


def read_raw_tables(table_dir: Path) -> dict[str, list[dict[str, Any]]]:
    """The table files as parsed JSON (only used to diagnose a table set the devkit refused)."""
    out = {}
    for name in NUSCENES_TABLES:
        path = table_dir / f"{name}.json"
        try:
            data = json.loads(path.read_bytes())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise DataError("table is not valid JSON", detail=str(err), file=path, table=name) from None
        if not isinstance(data, list) or not all(isinstance(r, dict) for r in data):
            raise DataError("table must be a JSON list of objects", file=path, table=name)
        out[name] = data
    return out


def ref_table(field: str, table: str) -> str | None:
    """The table a field refers to (`sample_token` -> sample, `next` -> the same table), else None."""
    if field in ("prev", "next"):
        return table
    base = field[:-len("_tokens")] if field.endswith("_tokens") else field[:-len("_token")] if field.endswith("_token") else None
    if base is None:
        return None
    return {"first_sample": "sample", "last_sample": "sample", "first_annotation": "sample_annotation",
            "last_annotation": "sample_annotation"}.get(base, base)


def check_tables(tables: dict[str, list[dict[str, Any]]], table_dir: Path) -> None:
    """Tokens present and unique, every reference resolvable, timestamps not float seconds table-wide."""
    index: dict[str, set[str]] = {}
    for name, records in tables.items():
        if not isinstance(records, list):
            raise DataError("table must be a JSON list of objects", file=table_dir / f"{name}.json", table=name)
        index[name] = _unique_tokens(name, records, table_dir / f"{name}.json")
    for name, records in tables.items():
        _check_refs(name, records, index, table_dir / f"{name}.json")
    for name in TIMESTAMP_TABLES:
        _check_timestamp_units(name, tables.get(name, []), table_dir / f"{name}.json")


def _unique_tokens(name: str, records: list[dict[str, Any]], path: Path) -> set[str]:
    tokens = [r.get("token") if isinstance(r, dict) else None for r in records]
    for i, token in enumerate(tokens):
        if not isinstance(token, str) or not token:
            raise DataError("record has no token", file=path, table=name, record=f"#{i}", field="token")
    seen = set(tokens)
    if len(seen) == len(tokens):
        return seen
    seen = set()
    for i, token in enumerate(tokens):
        if token in seen:
            raise DataError("duplicate token in table", detail=f"second occurrence at record #{i}", file=path,
                            table=name, record=token, field="token")
        seen.add(token)
    return seen


def _check_refs(name: str, records: list[dict[str, Any]], index: dict[str, set[str]], path: Path) -> None:
    """Every reference field resolves (set differences first: ~1 s for trainval's 1.2 M annotations)."""
    fields = sorted(f for f in set().union(*map(dict.keys, records)) if ref_table(f, name) in index)
    for field in fields:
        known = index[ref_table(field, name)]  # type: ignore[index]
        allowed = {""} if field in ("prev", "next") else set()
        try:
            if field.endswith("_tokens"):
                values = {v for r in records for v in (r.get(field) or ())}
            else:
                values = {r[field] for r in records if field in r}
            if not (values - known - allowed):
                continue
        except TypeError:           # an unhashable value: the record loop below names it
            pass
        _first_bad_ref(name, records, field, known, allowed, path)


def _first_bad_ref(name: str, records: list[dict[str, Any]], field: str, known: set[str], allowed: set[str],
                   path: Path) -> None:
    target = ref_table(field, name)
    for r in records:
        if field not in r:
            continue
        values = r[field] if field.endswith("_tokens") and isinstance(r[field], list) else [r[field]]
        for v in values:
            if not isinstance(v, str) or (v not in known and v not in allowed):
                raise DataError("a record refers to a token that does not exist",
                                detail=f"{v!r} is not a token of table {target}", file=path, table=name,
                                record=r["token"], field=field)


def _check_timestamp_units(name: str, records: list[dict[str, Any]], path: Path) -> None:
    """A table whose timestamps are ALL non-integers was written in float seconds: a whole-table error
    (one bad record is a per-keyframe problem, found when that record is read)."""
    stamps = [r.get("timestamp") for r in records]
    if stamps and not any(_is_int(t) for t in stamps):
        raise DataError("timestamps are not integer microseconds", detail=f"every record (e.g. {stamps[0]!r}; "
                        f"float seconds?)", file=path, table=name, record=records[0].get("token"), field="timestamp")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _int_timestamp(value: Any, table: str, token: str, field: str = "timestamp") -> int:
    if not _is_int(value):
        hint = " (float seconds?)" if isinstance(value, float) and abs(value) < 1e11 else ""
        raise DataError("timestamp is not integer microseconds", detail=f"{value!r}{hint}", table=table,
                        record=token, field=field)
    return value


def _unit_quat(q: Any, table: str, token: str, field: str = "rotation") -> list[float]:
    if not isinstance(q, (list, tuple)) or len(q) != 4:
        raise DataError("quaternion must have 4 components", detail=repr(q), table=table, record=token, field=field)
    vals = _floats(q, table, token, field)
    norm = math.sqrt(sum(v * v for v in vals))
    if not all(math.isfinite(v) for v in vals) or abs(norm - 1.0) > QUAT_TOL:
        raise DataError("quaternion is not a unit quaternion", detail=f"norm {norm:.6g}", table=table,
                        record=token, field=field)
    return vals


def _floats(values: Any, table: str, token: str, field: str) -> list[float]:
    try:
        return [float(x) for x in values]
    except (TypeError, ValueError):
        raise DataError("not a list of numbers", detail=repr(values)[:80], table=table, record=token,
                        field=field) from None


def _vec3(v: Any, table: str, token: str, field: str) -> list[float]:
    if not isinstance(v, (list, tuple)) or len(v) != 3 or not all(math.isfinite(x) for x in _floats(v, table, token, field)):
        raise DataError("translation must be 3 finite numbers", detail=repr(v), table=table, record=token, field=field)
    return [float(x) for x in v]


def sd_record(nusc: Any, sd_token: str, dataroot: Path) -> dict[str, Any]:
    """One sample_data as a plain record: path (confined to the dataroot), calibration, ego pose."""
    sd = nusc.get("sample_data", sd_token)
    cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    ep = nusc.get("ego_pose", sd["ego_pose_token"])
    path = _blob_path(dataroot, sd["filename"], sd_token)
    intrinsic = cs.get("camera_intrinsic") or []
    flat = [float(x) for row in intrinsic for x in row]
    if intrinsic and len(flat) != 9:
        raise DataError("camera_intrinsic must be 3x3", table="calibrated_sensor", record=cs["token"],
                        field="camera_intrinsic")
    return {
        "sd_token": sd_token,
        "path": sd["filename"],
        "timestamp": _int_timestamp(sd["timestamp"], "sample_data", sd_token),
        "is_key_frame": bool(sd["is_key_frame"]),
        "size": path.stat().st_size if path.exists() else -1,
        "width": int(sd.get("width") or 0),
        "height": int(sd.get("height") or 0),
        "intrinsic": flat,
        "sensor2ego_translation": _vec3(cs["translation"], "calibrated_sensor", cs["token"], "translation"),
        "sensor2ego_rotation": _unit_quat(cs["rotation"], "calibrated_sensor", cs["token"]),
        "ego2global_translation": _vec3(ep["translation"], "ego_pose", ep["token"], "translation"),
        "ego2global_rotation": _unit_quat(ep["rotation"], "ego_pose", ep["token"]),
        "prev": sd["prev"],
        "next": sd["next"],
    }


def _blob_path(dataroot: Path, relpath: Any, sd_token: str) -> Path:
    """A sample_data file path, confined to the dataroot (`resolve_inside` names a symlink escape)."""
    return resolve_inside(dataroot, relpath, table="sample_data", record=sd_token, field="filename")


def scene_sample_tokens(nusc: Any, scene: dict[str, Any]) -> list[str]:
    """The scene's keyframes along `next`, checking the chain (no loops, no jumps to another scene).

    The errors name the record whose `next` field is wrong (the scene's `first_sample_token` for the first).
    """
    tokens: list[str] = []
    seen: set[str] = set()
    token = scene["first_sample_token"]
    while token:
        where = {"table": "sample", "record": tokens[-1], "field": "next"} if tokens else \
            {"table": "scene", "record": scene["token"], "field": "first_sample_token"}
        if token in seen:
            raise DataError("sample next-chain loops", detail=f"scene {scene['name']}: back to {token}", **where)
        seen.add(token)
        try:
            sample = nusc.get("sample", token)
        except KeyError:
            raise DataError("sample next-chain points to a missing sample", detail=f"scene {scene['name']}: {token}",
                            **where) from None
        if sample["scene_token"] != scene["token"]:
            other = next((s["name"] for s in nusc.scene if s["token"] == sample["scene_token"]), sample["scene_token"])
            raise DataError("sample next-chain jumps to another scene",
                            detail=f"scene {scene['name']}: {token} is in {other}", **where)
        tokens.append(token)
        token = sample["next"]
    return tokens


def channel_chain(nusc: Any, sd_token: str) -> list[str]:
    """All sample_data tokens of one channel's chain that contains `sd_token`, in time order."""
    first = sd_token
    seen = {first}
    while nusc.get("sample_data", first)["prev"]:
        first = nusc.get("sample_data", first)["prev"]
        if first in seen:
            raise DataError("sample_data prev-chain loops", table="sample_data", record=first, field="prev")
        seen.add(first)
    out, token, seen = [], first, set()
    while token:
        if token in seen:
            raise DataError("sample_data next-chain loops", table="sample_data", record=token, field="next")
        seen.add(token)
        out.append(token)
        token = nusc.get("sample_data", token)["next"]
    return out


def sample_channels(sample: dict[str, Any]) -> dict[str, str]:
    """The sample's sd token per required channel; a missing camera or LiDAR is a data error."""
    data = sample.get("data", {})
    missing = [c for c in CHANNELS if c not in data]
    if missing:
        raise DataError("sample lacks a sensor channel", table="sample", record=sample["token"], field="data",
                        detail=", ".join(missing))
    return {c: data[c] for c in CHANNELS}


def read_can_pose(dataroot: Path, scene_name: str) -> tuple[list[dict[str, Any]] | None, str]:
    """The scene's CAN `pose` messages, or (None, reason) when there are none."""
    path = dataroot / "can_bus" / f"{scene_name}_pose.json"
    if not path.exists():
        return None, "no can_bus pose file"
    try:
        msgs = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DataError("CAN bus file is not valid JSON", file=path, detail=str(err)) from None
    if not isinstance(msgs, list):
        raise DataError("CAN bus file must hold a list of messages", file=path)
    if not msgs:
        return None, "can_bus pose file has no messages"
    out = []
    for i, m in enumerate(msgs):
        try:
            rec = {"utime": _int_timestamp(m["utime"], "can_bus", f"{scene_name}[{i}]", "utime")}
            for f in CAN_FIELDS:
                vals = [float(x) for x in m[f]]
                if len(vals) != (4 if f == "orientation" else 3):
                    raise ValueError(f)
                rec[f] = vals
        except (KeyError, TypeError, ValueError) as err:
            raise DataError("malformed CAN bus message", file=path, record=f"message {i}", field=str(err)) from None
        out.append(rec)
    for i in range(1, len(out)):
        if out[i]["utime"] < out[i - 1]["utime"]:
            raise DataError("CAN bus messages out of order", file=path, record=f"message {i}", field="utime")
    return out, ""


def can_choices(msgs: list[dict[str, Any]], timestamp: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """(BEVFormer's "first message after", natural "last message at or before") for a timestamp."""
    after = next((m for m in msgs if m["utime"] > timestamp), msgs[-1])
    before = msgs[0]
    for m in msgs:
        if m["utime"] <= timestamp:
            before = m
        else:
            break
    return after, before


def iter_scenes(nusc: Any, names: list[str]) -> Iterator[dict[str, Any]]:
    by_name = {s["name"]: s for s in nusc.scene}
    for name in sorted(names):
        if name in by_name:
            yield by_name[name]
