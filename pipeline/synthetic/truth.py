"""Ground truth of a synthetic world (`out/truth/`), for tests that check the pipeline independently.

Files (JSON, no pickle): `world.json` (per scene: ego trajectory parameters, boxes with size, colour and
trajectory, time range, CAN availability) and `lidar.json` (per LiDAR file: point count and the count
of ego-body returns, which are the LAST rows of the .pcd.bin).

    truth = load_truth(out)
    trans, quat_wxyz = truth.ego_pose(t_us)
    d = truth.surface_distance(points_global, t_us)   # distance to ground or the nearest box at t_us
    ids = truth.box_id_at(points_global, t_us)         # Box.id, or -1 (ground / nothing)
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.files import atomic_write_json
from pipeline.synthetic.world import HIT_GROUND, HIT_NONE, Box, SceneWorld

#: Slack (microseconds) around a scene's first/last keyframe when finding the scene of a timestamp.
SCENE_SLACK_US = 2_000_000


def write_truth(truth_dir: Path, world: dict[str, Any], lidar: dict[str, dict[str, int]]) -> Path:
    atomic_write_json(truth_dir / "world.json", world)
    atomic_write_json(truth_dir / "lidar.json", lidar)
    return truth_dir


@dataclasses.dataclass(frozen=True)
class SceneTruth:
    world: SceneWorld
    token: str
    t_start_us: int
    t_end_us: int
    can_available: bool
    can_start_us: int | None
    log: str

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SceneTruth":
        return cls(world=SceneWorld.from_dict(d), token=d["token"], t_start_us=int(d["t_start_us"]),
                   t_end_us=int(d["t_end_us"]), can_available=bool(d["can_available"]),
                   can_start_us=d["can_start_us"], log=d["log"])


class Truth:
    """The analytic world of every scene, queried by timestamp (scenes never overlap in time)."""

    def __init__(self, meta: dict[str, Any], lidar: dict[str, dict[str, int]]) -> None:
        self.meta = meta
        self.scenes = [SceneTruth.from_dict(s) for s in meta["scenes"]]
        self.lidar = lidar
        self._boxes = {b.id: (s, b) for s in self.scenes for b in s.world.boxes}

    @property
    def no_can_scenes(self) -> list[str]:
        return list(self.meta["no_can_scenes"])

    def scene(self, name: str) -> SceneTruth:
        for s in self.scenes:
            if s.world.name == name:
                return s
        raise KeyError(name)

    def scene_at(self, t_us: int) -> SceneTruth:
        for s in self.scenes:
            if s.t_start_us - SCENE_SLACK_US <= t_us <= s.t_end_us + SCENE_SLACK_US:
                return s
        raise KeyError(f"no synthetic scene at t={t_us}")

    def ego_pose(self, t_us: int) -> tuple[np.ndarray, np.ndarray]:
        """ego2global at `t_us`: translation (3,), quaternion (4,) (w, x, y, z)."""
        trans, quats = self.scene_at(t_us).world.ego.poses(np.array([t_us]))
        return trans[0], quats[0]

    def surface_distance(self, points_global: np.ndarray, t_us: int) -> np.ndarray:
        """(N,) distance of each global point to the nearest surface (ground or a box) at `t_us`."""
        return self.scene_at(t_us).world.surface_distance(points_global, t_us)[0]

    def box_id_at(self, points_global: np.ndarray, t_us: int, tol: float = 0.01) -> np.ndarray:
        """(N,) id of the box whose surface is nearest and within `tol` m, else -1 (ground or nothing)."""
        scene = self.scene_at(t_us).world
        dist, code = scene.surface_distance(points_global, t_us)
        ids = np.array([b.id for b in scene.boxes] + [-1], dtype=np.int64)
        out = np.where(code >= 0, ids[np.where(code >= 0, code, len(scene.boxes))], -1)
        return np.where(dist <= tol, out, -1)

    def cast(self, origin: np.ndarray, dirs: np.ndarray, t_us: int) -> tuple[np.ndarray, np.ndarray]:
        """First hit of unit rays from `origin` at `t_us`: (distance (N,), box id or -1 ground / -2 nothing)."""
        scene = self.scene_at(t_us).world
        dist, code = scene.cast(origin, dirs, t_us)
        ids = np.array([b.id for b in scene.boxes] + [HIT_GROUND, HIT_NONE], dtype=np.int64)
        idx = np.where(code >= 0, code, np.where(code == HIT_GROUND, len(scene.boxes), len(scene.boxes) + 1))
        return dist, ids[idx]

    def box(self, box_id: int) -> Box:
        return self._boxes[box_id][1]

    def colour_of(self, box_id: int) -> tuple[int, int, int]:
        """RGB of a box, or of the ground (-1) / sky (-2)."""
        if box_id == HIT_GROUND:
            return tuple(self.meta["ground_rgb"])
        if box_id == HIT_NONE:
            return tuple(self.meta["sky_rgb"])
        return self.box(box_id).colour

    def ego_returns(self, lidar_filename: str) -> int:
        """How many of the LAST points of that .pcd.bin are ego-body returns."""
        return int(self.lidar[lidar_filename]["n_ego"])


def load_truth(out: Path | str) -> Truth:
    """Load `out/truth/` (or a truth folder itself)."""
    out = Path(out)
    truth_dir = out if (out / "world.json").exists() else out / "truth"
    meta = json.loads((truth_dir / "world.json").read_text())
    lidar = json.loads((truth_dir / "lidar.json").read_text())
    return Truth(meta, lidar)
