"""LIDAR_TOP sweeps by casting the sensor's rays against the analytic world.

32 rings (HDL-32E elevations -30.67..+10.67 deg), firing columns of 32 rays, x lateral (right),
y forward in the sensor frame. Each return is stored as float32 x, y, z, intensity (0-255, integer
valued), ring (0-31). Returns from the ego body (inside the ego-removal box, within ~1 m of the
sensor) are appended LAST; their count is recorded in the truth.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from pipeline.synthetic.world import HIT_GROUND, HIT_NONE, SceneWorld

N_RINGS = 32
ELEVATIONS_DEG = -30.67 + np.arange(N_RINGS) * (41.34 / (N_RINGS - 1))
MAX_RANGE = 100.0
#: Ground hits per firing column, roughly (rings aimed below the horizon within range).
_HITS_PER_COLUMN = 23.5


@dataclasses.dataclass(frozen=True)
class Sweep:
    points: np.ndarray  # (N, 5) float32
    n_ego: int
    box_hits: dict[int, int]  # box index in the scene -> returns


def columns_for(points: int) -> int:
    """Firing columns per revolution that give about `points` returns."""
    return max(16, int(round(points / _HITS_PER_COLUMN)))


def ray_directions(n_columns: int, az0: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit ray directions (n_columns*32, 3) in the sensor frame, column-major, and their ring ids."""
    az = az0 + np.arange(n_columns) * (2 * math.pi / n_columns)
    el = np.radians(ELEVATIONS_DEG)
    a, e = np.meshgrid(az, el, indexing="ij")
    dirs = np.stack([np.cos(e) * np.sin(a), np.cos(e) * np.cos(a), np.sin(e)], axis=-1).reshape(-1, 3)
    rings = np.broadcast_to(np.arange(N_RINGS), (n_columns, N_RINGS)).reshape(-1)
    return dirs, rings


def ego_body_returns(rng: np.random.Generator, n: int) -> np.ndarray:
    """`n` returns off the roof/mirrors, in the sensor frame, inside -0.8<=x<=0.8, -1.5<=y<=2.5."""
    x = rng.uniform(-0.7, 0.7, n)
    y = rng.uniform(-0.9, 0.9, n)
    z = rng.uniform(-0.45, -0.25, n)
    ring = np.clip(np.round((np.degrees(np.arctan2(z, np.hypot(x, y))) - ELEVATIONS_DEG[0]) / (41.34 / 31)), 0, 31)
    intensity = rng.integers(0, 256, n).astype(np.float64)
    return np.stack([x, y, z, intensity, ring], axis=1)


def cast_sweep(world: SceneWorld, sensor2global: tuple[np.ndarray, np.ndarray], t_us: int,
               rng: np.random.Generator, n_columns: int, n_ego: int) -> Sweep:
    """One sweep at `t_us`: sensor2global = (R (3,3), t (3,)), the tables' own calibration and pose."""
    rot, trans = sensor2global
    dirs, rings = ray_directions(n_columns, float(rng.uniform(0, 2 * math.pi / n_columns)))
    dist, code = world.cast(trans, dirs @ rot.T, t_us, MAX_RANGE)
    hit = code != HIT_NONE
    pts = dirs[hit] * dist[hit, None]
    intensity = _intensity(rng, world, code[hit])
    cols = np.concatenate([pts, intensity[:, None], rings[hit, None].astype(np.float64)], axis=1)
    body = ego_body_returns(rng, n_ego)
    boxes, counts = np.unique(code[hit & (code >= 0)], return_counts=True)
    return Sweep(points=np.concatenate([cols, body]).astype(np.float32), n_ego=n_ego,
                 box_hits={int(b): int(c) for b, c in zip(boxes, counts)})


def _intensity(rng: np.random.Generator, world: SceneWorld, code: np.ndarray) -> np.ndarray:
    base = np.array([b.intensity for b in world.boxes] + [12.0], dtype=np.float64)
    idx = np.where(code == HIT_GROUND, len(world.boxes), code)
    return np.clip(np.round(base[idx] + rng.normal(0, 4, len(code))), 0, 255)
