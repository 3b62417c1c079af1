"""Reading and validating LIDAR_TOP `.pcd.bin` blobs, and the compact point encoding.

A `.pcd.bin` is float32 little-endian, 5 columns (x, y, z, intensity, ring) in the sensor frame,
20 bytes per point. Bad blobs raise `DataError` naming the file and the sample_data token:
missing file, zero bytes, size not a multiple of 20, non-finite values, |coordinate| above
`max_abs_coord`, intensity / ring not integer-valued in 0..255 (they are stored as uint8).

Stored form (lossless for what the model uses): xyz float32 (12 bytes) + intensity uint8 +
ring uint8 = `POINT_BYTES` = 14 bytes per point.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path

import numpy as np

from pipeline.constants import PCD_POINT_BYTES
from pipeline.errors import DataError

log = logging.getLogger(__name__)

POINT_BYTES = 14   # xyz float32 x3 + intensity uint8 + ring uint8


@dataclasses.dataclass(frozen=True)
class Points:
    """One LiDAR frame: xyz (N, 3) float32, intensity (N,) uint8, ring (N,) uint8."""

    xyz: np.ndarray
    intensity: np.ndarray
    ring: np.ndarray

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    def select(self, keep: np.ndarray) -> "Points":
        return Points(self.xyz[keep], self.intensity[keep], self.ring[keep])

    @staticmethod
    def concat(parts: list["Points"]) -> "Points":
        if not parts:
            return Points(np.zeros((0, 3), np.float32), np.zeros(0, np.uint8), np.zeros(0, np.uint8))
        return Points(np.concatenate([p.xyz for p in parts]), np.concatenate([p.intensity for p in parts]),
                      np.concatenate([p.ring for p in parts]))


def read_pcd_bin(path: Path | str, *, sd_token: str | None = None, max_abs_coord: float = 1000.0) -> np.ndarray:
    """Read and validate a `.pcd.bin` -> (N, 5) float32 (x, y, z, intensity, ring)."""
    path = Path(path)

    def fail(reason: str, detail: str = "") -> DataError:
        return DataError(reason, file=path, table="sample_data", record=sd_token, field="filename",
                         detail=detail)

    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size == 0:
                raise fail("lidar file empty", "0 bytes")
            if size % PCD_POINT_BYTES:
                raise fail("lidar file truncated",
                           f"{size} bytes is not a multiple of {PCD_POINT_BYTES} (5 x float32 per point)")
            pts = np.empty((size // PCD_POINT_BYTES, 5), dtype="<f4")   # read straight into the array
            got = f.readinto(memoryview(pts.reshape(-1).view(np.uint8)))
    except FileNotFoundError:
        raise fail("lidar file missing") from None
    except IsADirectoryError:
        raise fail("lidar path is a directory") from None
    if got != size:
        raise fail("lidar file truncated", f"read {got} of {size} bytes")
    validate_points(pts, fail, max_abs_coord)
    return pts.astype(np.float32, copy=False)


def validate_points(pts: np.ndarray, fail, max_abs_coord: float) -> None:
    """Raise `fail(reason, detail)` for non-finite, absurd or non-uint8 feature values."""
    finite = np.isfinite(pts)
    if not finite.all():
        bad = int((~finite.all(axis=1)).sum())
        raise fail("lidar non-finite values", f"{bad} of {len(pts)} points have NaN/inf")
    # |every value| bounds |every coordinate|: the strided xyz-only reduction runs only when it could fail
    bound = max(float(pts.max(initial=0.0)), -float(pts.min(initial=0.0)))
    big = np.abs(pts[:, :3]).max(initial=0.0) if bound > max_abs_coord else bound
    if big > max_abs_coord:
        raise fail("lidar absurd coordinates", f"|coordinate| {big:.6g} m > max_abs_coord {max_abs_coord:g}")
    for col, name in ((3, "intensity"), (4, "ring")):
        v = pts[:, col]
        if v.size and (v.min() < 0 or v.max() > 255 or not np.array_equal(v, np.round(v))):
            raise fail(f"lidar {name} not uint8", f"{name} must be integers in 0..255")


def points_from_array(pts: np.ndarray) -> Points:
    """(N, 5) float32 validated array -> compact `Points`."""
    return Points(np.ascontiguousarray(pts[:, :3], dtype=np.float32),
                  pts[:, 3].astype(np.uint8), pts[:, 4].astype(np.uint8))


def load_points(path: Path | str, *, sd_token: str | None = None, max_abs_coord: float = 1000.0) -> Points:
    """`read_pcd_bin` + `points_from_array`."""
    return points_from_array(read_pcd_bin(path, sd_token=sd_token, max_abs_coord=max_abs_coord))
