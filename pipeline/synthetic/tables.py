"""The 13 nuScenes tables of the synthetic world: tokens, fixed tables, calibration, streaming JSON.

Field names and types follow the real v1.0 tables. Calibration values are hard-coded, rounded from the
real nuScenes rig (n015), with a small per-scene jitter; intrinsics are scaled to the image size.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from pyquaternion import Quaternion

from pipeline.files import atomic_path

#: channel -> (translation, rotation wxyz, (fx, cx, cy) at 1600x900 or None).
RIG: dict[str, tuple[tuple[float, float, float], tuple[float, float, float, float], tuple[float, float, float] | None]] = {
    "LIDAR_TOP": ((0.943713, 0.0, 1.84023), (0.7077955, -0.0064922, 0.0106462, -0.7063073), None),
    "CAM_FRONT": ((1.70079, 0.01595, 1.51096), (0.4998015, -0.5030316, 0.4997798, -0.4973708),
                  (1266.417, 816.267, 491.507)),
    "CAM_FRONT_RIGHT": ((1.55085, -0.49340, 1.49575), (0.2060348, -0.2026941, 0.6824508, -0.6713611),
                        (1260.847, 807.968, 495.334)),
    "CAM_FRONT_LEFT": ((1.52388, 0.49463, 1.50933), (0.6757265, -0.6736267, 0.2121402, -0.2112283),
                       (1272.598, 826.615, 479.752)),
    "CAM_BACK": ((0.02833, 0.00345, 1.57910), (0.5037873, -0.4974025, -0.4941850, 0.5045496),
                 (809.221, 829.220, 481.778)),
    "CAM_BACK_LEFT": ((1.03569, 0.48480, 1.59097), (0.6924186, -0.7031619, -0.1164834, 0.1120332),
                      (1256.741, 792.113, 492.776)),
    "CAM_BACK_RIGHT": ((1.01488, -0.48057, 1.56240), (0.1228098, -0.1324008, -0.7004306, 0.6904960),
                       (1259.514, 807.253, 501.196)),
}
#: Camera trigger time relative to the LiDAR keyframe timestamp (microseconds), as in the real rig
#: (CAM_FRONT_LEFT pulled in from -43 ms so every keyframe camera is the nearest frame at 12 Hz).
CAM_OFFSETS_US: dict[str, int] = {
    "CAM_FRONT": -35491, "CAM_FRONT_RIGHT": -27612, "CAM_BACK_RIGHT": -20058, "CAM_BACK": -10426,
    "CAM_BACK_LEFT": -528, "CAM_FRONT_LEFT": -39107,
}
SENSORS: tuple[tuple[str, str], ...] = (
    ("CAM_FRONT", "camera"), ("CAM_BACK", "camera"), ("CAM_BACK_LEFT", "camera"), ("CAM_FRONT_LEFT", "camera"),
    ("CAM_FRONT_RIGHT", "camera"), ("CAM_BACK_RIGHT", "camera"), ("LIDAR_TOP", "lidar"),
    ("RADAR_FRONT", "radar"), ("RADAR_FRONT_RIGHT", "radar"), ("RADAR_FRONT_LEFT", "radar"),
    ("RADAR_BACK_LEFT", "radar"), ("RADAR_BACK_RIGHT", "radar"),
)
CATEGORIES: tuple[tuple[str, str], ...] = (
    ("human.pedestrian.adult", "Adult subcategory."), ("human.pedestrian.child", "Child subcategory."),
    ("human.pedestrian.wheelchair", "Wheelchairs."), ("human.pedestrian.stroller", "Strollers."),
    ("human.pedestrian.personal_mobility", "A small electric or self-propelled vehicle."),
    ("human.pedestrian.police_officer", "Police officer."),
    ("human.pedestrian.construction_worker", "Construction worker"),
    ("animal", "All animals, e.g. cats, rats, dogs, deer, birds."),
    ("vehicle.car", "Vehicle designed primarily for personal use."),
    ("vehicle.motorcycle", "Gasoline or electric powered 2-wheeled vehicle."),
    ("vehicle.bicycle", "Human or electric powered 2-wheeled vehicle."),
    ("vehicle.bus.bendy", "Bendy bus subcategory."), ("vehicle.bus.rigid", "Rigid bus subcategory."),
    ("vehicle.truck", "Vehicles primarily designed to haul cargo."),
    ("vehicle.construction", "Vehicles primarily designed for construction."),
    ("vehicle.emergency.ambulance", "All types of ambulances."),
    ("vehicle.emergency.police", "All types of police vehicles."),
    ("vehicle.trailer", "Any vehicle trailer, both for trucks, cars and bikes."),
    ("movable_object.barrier", "Temporary road barrier."), ("movable_object.trafficcone", "All types of traffic cone."),
    ("movable_object.pushable_pullable", "Objects that a pedestrian may push or pull."),
    ("movable_object.debris", "Movable object that is left on the driveable surface."),
    ("static_object.bicycle_rack", "Area or device intended to park or secure the bicycles in a row."),
)
ATTRIBUTES: tuple[tuple[str, str], ...] = (
    ("vehicle.moving", "Vehicle is moving."), ("vehicle.stopped", "Vehicle is currently stationary."),
    ("vehicle.parked", "Vehicle is stationary (usually for longer duration) with no immediate intent to move."),
    ("cycle.with_rider", "There is a rider on the bicycle or motorcycle."),
    ("cycle.without_rider", "There is NO rider on the bicycle or motorcycle."),
    ("pedestrian.sitting_lying_down", "The human is sitting or lying down."),
    ("pedestrian.standing", "The human is standing."), ("pedestrian.moving", "The human is moving."),
)
VISIBILITY: tuple[tuple[str, str], ...] = (("1", "v0-40"), ("2", "v40-60"), ("3", "v60-80"), ("4", "v80-100"))
LOCATIONS: tuple[tuple[str, str, str], ...] = (
    ("singapore-onenorth", "n015", "+0800"), ("boston-seaport", "n008", "-0400"),
    ("singapore-queenstown", "n015", "+0800"), ("singapore-hollandvillage", "n015", "+0800"),
)


def token(*parts: Any) -> str:
    """32 hex chars from a hash of the parts (seed included by the caller where it matters)."""
    return hashlib.sha256("|".join(str(p) for p in parts).encode()).hexdigest()[:32]


def fixed_tables() -> dict[str, list[dict[str, Any]]]:
    """category, attribute, visibility, sensor: the same for every world (stable tokens)."""
    return {
        "category": [{"token": token("category", n), "name": n, "description": d} for n, d in CATEGORIES],
        "attribute": [{"token": token("attribute", n), "name": n, "description": d} for n, d in ATTRIBUTES],
        "visibility": [{"description": f"visibility of whole object is between {lv[1:].replace('-', ' and ')}%",
                        "token": t, "level": lv} for t, lv in VISIBILITY],
        "sensor": [{"token": token("sensor", c), "channel": c, "modality": m} for c, m in SENSORS],
    }


def intrinsic(fx: float, cx: float, cy: float, image_size: tuple[int, int]) -> list[list[float]]:
    sx, sy = image_size[0] / 1600.0, image_size[1] / 900.0
    return [[fx * sx, 0.0, cx * sx], [0.0, fx * sy, cy * sy], [0.0, 0.0, 1.0]]


def calibration(rng: np.random.Generator, image_size: tuple[int, int], seed: int,
                scene: str) -> list[dict[str, Any]]:
    """One calibrated_sensor record per channel for a scene, jittered (~0.3 deg, ~5 mm) around the rig."""
    out = []
    for channel, (t, q, k) in RIG.items():
        axis = rng.normal(size=3)
        jitter = Quaternion(axis=axis / np.linalg.norm(axis), angle=math.radians(float(rng.uniform(0, 0.3))))
        rot = (jitter * Quaternion(*q)).normalised
        trans = [float(v) for v in np.asarray(t) + rng.normal(0, 0.005, size=3)]
        out.append({"token": token(seed, "calibrated_sensor", scene, channel),
                    "sensor_token": token("sensor", channel), "translation": trans,
                    "rotation": [float(v) for v in rot.elements],
                    "camera_intrinsic": intrinsic(*k, image_size) if k else []})
    return out


def log_record(seed: int, scene: str, index: int, t0_us: int) -> dict[str, Any]:
    import datetime as dt

    location, vehicle, tz = LOCATIONS[index % len(LOCATIONS)]
    hours = int(tz[:3])
    when = dt.datetime.fromtimestamp(t0_us / 1e6, dt.timezone.utc) + dt.timedelta(hours=hours)
    logfile = f"{vehicle}-{when:%Y-%m-%d-%H-%M-%S}{tz}"
    return {"token": token(seed, "log", scene), "logfile": logfile, "vehicle": vehicle,
            "date_captured": f"{when:%Y-%m-%d}", "location": location}


def map_records(seed: int, logs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    by_loc: dict[str, list[str]] = {}
    for rec in logs:
        by_loc.setdefault(rec["location"], []).append(rec["token"])
    out = []
    for loc, toks in by_loc.items():
        tok = token(seed, "map", loc)
        out.append({"category": "semantic_prior", "token": tok, "filename": f"maps/{tok}.png", "log_tokens": toks})
    return out


def quat_matrix(q: list[float]) -> np.ndarray:
    """Rotation matrix of a (w, x, y, z) quaternion."""
    return Quaternion(q).rotation_matrix


class JsonListWriter:
    """Writes a JSON list one record at a time (bounded memory), atomically on close."""

    def __init__(self, fh: Any) -> None:
        self._fh = fh
        self._n = 0
        fh.write("[\n")

    def write(self, record: dict[str, Any]) -> None:
        self._fh.write((",\n" if self._n else "") + json.dumps(record))
        self._n += 1

    def extend(self, records: list[dict[str, Any]]) -> None:
        for r in records:
            self.write(r)

    def close(self) -> None:
        self._fh.write("\n]\n")

    @property
    def count(self) -> int:
        return self._n


@contextlib.contextmanager
def table_writers(table_dir: Path, names: tuple[str, ...]) -> Iterator[dict[str, JsonListWriter]]:
    """Open a streaming writer per table name; all files appear (atomically) when the block succeeds."""
    with contextlib.ExitStack() as stack:
        writers = {}
        for name in names:
            tmp = stack.enter_context(atomic_path(table_dir / f"{name}.json"))
            fh = stack.enter_context(open(tmp, "w"))
            writers[name] = JsonListWriter(fh)
        yield writers
        for w in writers.values():
            w.close()
