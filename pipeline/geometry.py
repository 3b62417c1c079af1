"""Pure numpy geometry: rigid transforms, quaternions, LiDAR filters, rays, calibration, planning.

No I/O. Conventions:
- Quaternions are (w, x, y, z), unit norm, active rotations (nuScenes / pyquaternion convention).
- A 4x4 homogeneous matrix named `<target>_from_<source>` maps points expressed in `source`
  coordinates into `target` coordinates: `p_target = T @ p_source`. Compose left to right:
  `global_from_lidar = global_from_ego @ ego_from_lidar`.
- Points are (N, 3) arrays (rows); `apply(T, pts)` returns (N, 3).
- Yaw is the heading of the rotated x axis in the x-y plane, radians in (-pi, pi]
  (devkit `quaternion_yaw`).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

ArrayLike = Sequence[float] | np.ndarray


# ---------------------------------------------------------------- quaternions / rotations
def rotation_from_quaternion(q: ArrayLike) -> np.ndarray:
    """(4,) quaternion (w, x, y, z) -> (3, 3) rotation matrix. The quaternion is normalised first."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(np.asarray(q, dtype=np.float64))
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quaternion_from_rotation(r: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix -> (4,) unit quaternion (w, x, y, z) with w >= 0."""
    r = np.asarray(r, dtype=np.float64)
    m = np.array([
        [r[0, 0] - r[1, 1] - r[2, 2], 0, 0, 0],
        [r[0, 1] + r[1, 0], r[1, 1] - r[0, 0] - r[2, 2], 0, 0],
        [r[0, 2] + r[2, 0], r[1, 2] + r[2, 1], r[2, 2] - r[0, 0] - r[1, 1], 0],
        [r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1], r[0, 0] + r[1, 1] + r[2, 2]],
    ]) / 3.0
    vals, vecs = np.linalg.eigh(m)           # symmetric (lower triangle used)
    x, y, z, w = vecs[:, np.argmax(vals)]
    q = np.array([w, x, y, z])
    return q if q[0] >= 0 else -q


def yaw_from_rotation(r: np.ndarray) -> float:
    """(3, 3) rotation -> yaw (rad, (-pi, pi]): angle of the rotated x axis in the x-y plane."""
    r = np.asarray(r, dtype=np.float64)
    return float(np.arctan2(r[1, 0], r[0, 0]))


def yaw_from_quaternion(q: ArrayLike) -> float:
    """(4,) quaternion (w, x, y, z) -> yaw (rad), as devkit `quaternion_yaw`."""
    return yaw_from_rotation(rotation_from_quaternion(q))


def yaw_degrees_0_360(q: ArrayLike) -> float:
    """BEVFormer's `patch_angle`: quaternion yaw in degrees mapped into [0, 360)."""
    deg = yaw_from_quaternion(q) / np.pi * 180.0
    return deg + 360.0 if deg < 0 else deg


def rotation_from_yaw(yaw: float) -> np.ndarray:
    """Yaw (rad) -> (3, 3) rotation about +z."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ---------------------------------------------------------------- rigid transforms
def transform_from_pose(translation: ArrayLike, rotation: ArrayLike) -> np.ndarray:
    """A nuScenes pose (translation (3,) m, rotation quaternion (4,) w,x,y,z) -> (4, 4).

    For a calibrated_sensor record this is `ego_from_sensor`; for an ego_pose record
    `global_from_ego` (devkit `transform_matrix(t, Quaternion(q), inverse=False)`).
    """
    t = np.eye(4)
    t[:3, :3] = rotation_from_quaternion(rotation)
    t[:3, 3] = np.asarray(translation, dtype=np.float64)
    return t


def pose_from_transform(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(4, 4) rigid -> (translation (3,), quaternion (4,) w,x,y,z with w >= 0)."""
    return np.asarray(t[:3, 3], dtype=np.float64).copy(), quaternion_from_rotation(t[:3, :3])


def invert(t: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4): `b_from_a` -> `a_from_b` (exact for rotation blocks)."""
    t = np.asarray(t, dtype=np.float64)
    out = np.eye(4)
    r = t[:3, :3]
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ t[:3, 3]
    return out


def compose(*transforms: np.ndarray) -> np.ndarray:
    """Left-to-right product: compose(a_from_b, b_from_c, c_from_d) = a_from_d."""
    out = np.eye(4)
    for t in transforms:
        out = out @ np.asarray(t, dtype=np.float64)
    return out


def apply(t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map (N, 3) points from t's source frame into its target frame; returns (N, 3), dtype of input
    for float32 input (computed in float64)."""
    p = np.asarray(points)
    t = np.asarray(t, dtype=np.float64)
    out = p.astype(np.float64) @ t[:3, :3].T + t[:3, 3]
    return out.astype(p.dtype) if p.dtype == np.float32 else out


def a_from_b_via_global(global_from_a: np.ndarray, global_from_b: np.ndarray) -> np.ndarray:
    """`a_from_b = inv(global_from_a) @ global_from_b` (frames at different times, through global)."""
    return invert(global_from_a) @ np.asarray(global_from_b, dtype=np.float64)


# ---------------------------------------------------------------- LiDAR filters and rays
def _bounds(p: np.ndarray, values: Sequence[float]) -> list:
    """Thresholds in the points' dtype (float32 points compare as float32, like the reference code)."""
    dt = p.dtype if p.dtype in (np.float32, np.float64) else np.dtype(np.float64)
    return [dt.type(v) for v in values]


def roi_mask(xyz: np.ndarray, roi: Sequence[float], strict: bool = True) -> np.ndarray:
    """(N, 3) -> (N,) bool: inside roi = (xmin, ymin, zmin, xmax, ymax, zmax); strict bounds by default."""
    p = np.asarray(xyz)
    lo, hi = _bounds(p, roi[:3]), _bounds(p, roi[3:])
    keep = np.ones(len(p), dtype=bool)
    for i in range(3):
        col = p[:, i]
        if strict:
            keep &= (col > lo[i]) & (col < hi[i])
        else:
            keep &= (col >= lo[i]) & (col <= hi[i])
    return keep


def ego_mask(xyz: np.ndarray, box: Sequence[float]) -> np.ndarray:
    """(N, 3) -> (N,) bool, True for points ON the ego body: xmin <= x <= xmax and ymin <= y <= ymax
    (box = (xmin, ymin, xmax, ymax), inclusive, no z test; LiDAR frame: x lateral, y forward)."""
    p = np.asarray(xyz)
    x0, y0, x1, y1 = _bounds(p, box)
    x, y = p[:, 0], p[:, 1]
    return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)


def range_mask(xyz: np.ndarray, max_range: float | None) -> np.ndarray:
    """(N, 3) -> (N,) bool: |p| <= max_range (all True when max_range is None)."""
    p = np.asarray(xyz)
    if max_range is None:
        return np.ones(len(p), dtype=bool)
    p64 = p.astype(np.float64)
    return np.einsum("ij,ij->i", p64, p64) <= float(max_range) ** 2


def target_mask(xyz: np.ndarray, roi: Sequence[float], ego_box: Sequence[float],
                max_range: float | None = None) -> np.ndarray:
    """The HERMES ray-target filter on (N, 3) own-frame LiDAR points: strict ROI, not ego body, range cap."""
    keep = roi_mask(xyz, roi) & ~ego_mask(xyz, ego_box)
    if max_range is not None:
        keep &= range_mask(xyz, max_range)
    return keep


def rays_from_points(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 3) points in a sensor frame -> (origin (3,) zeros, direction (N, 3) unit, depth (N,) m).

    Exactly invertible: `points_from_rays(origin, direction, depth) == xyz` up to float rounding.
    Computed in float64 (points at the origin get depth 0 and direction (0, 0, 0)).
    """
    p = np.asarray(xyz, dtype=np.float64)
    depth = np.sqrt(np.einsum("ij,ij->i", p, p))
    safe = np.where(depth > 0, depth, 1.0)
    return np.zeros(3), p / safe[:, None], depth


def points_from_rays(origin: np.ndarray, direction: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """origin (3,) + depth (N,) * direction (N, 3) -> points (N, 3) float64."""
    return np.asarray(origin, dtype=np.float64) + np.asarray(depth, dtype=np.float64)[:, None] * direction


# ---------------------------------------------------------------- camera calibration
def pad4(k: np.ndarray) -> np.ndarray:
    """(3, 3) intrinsic -> (4, 4) with K in the top-left block and 1 at [3, 3]."""
    out = np.eye(4)
    out[:3, :3] = np.asarray(k, dtype=np.float64)
    return out


def cam_from_lidar(global_from_ego_lidar: np.ndarray, ego_from_lidar: np.ndarray,
                   global_from_ego_cam: np.ndarray, ego_from_cam: np.ndarray) -> np.ndarray:
    """mmdet3d/BEVFormer `lidar2cam` (4, 4): LiDAR -> ego(t_lidar) -> global -> ego(t_cam) -> camera."""
    global_from_lidar = compose(global_from_ego_lidar, ego_from_lidar)
    global_from_cam = compose(global_from_ego_cam, ego_from_cam)
    return invert(global_from_cam) @ global_from_lidar


def img_from_lidar(intrinsic: np.ndarray, cam_from_lidar_t: np.ndarray) -> np.ndarray:
    """`lidar2img = pad4(K) @ lidar2cam` (4, 4)."""
    return pad4(intrinsic) @ np.asarray(cam_from_lidar_t, dtype=np.float64)


# ---------------------------------------------------------------- planning
def xy_yaw_in_frame(frame_from_global: np.ndarray, global_from_targets: Sequence[np.ndarray]) -> np.ndarray:
    """Poses `global_from_ego_k` (K of (4, 4)) -> (K, 3) (x, y, yaw) in the frame `frame_from_global`."""
    out = np.zeros((len(global_from_targets), 3))
    for i, g in enumerate(global_from_targets):
        rel = np.asarray(frame_from_global) @ np.asarray(g, dtype=np.float64)
        out[i] = (rel[0, 3], rel[1, 3], yaw_from_rotation(rel[:3, :3]))
    return out


def command_from_waypoints(waypoints: np.ndarray, mask: np.ndarray, threshold: float = 2.0) -> int:
    """0 LEFT if the last valid y >= threshold, 1 RIGHT if <= -threshold, else 2 FORWARD (also when
    no waypoint is valid). `waypoints` (K, 3) x, y, yaw in the current ego frame (x fwd, y left)."""
    valid = np.flatnonzero(np.asarray(mask, dtype=bool))
    if valid.size == 0:
        return 2
    y = float(np.asarray(waypoints)[valid[-1], 1])
    if y >= threshold:
        return 0
    if y <= -threshold:
        return 1
    return 2
