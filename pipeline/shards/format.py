"""The shard sample format: member names, byte-reproducible encoding, decoding (no pickle anywhere).

A sample is a dict {member name: bytes}; the member names are lower case, contain exactly one dot
(the extension) and are the same for every sample of a set (see ARCHITECTURE.md "Shard members"):

    cam_front.jpg ... cam_back_right.jpg   JPEG bytes (6 cameras, HERMES order)
    meta.json                              sample facts (schema_version, set, token, ...)
    calib.npz                              camera/LiDAR calibration (float64)
    lidar.npz                              the unique valid frames' points (float32 xyz, uint8 features)
    ego.npz, plan.npz, text.json           keyframes only

`.npz` members are zip files written with a fixed timestamp and fixed member order (numpy's own
`savez` stamps the current time) and read back with `allow_pickle=False`. JSON is canonical (sorted
keys, no whitespace). Same inputs -> identical bytes.
"""

from __future__ import annotations

import io
import json
import logging
import zipfile
from typing import Any, Mapping, Sequence

import numpy as np

from pipeline.constants import CAMERAS
from pipeline.errors import DataError, PipelineError

log = logging.getLogger(__name__)

SCHEMA_VERSION = "1.0.0"
SCHEMA_MAJOR = 1
SETS: tuple[str, ...] = ("keyframes", "sweeps")
CAMERA_MEMBERS: tuple[str, ...] = tuple(f"{c.lower()}.jpg" for c in CAMERAS)
KEYFRAME_MEMBERS: tuple[str, ...] = CAMERA_MEMBERS + (
    "meta.json", "calib.npz", "lidar.npz", "ego.npz", "plan.npz", "text.json")
SWEEP_MEMBERS: tuple[str, ...] = CAMERA_MEMBERS + ("meta.json", "calib.npz", "lidar.npz")
SET_MEMBERS: dict[str, tuple[str, ...]] = {"keyframes": KEYFRAME_MEMBERS, "sweeps": SWEEP_MEMBERS}
NUM_FRAMES = 4
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def check_schema_version(version: str) -> None:
    """Raise PipelineError unless `version` is "1.x.y" (the major this code reads)."""
    try:
        major = int(str(version).split(".")[0])
    except ValueError:
        raise PipelineError(f"unknown schema major version in {version!r} (expected {SCHEMA_MAJOR}.x.y)") from None
    if major != SCHEMA_MAJOR:
        raise PipelineError(f"unknown schema major version {major} in {version!r}: this code reads "
                            f"{SCHEMA_MAJOR}.x.y shards (written with {SCHEMA_VERSION})")


# --------------------------------------------------------------------------------------------- npz / json
def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """A deterministic .npz (ZIP_STORED, fixed dates, sorted names, no object arrays).

    Each member is the `.npy` header followed by the array's own buffer, streamed into the zip
    without intermediate copies (same bytes as `np.lib.format.write_array` + `ZipFile.writestr`)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            arr = np.array(arrays[name], order="C", copy=False)   # (ascontiguousarray makes 0-d 1-d)
            if arr.dtype.hasobject:
                raise TypeError(f"npz member {name!r} has an object dtype (would need pickle)")
            header = _npy_header(arr)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE)
            info.external_attr = 0o644 << 16
            info.file_size = len(header) + arr.nbytes      # what writestr sets (decides zip64 the same way)
            with zf.open(info, mode="w") as dest:
                dest.write(header)
                if arr.nbytes:
                    dest.write(arr.reshape(-1).view(np.uint8))
    return buf.getvalue()


def _npy_header(arr: np.ndarray) -> bytes:
    """The `.npy` header `np.lib.format.write_array` writes for a C-contiguous `arr`."""
    head = io.BytesIO()
    write_header = getattr(np.lib.format, "_write_array_header", None)
    if write_header is None:   # another numpy: write the whole array once and keep its header
        np.lib.format.write_array(head, arr, allow_pickle=False)
        return head.getvalue()[:head.tell() - arr.nbytes]
    write_header(head, np.lib.format.header_data_from_array_1_0(arr), None)
    return head.getvalue()


def load_npz(data: bytes) -> dict[str, np.ndarray]:
    """Read an .npz member (never pickle) into a plain dict of writable arrays: the direct reader of
    `pipeline.shards.npz` for our stored members, `np.load(allow_pickle=False)` for anything else."""
    from pipeline.shards.npz import arrays_from_npz

    return arrays_from_npz(data)


def json_bytes(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode()


_PLAIN_TYPES = frozenset({str, int, float, bool, type(None)})


def _json_plain(obj: Any) -> Any:
    if type(obj) in _PLAIN_TYPES:       # exact JSON scalars (not numpy's float64 etc.): returned as they are
        return obj
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {str(k): _json_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_plain(v) for v in obj]
    return obj


# --------------------------------------------------------------------------------------------- encoding
def lidar_arrays(points: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
                 frame_of_slot: Sequence[int]) -> dict[str, np.ndarray]:
    """Concatenate the unique frames' (xyz, intensity, ring) with offsets (F+1,) and frame_of_slot."""
    xyz = [np.asarray(p[0], dtype=np.float32).reshape(-1, 3) for p in points]
    inten = [np.asarray(p[1], dtype=np.uint8).reshape(-1) for p in points]
    ring = [np.asarray(p[2], dtype=np.uint8).reshape(-1) for p in points]
    offsets = np.zeros(len(points) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(x) for x in xyz])
    return {
        "xyz": np.concatenate(xyz) if xyz else np.zeros((0, 3), np.float32),
        "intensity": np.concatenate(inten) if inten else np.zeros(0, np.uint8),
        "ring": np.concatenate(ring) if ring else np.zeros(0, np.uint8),
        "offsets": offsets,
        "frame_of_slot": np.asarray(frame_of_slot, dtype=np.int64),
    }


def unique_frames(frames: Sequence[Mapping[str, Any]]) -> tuple[list[str], list[int]]:
    """(lidar sd tokens of the unique source frames in slot order, frame_of_slot (4,))."""
    tokens: list[str] = []
    slot: list[int] = []
    for f in frames:
        src = frames[int(f["src"])]
        tok = str(src["lidar_sd_token"])
        if tok not in tokens:
            tokens.append(tok)
        slot.append(tokens.index(tok))
    return tokens, slot


def calib_arrays(calib: Mapping[str, Any]) -> dict[str, np.ndarray]:
    return {k: np.asarray(calib[k], dtype=np.float64)
            for k in ("cam_intrinsic", "cam2img", "lidar2cam", "lidar2img", "lidar2ego", "ego2global")}


def _camera_members(images: Sequence[bytes]) -> dict[str, bytes]:
    if len(images) != len(CAMERAS):
        raise ValueError(f"expected {len(CAMERAS)} camera images, got {len(images)}")
    return {m: bytes(b) for m, b in zip(CAMERA_MEMBERS, images)}


def encode_keyframe(*, meta: Mapping[str, Any], images: Sequence[bytes], pose: Mapping[str, Any],
                    points: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
                    records: Sequence[Mapping[str, Any]], masked: Sequence[Mapping[str, Any]],
                    calib: Mapping[str, Any] | None = None) -> dict[str, bytes]:
    """Members of one keyframe sample.

    `meta`: the meta.json fields except schema_version/set/frame_* (added here from `pose`);
    `images`: 6 JPEG byte strings in HERMES order; `pose`: the `load_poses` entry (frames, calib,
    plan, can_available, all_futures_valid); `points`: lidar sd token -> (xyz, intensity, ring) for
    every unique source frame; `records`: TextRecord dicts; `masked`: augment dicts; `calib`
    overrides pose["calib"] (e.g. after re-encoding images at another size).
    """
    frames = list(pose["frames"])
    if len(frames) != NUM_FRAMES:
        raise ValueError(f"expected {NUM_FRAMES} frames, got {len(frames)}")
    tokens, slot = unique_frames(frames)
    full_meta = dict(meta)
    full_meta.update(schema_version=SCHEMA_VERSION, set="keyframes",
                     frame_tokens=[str(f["token"]) for f in frames],
                     frame_valid=[bool(f["valid"]) for f in frames],
                     frame_src=[int(f["src"]) for f in frames],
                     all_futures_valid=bool(pose["all_futures_valid"]),
                     can_available=bool(pose["can_available"]))
    ego = {
        "can_bus": np.stack([np.asarray(f["can_bus"], np.float64) for f in frames]),
        "ego2global": np.stack([np.asarray(f["ego2global"], np.float64) for f in frames]),
        "lidar2ego": np.stack([np.asarray(f["lidar2ego"], np.float64) for f in frames]),
        "lidar0_from_lidark": np.stack([np.asarray(f["lidar0_from_lidark"], np.float64) for f in frames]),
        "valid": np.asarray([bool(f["valid"]) for f in frames], dtype=bool),
        "timestamp": np.asarray([int(f["timestamp"]) for f in frames], dtype=np.int64),
    }
    plan = pose["plan"]
    members = _camera_members(images)
    members.update({
        "meta.json": json_bytes(_json_plain(full_meta)),
        "calib.npz": npz_bytes(calib_arrays(calib if calib is not None else pose["calib"])),
        "lidar.npz": npz_bytes(lidar_arrays([points[t] for t in tokens], slot)),
        "ego.npz": npz_bytes(ego),
        "plan.npz": npz_bytes({"waypoints": np.asarray(plan["waypoints"], np.float64).reshape(-1, 3),
                               "mask": np.asarray(plan["mask"], dtype=bool).reshape(-1),
                               "command": np.asarray(int(plan["command"]), dtype=np.int64)}),
        "text.json": json_bytes(_json_plain({"records": list(records), "masked": list(masked)})),
    })
    return members


def encode_sweep(*, meta: Mapping[str, Any], images: Sequence[bytes], calib: Mapping[str, Any],
                 points: tuple[np.ndarray, np.ndarray, np.ndarray]) -> dict[str, bytes]:
    """Members of one 12 Hz pre-training sample (key = CAM_FRONT sd token; one LiDAR frame)."""
    full_meta = dict(meta)
    full_meta.update(schema_version=SCHEMA_VERSION, set="sweeps")
    members = _camera_members(images)
    members.update({
        "meta.json": json_bytes(_json_plain(full_meta)),
        "calib.npz": npz_bytes(calib_arrays(calib)),
        "lidar.npz": npz_bytes(lidar_arrays([points], [0])),
    })
    return members


# --------------------------------------------------------------------------------------------- decoding
def member_name(name: str) -> str:
    """'TOKEN.cam_front.jpg' or 'cam_front.jpg' -> 'cam_front.jpg'."""
    base = name.rsplit("/", 1)[-1]
    parts = base.split(".")
    return ".".join(parts[-2:]) if len(parts) >= 2 else base


def decode_sample(members: Mapping[str, bytes]) -> dict[str, Any]:
    """Decode a sample's members (as webdataset/wids give them, keys with or without the token).

    Returns {"__key__"...(passed through), "meta": dict, "images": {CAM_X: JPEG bytes},
    "calib"/"lidar"/"ego"/"plan": {name: ndarray}, "text": dict}. JPEGs stay encoded (decoding and
    normalisation are the loader's choice). Raises PipelineError on an unknown schema major and
    DataError on a missing or undecodable member.
    """
    by_name: dict[str, bytes] = {}
    out: dict[str, Any] = {}
    for key, value in members.items():
        if key.startswith("__"):
            out[key] = value
            continue
        by_name[member_name(key)] = value if isinstance(value, bytes) else bytes(value)
    if "meta.json" not in by_name:
        raise DataError("shard sample has no meta.json", record=str(out.get("__key__", "")))
    meta = json.loads(by_name["meta.json"])
    check_schema_version(meta.get("schema_version", ""))
    out["meta"] = meta
    set_name = meta.get("set", "keyframes")
    expected = SET_MEMBERS.get(set_name)
    if expected is None:
        raise DataError(f"unknown shard set {set_name!r}", record=meta.get("token"), field="set")
    missing = [m for m in expected if m not in by_name]
    if missing:
        raise DataError("shard sample misses members", detail=", ".join(missing), record=meta.get("token"))
    out["images"] = {cam: by_name[m] for cam, m in zip(CAMERAS, CAMERA_MEMBERS)}
    for m in expected:
        stem, ext = m.split(".")
        if ext == "npz":
            out[stem] = load_npz(by_name[m])
        elif ext == "json" and stem != "meta":
            out[stem] = json.loads(by_name[m])
    return out


def frame_points(lidar: Mapping[str, np.ndarray], slot: int) -> np.ndarray:
    """The (M, 3) float32 points of frame slot `slot` (0..3; hold-last slots share their source)."""
    f = int(lidar["frame_of_slot"][slot])
    a, b = int(lidar["offsets"][f]), int(lidar["offsets"][f + 1])
    return lidar["xyz"][a:b]


def rays_from_points(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(directions (M,3) unit, depths (M,)) of rays from the sensor origin: depth = |p|, dir = p / depth."""
    depth = np.linalg.norm(xyz.astype(np.float64), axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        direction = np.where(depth[:, None] > 0, xyz / depth[:, None], 0.0)
    return direction, depth
