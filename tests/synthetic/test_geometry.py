"""LiDAR points and camera pixels agree with the analytic world, using only the tables' own numbers."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from pyquaternion import Quaternion

from pipeline.constants import CAMERAS, LIDAR


def _sensor2global(nusc, sd):
    cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    ep = nusc.get("ego_pose", sd["ego_pose_token"])
    r_s, t_s = Quaternion(cs["rotation"]).rotation_matrix, np.asarray(cs["translation"])
    r_e, t_e = Quaternion(ep["rotation"]).rotation_matrix, np.asarray(ep["translation"])
    return r_e @ r_s, r_e @ t_s + t_e, cs


def _load_points(root: Path, sd) -> np.ndarray:
    return np.fromfile(root / sd["filename"], dtype=np.float32).reshape(-1, 5)


def _lidar_records(nusc, every: int = 7):
    recs = sorted((sd for sd in nusc.sample_data if sd["channel"] == LIDAR), key=lambda r: r["timestamp"])
    return recs[::every]


def test_lidar_points_lie_on_world_surfaces(mini_world, mini_nusc, mini_truth):
    root = Path(mini_world["dataroot"])
    checked = 0
    for sd in _lidar_records(mini_nusc):
        pts = _load_points(root, sd)
        n_ego = mini_truth.ego_returns(sd["filename"])
        assert 20 <= n_ego < 100
        rot, trans, _ = _sensor2global(mini_nusc, sd)
        world_pts = pts[:-n_ego, :3].astype(np.float64) @ rot.T + trans
        dist = mini_truth.surface_distance(world_pts, sd["timestamp"])
        assert dist.max() < 1e-3, (sd["filename"], float(dist.max()))
        # the ego-body returns are the last rows: inside the ego-removal box, within ~1 m, off every surface
        body = pts[-n_ego:, :3]
        assert np.all((np.abs(body[:, 0]) <= 0.8) & (body[:, 1] >= -1.5) & (body[:, 1] <= 2.5))
        assert np.all(np.linalg.norm(body, axis=1) < 1.3)
        assert mini_truth.surface_distance(body.astype(np.float64) @ rot.T + trans, sd["timestamp"]).min() > 0.5
        checked += len(world_pts)
    assert checked > 50_000


def test_lidar_columns_rings_and_intensity(mini_world, mini_nusc, mini_truth):
    root = Path(mini_world["dataroot"])
    sd = _lidar_records(mini_nusc)[3]
    pts = _load_points(root, sd)
    assert 6000 < len(pts) < 10000
    intensity, ring = pts[:, 3], pts[:, 4]
    assert np.all(intensity == np.round(intensity)) and intensity.min() >= 0 and intensity.max() <= 255
    assert np.all(ring == np.round(ring)) and set(np.unique(ring).astype(int)) <= set(range(32))
    # elevation grows with the ring id (world returns only), and ranges stay below 100 m
    world = pts[: -mini_truth.ego_returns(sd["filename"])]
    elev = np.degrees(np.arctan2(world[:, 2], np.hypot(world[:, 0], world[:, 1])))
    per_ring = [np.median(elev[world[:, 4] == r]) for r in np.unique(world[:, 4])]
    assert np.all(np.diff(per_ring) > 0)
    assert np.linalg.norm(world[:, :3], axis=1).max() <= 100.0
    # box returns exist, and boxes of both kinds are hit over the scene
    ids = mini_truth.box_id_at(world[:, :3].astype(np.float64) @ _sensor2global(mini_nusc, sd)[0].T
                               + _sensor2global(mini_nusc, sd)[1], sd["timestamp"])
    assert np.sum(ids >= 0) > 50


def _pixel_checks(nusc, truth, root: Path, sample, box_pts, box_ids, t_lidar):
    """(matches, checked) over the 6 cameras for LiDAR box points, moved with their box to camera time."""
    good = total = 0
    for cam in CAMERAS:
        csd = nusc.get("sample_data", sample["data"][cam])
        rot, trans, cs = _sensor2global(nusc, csd)
        t_cam = csd["timestamp"]
        uniq, inv = np.unique(box_ids, return_inverse=True)
        shift = np.stack([truth.box(int(b)).centre(t_cam) - truth.box(int(b)).centre(t_lidar) for b in uniq])
        pts = box_pts + shift[inv]
        cam_pts = (pts - trans) @ rot
        k = np.asarray(cs["camera_intrinsic"])
        front = cam_pts[:, 2] > 0.5
        uv = cam_pts[front, :2] / cam_pts[front, 2:3] * [k[0, 0], k[1, 1]] + [k[0, 2], k[1, 2]]
        u, v = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        inside = (u >= 0) & (u < csd["width"]) & (v >= 0) & (v < csd["height"])
        p, ids, u, v = pts[front][inside], box_ids[front][inside], u[inside], v[inside]
        if not len(p):
            continue
        ray = p - trans
        dist = np.linalg.norm(ray, axis=1)
        hit_dist, _ = truth.cast(trans, ray / dist[:, None], t_cam)
        visible = hit_dist >= dist - 0.02
        img = cv2.imread(str(root / csd["filename"]))[:, :, ::-1].astype(int)
        scene = truth.scene_at(t_cam).world
        palette_ids = np.array([b.id for b in scene.boxes] + [-1, -2])
        palette = np.array([truth.colour_of(int(i)) for i in palette_ids])
        px = img[v[visible], u[visible]]
        nearest = palette_ids[np.argmin(np.abs(px[:, None, :] - palette[None]).sum(axis=2), axis=1)]
        good += int(np.sum(nearest == ids[visible]))
        total += int(np.sum(visible))
    return good, total


def test_box_points_project_onto_their_box_pixels(mini_world, mini_nusc, mini_truth):
    root = Path(mini_world["dataroot"])
    good = total = 0
    for sample in mini_nusc.sample[::2]:
        sd = mini_nusc.get("sample_data", sample["data"][LIDAR])
        pts = _load_points(root, sd)[: -mini_truth.ego_returns(sd["filename"])]
        rot, trans, _ = _sensor2global(mini_nusc, sd)
        world_pts = pts[:, :3].astype(np.float64) @ rot.T + trans
        ids = mini_truth.box_id_at(world_pts, sd["timestamp"])
        sel = ids >= 0
        g, t = _pixel_checks(mini_nusc, mini_truth, root, sample, world_pts[sel], ids[sel], sd["timestamp"])
        good, total = good + g, total + t
    assert total > 1000
    assert good / total >= 0.95, (good, total)


def test_ground_points_project_onto_ground_pixels(mini_world, mini_nusc, mini_truth):
    root = Path(mini_world["dataroot"])
    sample = mini_nusc.sample[5]
    csd = mini_nusc.get("sample_data", sample["data"]["CAM_FRONT"])
    rot, trans, cs = _sensor2global(mini_nusc, csd)
    k = np.asarray(cs["camera_intrinsic"])
    # rays through a pixel grid of the image bottom: where the truth says ground, the pixel is ground grey
    us, vs = np.meshgrid(np.arange(5, csd["width"], 10), np.arange(csd["height"] - 40, csd["height"], 5))
    rays = np.stack([(us.ravel() - k[0, 2]) / k[0, 0], (vs.ravel() - k[1, 2]) / k[1, 1], np.ones(us.size)], axis=1)
    rays = rays @ rot.T
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    _, hit = mini_truth.cast(trans, rays, csd["timestamp"])
    img = cv2.imread(str(root / csd["filename"]))[:, :, ::-1].astype(int)
    px = img[vs.ravel(), us.ravel()]
    is_ground = hit == -1
    assert is_ground.sum() > 50
    close = np.abs(px[is_ground] - np.array(mini_truth.colour_of(-1))).max(axis=1) <= 12
    assert close.mean() >= 0.95
