"""The analytic world of a synthetic scene: ground plane z=0, boxes with linear trajectories, the ego path.

Everything is a closed-form function of time (integer microseconds), so the generator (ray casting,
rendering, CAN bus) and the tests (via `pipeline.synthetic.truth`) evaluate the same world exactly.
Built on numpy only (never on `pipeline.geometry`, which is code under test).

Frames: global (x east, y north, z up, ground z=0); ego (x forward, y left, z up, origin on the
ground under the rear axle); box frame (x along the box length, origin at the box centre).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import numpy as np

#: Hit codes of `SceneWorld.cast` besides box indices (>= 0).
HIT_GROUND = -1
HIT_NONE = -2

#: category -> (width, length, height) in metres, attribute when moving, attribute when still.
CATEGORY_PRESETS: dict[str, tuple[tuple[float, float, float], str, str]] = {
    "vehicle.car": ((1.9, 4.5, 1.7), "vehicle.moving", "vehicle.parked"),
    "vehicle.truck": ((2.5, 7.0, 3.0), "vehicle.moving", "vehicle.parked"),
    "vehicle.bicycle": ((0.6, 1.7, 1.3), "cycle.with_rider", "cycle.without_rider"),
    "human.pedestrian.adult": ((0.7, 0.7, 1.75), "pedestrian.moving", "pedestrian.standing"),
    "movable_object.barrier": ((2.4, 0.5, 1.0), "", ""),
    "movable_object.trafficcone": ((0.45, 0.45, 0.8), "", ""),
}
STATIC_CATEGORIES = ("vehicle.car", "vehicle.car", "vehicle.truck", "movable_object.barrier",
                     "movable_object.trafficcone", "vehicle.car", "human.pedestrian.adult")
MOVING_CATEGORIES = ("vehicle.car", "vehicle.car", "human.pedestrian.adult", "vehicle.bicycle")
#: Rough centre of the ego body (from the rear-axle origin) and its radius, for keeping boxes clear.
EGO_CENTRE_X = 1.4
EGO_RADIUS = 2.4
_CORNER_SIGNS = ((1, 1, 1), (1, -1, 1), (1, -1, -1), (1, 1, -1), (-1, 1, 1), (-1, -1, 1), (-1, -1, -1), (-1, 1, -1))


def yaw_quaternion(yaw: float) -> list[float]:
    """(w, x, y, z) of a rotation by `yaw` about +z."""
    return [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]


@dataclasses.dataclass(frozen=True)
class EgoTrajectory:
    """Constant-curvature path with a smooth (cosine) braking profile; closed form in time.

    Speed is `v0` until `t_brake` seconds, then falls as v0*(1+cos(pi*u/brake))/2 to 0 over `brake`
    seconds and stays 0. Heading is yaw0 + kappa * s (s = arc length), so kappa > 0 turns left.
    """

    t_ref_us: int
    x0: float
    y0: float
    yaw0: float
    v0: float
    kappa: float
    t_brake: float = 1e9
    brake: float = 3.0

    def _tau(self, t_us: Any) -> np.ndarray:
        return (np.asarray(t_us, dtype=np.float64) - self.t_ref_us) / 1e6

    def arc(self, t_us: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, v, a_long) at `t_us` (arrays)."""
        tau = self._tau(t_us)
        u = np.clip(tau - self.t_brake, 0.0, self.brake)
        before = tau < self.t_brake
        s_brake = self.v0 * self.t_brake
        s_ramp = s_brake + 0.5 * self.v0 * (u + self.brake / math.pi * np.sin(math.pi * u / self.brake))
        s = np.where(before, self.v0 * tau, s_ramp)
        in_ramp = (~before) & (tau - self.t_brake < self.brake)
        v = np.where(before, self.v0, np.where(in_ramp, 0.5 * self.v0 * (1 + np.cos(math.pi * u / self.brake)), 0.0))
        a = np.where(in_ramp, -0.5 * self.v0 * math.pi / self.brake * np.sin(math.pi * u / self.brake), 0.0)
        return s, v, a

    def at_arc(self, s: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, yaw) at arc length `s`."""
        s = np.asarray(s, dtype=np.float64)
        yaw = self.yaw0 + self.kappa * s
        if abs(self.kappa) < 1e-9:
            return self.x0 + s * math.cos(self.yaw0), self.y0 + s * math.sin(self.yaw0), yaw
        x = self.x0 + (np.sin(yaw) - math.sin(self.yaw0)) / self.kappa
        y = self.y0 - (np.cos(yaw) - math.cos(self.yaw0)) / self.kappa
        return x, y, yaw

    def poses(self, t_us: Any) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised ego2global: translations (N,3) and quaternions (N,4) (w, x, y, z) at `t_us` (N,)."""
        s, _, _ = self.arc(t_us)
        x, y, yaw = self.at_arc(s)
        x, y, yaw = np.atleast_1d(x), np.atleast_1d(y), np.atleast_1d(yaw)
        zeros = np.zeros_like(x)
        return (np.stack([x, y, zeros], axis=1),
                np.stack([np.cos(yaw / 2), zeros, zeros, np.sin(yaw / 2)], axis=1))

    def motions(self, t_us: Any) -> dict[str, np.ndarray]:
        """Vectorised `motion`: (N,3) arrays vel, accel, rotation_rate."""
        _, v, a = self.arc(t_us)
        v, a = np.atleast_1d(v), np.atleast_1d(a)
        zeros = np.zeros_like(v)
        return {"vel": np.stack([v, zeros, zeros], axis=1),
                "accel": np.stack([a, v * v * self.kappa, zeros + 9.81], axis=1),
                "rotation_rate": np.stack([zeros, zeros, v * self.kappa], axis=1)}

    def pose(self, t_us: int) -> tuple[np.ndarray, list[float]]:
        """ego2global at `t_us`: translation (3,) and quaternion (w, x, y, z) (same numbers as `poses`)."""
        trans, quats = self.poses(np.array([t_us]))
        return trans[0], [float(v) for v in quats[0]]

    def motion(self, t_us: int) -> dict[str, list[float]]:
        """Ego-frame velocity, acceleration (gravity included in z, as an IMU) and rotation rate."""
        _, v, a = self.arc(t_us)
        v, a = float(v), float(a)
        return {"vel": [v, 0.0, 0.0], "accel": [a, v * v * self.kappa, 9.81],
                "rotation_rate": [0.0, 0.0, v * self.kappa]}

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "EgoTrajectory":
        return cls(**d)


@dataclasses.dataclass(frozen=True)
class Box:
    """A solid box on the ground moving at constant velocity: centre(t) = c0 + vel * (t - t_ref)."""

    id: int
    category: str
    size: tuple[float, float, float]  # width, length, height (nuScenes order)
    colour: tuple[int, int, int]  # RGB
    intensity: int
    c0: tuple[float, float, float]
    vel: tuple[float, float]
    yaw: float
    t_ref_us: int

    @property
    def moving(self) -> bool:
        return math.hypot(*self.vel) > 0.05

    @property
    def radius(self) -> float:
        return 0.5 * math.hypot(self.size[0], self.size[1])

    def centre(self, t_us: Any) -> np.ndarray:
        tau = (np.asarray(t_us, dtype=np.float64) - self.t_ref_us) / 1e6
        c = np.asarray(self.c0, dtype=np.float64)
        return c + np.stack([self.vel[0] * tau, self.vel[1] * tau, 0.0 * tau], axis=-1)

    def corners(self, t_us: int) -> np.ndarray:
        """(8, 3) global corners at `t_us`."""
        w, l, h = self.size
        signs = np.array(_CORNER_SIGNS, dtype=np.float64)
        sx, sy, sz = signs[:, 0] * l / 2, signs[:, 1] * w / 2, signs[:, 2] * h / 2
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.stack([c * sx - s * sy, s * sx + c * sy, sz], axis=1) + self.centre(t_us)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        for k in ("size", "colour", "c0", "vel"):
            d[k] = list(d[k])
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Box":
        return cls(id=int(d["id"]), category=d["category"], size=tuple(d["size"]), colour=tuple(d["colour"]),
                   intensity=int(d["intensity"]), c0=tuple(d["c0"]), vel=tuple(d["vel"]), yaw=float(d["yaw"]),
                   t_ref_us=int(d["t_ref_us"]))


@dataclasses.dataclass(frozen=True)
class SceneWorld:
    """One scene's world: its ego trajectory and boxes."""

    name: str
    kind: str  # left | right | straight | stop
    ego: EgoTrajectory
    boxes: tuple[Box, ...]

    @functools.cached_property
    def _static_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        t_ref = np.array([b.t_ref_us for b in self.boxes], dtype=np.float64)
        c0 = np.array([b.c0 for b in self.boxes], dtype=np.float64).reshape(-1, 3)
        vel = np.array([[b.vel[0], b.vel[1], 0.0] for b in self.boxes], dtype=np.float64).reshape(-1, 3)
        yaws = np.array([b.yaw for b in self.boxes], dtype=np.float64)
        half = np.array([[b.size[1] / 2, b.size[0] / 2, b.size[2] / 2] for b in self.boxes]).reshape(-1, 3)
        return t_ref, c0, vel, yaws, half

    def box_arrays(self, t_us: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centres (B,3), yaws (B,), half sizes (B,3) as (l/2, w/2, h/2) at `t_us`."""
        t_ref, c0, vel, yaws, half = self._static_arrays
        tau = (float(t_us) - t_ref[:, None]) / 1e6
        return c0 + vel * tau, yaws, half

    def box_corners(self, t_us: int) -> np.ndarray:
        """(B, 8, 3) global corners of every box at `t_us` (same corner order as `Box.corners`)."""
        centres, yaws, half = self.box_arrays(t_us)
        signs = np.array(_CORNER_SIGNS, dtype=np.float64)  # (8, 3)
        local = signs[None, :, :] * half[:, None, :]
        c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
        x = c * local[..., 0] - s * local[..., 1]
        y = s * local[..., 0] + c * local[..., 1]
        return np.stack([x, y, local[..., 2]], axis=-1) + centres[:, None, :]

    def cast(self, origin: np.ndarray, dirs: np.ndarray, t_us: int,
             max_range: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """First hit of rays origin + r * dirs (unit, (N,3)); returns (distance (N,), hit code (N,))."""
        dirs = np.asarray(dirs, dtype=np.float64)
        origin = np.asarray(origin, dtype=np.float64)
        dist = np.full(len(dirs), np.inf)
        code = np.full(len(dirs), HIT_NONE, dtype=np.int64)
        with np.errstate(divide="ignore", invalid="ignore"):
            tg = np.where(dirs[:, 2] < 0, -origin[2] / dirs[:, 2], np.inf)
        down = tg < np.inf
        dist[down], code[down] = tg[down], HIT_GROUND
        if self.boxes:
            centres, yaws, half = self.box_arrays(t_us)
            candidates = _sphere_candidates(origin, dirs, centres, np.linalg.norm(half, axis=1))  # (N, B)
            for b in range(len(self.boxes)):
                rays = np.flatnonzero(candidates[:, b])
                if not len(rays):
                    continue
                tb = _slab_distances(origin, dirs[rays], centres[b:b + 1], yaws[b:b + 1], half[b:b + 1])[0]
                closer = tb < dist[rays]
                dist[rays[closer]], code[rays[closer]] = tb[closer], b
        far = dist > max_range
        dist[far], code[far] = np.inf, HIT_NONE
        return dist, code

    def surface_distance(self, points: np.ndarray, t_us: int) -> tuple[np.ndarray, np.ndarray]:
        """Distance of global points (N,3) to the nearest surface and that surface's code."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        best = np.abs(pts[:, 2])
        code = np.full(len(pts), HIT_GROUND, dtype=np.int64)
        if self.boxes:
            centres, yaws, half = self.box_arrays(t_us)
            d = _box_surface_distances(pts, centres, yaws, half)  # (B, N)
            k = np.argmin(d, axis=0)
            dk = d[k, np.arange(len(pts))]
            closer = dk < best
            best[closer], code[closer] = dk[closer], k[closer]
        return best, code

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "kind": self.kind, "ego": self.ego.to_dict(),
                "boxes": [b.to_dict() for b in self.boxes]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SceneWorld":
        return cls(name=d["name"], kind=d["kind"], ego=EgoTrajectory.from_dict(d["ego"]),
                   boxes=tuple(Box.from_dict(b) for b in d["boxes"]))


def _sphere_candidates(origin: np.ndarray, dirs: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(N, B) rays that may hit each box: they pass within the box's bounding sphere, ahead of the origin."""
    v = centres - origin[None, :]  # (B, 3)
    proj = dirs @ v.T  # (N, B)
    perp2 = np.sum(v * v, axis=1)[None, :] - proj * proj
    r2 = (radii * 1.001 + 1e-6) ** 2
    return (perp2 <= r2[None, :]) & (proj >= -radii[None, :])


def _slab_distances(origin: np.ndarray, dirs: np.ndarray, centres: np.ndarray, yaws: np.ndarray,
                    half: np.ndarray) -> np.ndarray:
    """Entry distance of each ray into each box ((B, N), inf where missed) by the slab test."""
    rel = origin[None, :] - centres  # (B, 3)
    c, s = np.cos(yaws), np.sin(yaws)
    o = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], axis=1)
    cc, ss = c[:, None], s[:, None]
    dx, dy, dz = dirs[None, :, 0], dirs[None, :, 1], dirs[None, :, 2]
    comps = (cc * dx + ss * dy, -ss * dx + cc * dy, np.broadcast_to(dz, (len(yaws), len(dirs))))
    tmin = np.zeros((len(yaws), len(dirs)))
    tmax = np.full((len(yaws), len(dirs)), np.inf)
    for axis, d in enumerate(comps):
        d = np.where(np.abs(d) < 1e-12, 1e-12, d)
        inv = 1.0 / d
        t1 = (-half[:, axis, None] - o[:, axis, None]) * inv
        t2 = (half[:, axis, None] - o[:, axis, None]) * inv
        np.maximum(tmin, np.minimum(t1, t2), out=tmin)
        np.minimum(tmax, np.maximum(t1, t2), out=tmax)
    inside = np.all(np.abs(o) < half, axis=1)[:, None]
    hit = (tmax >= tmin) & (tmin > 0) & ~inside
    return np.where(hit, tmin, np.inf)


def _box_surface_distances(pts: np.ndarray, centres: np.ndarray, yaws: np.ndarray,
                           half: np.ndarray) -> np.ndarray:
    """Unsigned distance of each point to each box's surface, (B, N)."""
    rel = pts[None, :, :] - centres[:, None, :]  # (B, N, 3)
    c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    q = np.stack([c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1], rel[..., 2]], axis=-1)
    excess = np.abs(q) - half[:, None, :]
    outside = np.linalg.norm(np.maximum(excess, 0.0), axis=2)
    inside = -np.max(excess, axis=2)
    return np.where(np.all(excess <= 0, axis=2), inside, outside)


SCENE_KINDS = ("left", "right", "straight", "stop")


def make_ego(rng: np.random.Generator, kind: str, t_ref_us: int, duration: float) -> EgoTrajectory:
    """An ego trajectory of `kind`; turns bend by at most ~80 degrees over the scene."""
    x0, y0 = float(rng.uniform(300, 1500)), float(rng.uniform(600, 1600))
    yaw0 = float(rng.uniform(-math.pi, math.pi))
    v0 = float(rng.uniform(5.5, 8.5)) if kind != "stop" else float(rng.uniform(4.0, 6.0))
    length = max(v0 * duration, 1.0)
    bend = min(0.045, math.radians(80) / length) * float(rng.uniform(0.8, 1.0))
    kappa = {"left": bend, "right": -bend}.get(kind, float(rng.uniform(-0.002, 0.002)))
    if kind == "stop":
        t_brake = max(0.25 * duration, 0.2)
        return EgoTrajectory(t_ref_us, x0, y0, yaw0, v0, kappa, t_brake=t_brake,
                             brake=max(min(3.0, 0.5 * duration), 0.5))
    return EgoTrajectory(t_ref_us, x0, y0, yaw0, v0, kappa)


def box_colours(n: int, offset: float) -> list[tuple[int, int, int]]:
    """`n` saturated colours of well separated hues (RGB), distinct from the grey ground and pale sky."""
    out = []
    for i in range(n):
        h = (offset + i / max(n, 1)) % 1.0
        v = 235 if i % 2 == 0 else 170
        out.append(_hsv_to_rgb(h, 1.0, v))
    return out


def _hsv_to_rgb(h: float, s: float, v: int) -> tuple[int, int, int]:
    i = int(h * 6) % 6
    f = h * 6 - int(h * 6)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    r, g, b = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]
    return int(round(r)), int(round(g)), int(round(b))


def make_boxes(rng: np.random.Generator, ego: EgoTrajectory, duration: float, first_id: int,
               n_static: int, n_moving: int) -> tuple[Box, ...]:
    """Boxes beside the ego path that never touch the ego or each other during the scene."""
    check_t = ego.t_ref_us + (np.linspace(-0.6, duration + 0.6, 64) * 1e6).astype(np.int64)
    s_c, _, _ = ego.arc(check_t)
    ex, ey, eyaw = ego.at_arc(s_c)
    ego_c = np.stack([ex + EGO_CENTRE_X * np.cos(eyaw), ey + EGO_CENTRE_X * np.sin(eyaw)], axis=1)
    path_len = float(ego.arc(ego.t_ref_us + int(duration * 1e6))[0])
    colours = box_colours(n_static + n_moving, float(rng.uniform(0, 1)))
    boxes: list[Box] = []
    for k in range(n_static + n_moving):
        moving = k >= n_static
        cats = MOVING_CATEGORIES if moving else STATIC_CATEGORIES
        for _attempt in range(60):
            box = _sample_box(rng, ego, path_len, cats, moving, first_id + k, colours[k])
            track = box.centre(check_t)[:, :2]
            if _clear(track, box.radius, ego_c, boxes, check_t):
                boxes.append(box)
                break
    return tuple(boxes)


def _sample_box(rng: np.random.Generator, ego: EgoTrajectory, path_len: float, cats: tuple[str, ...],
                moving: bool, box_id: int, colour: tuple[int, int, int]) -> Box:
    category = cats[int(rng.integers(len(cats)))]
    size, _, _ = CATEGORY_PRESETS[category]
    s = float(rng.uniform(-12.0, path_len + 30.0))
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    lateral = side * float(rng.uniform(3.2, 11.0) + size[0] / 2)
    px, py, heading = (float(v) for v in ego.at_arc(s))
    cx, cy = px - lateral * math.sin(heading), py + lateral * math.cos(heading)
    direction = heading + (0.0 if rng.uniform() < 0.6 else math.pi)
    speed = 0.0
    if moving:
        speed = float(rng.uniform(1.0, 1.6)) if category.startswith("human") else float(rng.uniform(2.0, 7.0))
    elif category == "movable_object.trafficcone":
        direction = float(rng.uniform(-math.pi, math.pi))
    yaw = float(np.arctan2(math.sin(direction), math.cos(direction)))
    return Box(id=box_id, category=category, size=size, colour=colour, intensity=int(rng.integers(40, 250)),
               c0=(cx, cy, size[2] / 2), vel=(speed * math.cos(yaw), speed * math.sin(yaw)), yaw=yaw,
               t_ref_us=ego.t_ref_us)


def _clear(track: np.ndarray, radius: float, ego_c: np.ndarray, boxes: list[Box], check_t: np.ndarray) -> bool:
    if np.min(np.linalg.norm(track - ego_c, axis=1)) < radius + EGO_RADIUS + 0.8:
        return False
    for other in boxes:
        other_track = other.centre(check_t)[:, :2]
        if np.min(np.linalg.norm(track - other_track, axis=1)) < radius + other.radius + 0.4:
            return False
    return True


def make_scene_world(rng: np.random.Generator, name: str, kind: str, t_ref_us: int, duration: float,
                     first_box_id: int, n_static: int = 8, n_moving: int = 4) -> SceneWorld:
    ego = make_ego(rng, kind, t_ref_us, duration)
    return SceneWorld(name=name, kind=kind, ego=ego,
                      boxes=make_boxes(rng, ego, duration, first_box_id, n_static, n_moving))
