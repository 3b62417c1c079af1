"""Arrow schemas of the index tables (the contract in schemas/index_*.json) and their writer."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.files import atomic_path

INDEX_SCHEMA_VERSION = "1.0.0"

_F64 = pa.float64()
_VEC = pa.list_(_F64)
_POSE = [
    ("sensor2ego_translation", _VEC), ("sensor2ego_rotation", _VEC),
    ("ego2global_translation", _VEC), ("ego2global_rotation", _VEC),
]
LIDAR_STRUCT = pa.struct([("sd_token", pa.string()), ("path", pa.string()), ("timestamp", pa.int64()),
                          ("size", pa.int64()), *_POSE])
CAM_STRUCT = pa.struct([("channel", pa.string()), ("sd_token", pa.string()), ("path", pa.string()),
                        ("timestamp", pa.int64()), ("size", pa.int64()), ("width", pa.int32()),
                        ("height", pa.int32()), ("intrinsic", _VEC), *_POSE])
CAN_STRUCT = pa.struct([("utime", pa.int64()), ("pos", _VEC), ("orientation", _VEC), ("vel", _VEC),
                        ("accel", _VEC), ("rotation_rate", _VEC)])

KEYFRAMES = pa.schema([
    ("sample_token", pa.string()), ("scene_token", pa.string()), ("scene_name", pa.string()),
    ("log_token", pa.string()), ("location", pa.string()), ("timestamp", pa.int64()),
    ("prev", pa.string()), ("next", pa.string()), ("frame_idx", pa.int32()), ("partition", pa.string()),
    ("lidar", LIDAR_STRUCT), ("cams", pa.list_(CAM_STRUCT)), ("lidar_sweeps", pa.list_(LIDAR_STRUCT)),
    ("can_available", pa.bool_()), ("can_after", CAN_STRUCT), ("can_at_or_before", CAN_STRUCT),
])
SWEEPS = pa.schema([
    ("sd_token", pa.string()), ("sample_token", pa.string()), ("scene_name", pa.string()),
    ("partition", pa.string()), ("channel", pa.string()), ("timestamp", pa.int64()),
    ("is_key_frame", pa.bool_()), ("path", pa.string()), ("size", pa.int64()), ("width", pa.int32()),
    ("height", pa.int32()), ("intrinsic", _VEC), *_POSE,
])
SCENES = pa.schema([
    ("scene_token", pa.string()), ("scene_name", pa.string()), ("partition", pa.string()),
    ("nbr_samples", pa.int32()), ("n_keyframes", pa.int32()), ("can_available", pa.bool_()),
    ("can_reason", pa.string()),
])
SAMPLES_ALL = pa.schema([("sample_token", pa.string()), ("scene_name", pa.string()), ("in_split", pa.bool_())])

TABLES: dict[str, pa.Schema] = {
    "keyframes": KEYFRAMES, "sweeps": SWEEPS, "scenes": SCENES, "samples_all": SAMPLES_ALL,
}


def schema_to_json(schema: pa.Schema, name: str) -> dict[str, Any]:
    """The versioned JSON form of an Arrow schema (what schemas/index_<name>.json holds)."""
    return {
        "name": f"index_{name}", "version": INDEX_SCHEMA_VERSION, "format": "parquet",
        "columns": [{"name": f.name, "type": str(f.type), "nullable": f.nullable} for f in schema],
    }


def write_table(rows: list[dict[str, Any]], schema: pa.Schema, path: Path) -> None:
    """Write rows as Parquet atomically (deterministic: no timestamps in the file metadata)."""
    table = pa.Table.from_pylist(rows, schema=schema)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd", write_statistics=False)
