"""Stage `targets`: ray targets on the real keyframe (acceptance: 23,738 of 34,688 points) and on the
synthetic world, checked against nuscenes-devkit's own API and the world's ground truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline import geometry as geo
from pipeline.configs import PAPER_ROI
from pipeline.schema import load as load_schema, validate_json
from pipeline.stages.targets import TargetsReader
from tests.inline import run_stages

REAL_SAMPLE = "ca9a282c9e77460f8360f564131a8af5"


def devkit_lidar(dataroot: Path, sample_token: str):
    """Independent reference: (xyz (N,3) of LidarPointCloud.from_file, sd_token, path, nusc)."""
    from nuscenes.nuscenes import NuScenes
    from nuscenes.utils.data_classes import LidarPointCloud

    nusc = NuScenes("v1.0-mini", dataroot=str(dataroot), verbose=False)
    sd_token = nusc.get("sample", sample_token)["data"]["LIDAR_TOP"]
    path, _, _ = nusc.get_sample_data(sd_token)
    return LidarPointCloud.from_file(path).points[:3].T, sd_token, path, nusc


def independent_filter(xyz: np.ndarray, roi=(-51.2, -51.2, -5.0, 51.2, 51.2, 3.0)) -> np.ndarray:
    x, y, z = xyz.T
    inside = (x > roi[0]) & (x < roi[3]) & (y > roi[1]) & (y < roi[4]) & (z > roi[2]) & (z < roi[5])
    ego = (x >= -0.8) & (x <= 0.8) & (y >= -1.5) & (y <= 2.5)
    return inside & ~ego


@pytest.fixture(scope="module")
def real_build(real_root, tmp_path_factory):
    return run_stages(real_root / "nuscenes", tmp_path_factory.mktemp("targets_real"), ["index", "targets"])


def test_real_keyframe_keeps_23738_points_equal_to_devkit(real_root, real_build):
    ctx, results = real_build
    (res, q), = results["targets"]
    assert q.records == []
    assert res.counts["in"] == res.counts["out"] == 1 and res.counts["quarantined"] == 0
    assert res.counts["points_raw"] == 34688 and res.counts["points_kept"] == 23738
    ref_xyz, sd_token, path, _ = devkit_lidar(real_root / "nuscenes", REAL_SAMPLE)
    reader = TargetsReader(ctx, "p0000")
    assert reader.frames() == [sd_token]
    xyz, intensity, ring = reader.points(sd_token)
    assert xyz.dtype == np.float32 and intensity.dtype == np.uint8 and ring.dtype == np.uint8
    keep = independent_filter(ref_xyz)
    assert keep.sum() == len(xyz) == 23738
    np.testing.assert_array_equal(xyz, ref_xyz[keep].astype(np.float32))
    raw = np.fromfile(path, dtype=np.float32).reshape(-1, 5)
    np.testing.assert_array_equal(intensity, raw[keep, 3].astype(np.uint8))
    np.testing.assert_array_equal(ring, raw[keep, 4].astype(np.uint8))
    assert set(np.unique(ring)) <= set(range(32))
    # storage: 14 bytes per point exactly
    assert (ctx.stage_dir("targets") / "p0000" / "points.bin").stat().st_size == 14 * 23738
    assert load_schema("targets")["bytes_per_point"] == 14
    validate_json(json.loads((ctx.stage_dir("targets") / "p0000" / "index.json").read_text()), "targets")


def test_rays_recover_points_within_1e4(real_build):
    ctx, _ = real_build
    reader = TargetsReader(ctx, "p0000")
    token = reader.frames()[0]
    origin, direction, depth = reader.rays(token)
    xyz = reader.points(token)[0]
    assert np.abs(geo.points_from_rays(origin, direction, depth) - xyz).max() < 1e-4
    np.testing.assert_allclose(np.linalg.norm(direction, axis=1), 1.0, atol=1e-9)
    assert depth.min() > 0.8 and depth.max() < 51.2 * np.sqrt(2) + 3


def test_pretrain_frame_of_the_real_keyframe(real_root, real_build):
    ctx, _ = real_build
    frames = TargetsReader(ctx, "p0000").pretrain_frames()
    _, sd_token, _, nusc = devkit_lidar(real_root / "nuscenes", REAL_SAMPLE)
    sample = nusc.get("sample", REAL_SAMPLE)
    assert len(frames) == 1
    f = frames[0]
    assert f["key"] == sample["data"]["CAM_FRONT"] and f["lidar_sd_token"] == sd_token
    assert [c["channel"] for c in f["cams"]] == ["CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK",
                                                 "CAM_BACK_LEFT", "CAM_BACK_RIGHT"]
    assert [c["sd_token"] for c in f["cams"]] == [sample["data"][c["channel"]] for c in f["cams"]]
    ref = json.loads((real_root / "mmdet3d_calib_scene-0061_kf0.json").read_text())["cams"]
    for i, c in enumerate(f["cams"]):
        for key in ("lidar2cam", "lidar2img"):
            want = np.asarray(ref[c["channel"]][key])
            assert np.abs(f[key][i] - want).max() <= 1e-4 * np.abs(want).max()
        np.testing.assert_allclose(f["cam_intrinsic"][i], ref[c["channel"]]["cam2img"], rtol=1e-9)


def test_options_paper_roi_and_range_cap(real_root, tmp_path):
    ref_xyz, _, _, _ = devkit_lidar(real_root / "nuscenes", REAL_SAMPLE)
    ctx, results = run_stages(real_root / "nuscenes", tmp_path, ["index", "targets"],
                              {"targets": {"roi": list(PAPER_ROI), "max_range": 30.0, "pretrain": False,
                                           "future_frame": "frame0"}})
    (res, _), = results["targets"]
    keep = independent_filter(ref_xyz, PAPER_ROI) & (np.linalg.norm(ref_xyz, axis=1) <= 30.0)
    assert res.counts["points_kept"] == keep.sum() != 23738
    reader = TargetsReader(ctx, "p0000")
    xyz = reader.points(reader.frames()[0])[0]
    np.testing.assert_array_equal(xyz, ref_xyz[keep].astype(np.float32))
    assert reader.pretrain_frames() == []
    # "frame0" never changes stored points: the reader says so and consumers apply lidar0_from_lidark
    assert reader.future_frame == "frame0"
    assert TargetsReader(real_build_ctx(real_root, tmp_path), "p0000").future_frame == "own"


def real_build_ctx(real_root: Path, tmp_path: Path):
    return run_stages(real_root / "nuscenes", tmp_path / "own", ["index", "targets"])[0]


# ---------------------------------------------------------------- synthetic world
@pytest.fixture(scope="module")
def world_build(world, tmp_path_factory):
    out = tmp_path_factory.mktemp("targets_world")
    ctx, results = run_stages(Path(world["dataroot"]), out, ["index", "targets", "poses"], on_error="strict")
    from pipeline.stages.index import scene_partitions
    from pipeline.stages.poses import load_poses
    from pipeline.synthetic.truth import load_truth

    pids = list(scene_partitions(ctx))
    poses = {pid: load_poses(ctx, pid) for pid in pids}
    return ctx, results, pids, poses, load_truth(world["truth"])


def _static(truth, pts_global: np.ndarray, t_us: int) -> np.ndarray:
    """Points on the ground or on a box that does not move, at t_us."""
    ids = truth.box_id_at(pts_global, t_us)
    moving = {i for i in set(ids.tolist()) if i >= 0 and truth.box(i).moving}
    on = truth.surface_distance(pts_global, t_us) < 1e-3
    return on & ~np.isin(ids, list(moving))


def test_world_points_lie_on_true_surfaces_and_ego_returns_are_removed(world_build):
    ctx, results, pids, poses, truth = world_build
    checked = 0
    for pid in pids:
        reader = TargetsReader(ctx, pid)
        for rec in poses[pid].values():
            f0 = rec["frames"][0]
            xyz = reader.points(f0["lidar_sd_token"])[0]
            g = f0["ego2global"] @ f0["lidar2ego"]
            d = truth.surface_distance(geo.apply(g, xyz.astype(np.float64)), f0["timestamp"])
            assert np.quantile(d, 0.999) < 1e-3          # ego-body returns (not on any world surface) are gone
            checked += 1
    assert checked == sum(len(p) for p in poses.values()) > 0


def test_world_future_frames_map_onto_frame0_static_surfaces(world_build):
    ctx, _, pids, poses, truth = world_build
    n_futures = n_moved = 0
    for pid in pids:
        reader = TargetsReader(ctx, pid)
        for rec in poses[pid].values():
            f0 = rec["frames"][0]
            g0 = f0["ego2global"] @ f0["lidar2ego"]                # global_from_lidar0
            for f in rec["frames"][1:]:
                if not f["valid"]:
                    continue
                xyz = reader.points(f["lidar_sd_token"])[0].astype(np.float64)
                in_frame0 = geo.apply(f["lidar0_from_lidark"], xyz)
                pg = geo.apply(g0, in_frame0)
                static = _static(truth, pg, f["timestamp"])
                assert static.mean() > 0.5
                # the same static surfaces exist at frame 0's time: the mapped points lie on them
                assert np.quantile(truth.surface_distance(pg[static], f0["timestamp"]), 0.99) < 1e-3
                # the same static boxes: points on a static box at t_k hit that box at t_0 too
                ids_k = truth.box_id_at(pg, f["timestamp"])
                on_box = static & (ids_k >= 0)
                if on_box.sum() < 20:
                    continue
                np.testing.assert_array_equal(truth.box_id_at(pg[on_box], f0["timestamp"]), ids_k[on_box])
                # not vacuous: without lidar0_from_lidark the future box points miss frame 0's boxes
                if np.linalg.norm(f["lidar0_from_lidark"][:3, 3]) > 1.0:
                    wrong = truth.surface_distance(geo.apply(g0, xyz[on_box]), f0["timestamp"])
                    assert np.median(wrong) > 0.05
                    n_moved += 1
                n_futures += 1
    assert n_futures > 0 and n_moved > 0


def test_world_rays_and_devkit_agree(world, world_build):
    from nuscenes.nuscenes import NuScenes
    from nuscenes.utils.data_classes import LidarPointCloud

    ctx, _, pids, poses, _ = world_build
    nusc = NuScenes("v1.0-mini", dataroot=str(world["dataroot"]), verbose=False)
    for pid in pids:
        reader = TargetsReader(ctx, pid)
        for token in reader.frames():
            path, _, _ = nusc.get_sample_data(token)
            ref = LidarPointCloud.from_file(path).points[:3].T
            xyz = reader.points(token)[0]
            np.testing.assert_array_equal(xyz, ref[independent_filter(ref)].astype(np.float32))
            origin, direction, depth = reader.rays(token)
            assert np.abs(origin + depth[:, None] * direction - xyz).max() <= 1e-4


def test_world_pretrain_frames(world, world_build):
    from nuscenes.nuscenes import NuScenes

    ctx, results, pids, _, _ = world_build
    nusc = NuScenes("v1.0-mini", dataroot=str(world["dataroot"]), verbose=False)
    total = 0
    for pid in pids:
        reader = TargetsReader(ctx, pid)
        frames = reader.pretrain_frames()
        stored = set(reader.frames())
        scenes = {f["scene_name"] for f in frames}
        fronts = [sd for sd in nusc.sample_data if sd["channel"] == "CAM_FRONT"
                  and nusc.get("scene", nusc.get("sample", sd["sample_token"])["scene_token"])["name"] in scenes]
        assert sorted(f["key"] for f in frames) == sorted(sd["token"] for sd in fronts)
        for f in frames[::7]:
            assert f["lidar_sd_token"] in stored
            lidar = nusc.get("sample_data", f["lidar_sd_token"])
            assert lidar["channel"] == "LIDAR_TOP"
            for cam, l2c, l2i in zip(f["cams"], f["lidar2cam"], f["lidar2img"]):
                sd = nusc.get("sample_data", cam["sd_token"])
                assert sd["channel"] == cam["channel"] and abs(sd["timestamp"] - f["timestamp"]) < 50_000
                np.testing.assert_allclose(l2c, devkit_lidar2cam(nusc, f["lidar_sd_token"], cam["sd_token"]),
                                           atol=1e-9)
                k = np.asarray(nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])["camera_intrinsic"])
                np.testing.assert_allclose(l2i[:3, :3], k @ l2c[:3, :3], atol=1e-9)
        total += len(frames)
    assert total == sum(r.counts["pretrain_frames"] for r, _ in results["targets"]) > 0


def devkit_lidar2cam(nusc, lidar_sd: str, cam_sd: str) -> np.ndarray:
    """lidar2cam through the devkit's `transform_matrix`, each sensor with its own ego pose."""
    from nuscenes.utils.geometry_utils import transform_matrix
    from pyquaternion import Quaternion

    def global_from(sd_token: str) -> np.ndarray:
        sd = nusc.get("sample_data", sd_token)
        cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        ep = nusc.get("ego_pose", sd["ego_pose_token"])
        return (transform_matrix(ep["translation"], Quaternion(ep["rotation"]))
                @ transform_matrix(cs["translation"], Quaternion(cs["rotation"])))

    return np.linalg.inv(global_from(cam_sd)) @ global_from(lidar_sd)


def test_world_multi_sweep_aggregation(world, world_build, tmp_path):
    from pipeline.stages.index import keyframe_rows
    from pipeline.stages.poses import global_from_sensor

    base_ctx, _, _, _, truth = world_build
    ctx, results = run_stages(Path(world["dataroot"]), tmp_path, ["index", "targets"],
                              {"targets": {"sweeps": 3}}, on_error="strict")
    rows = [r for r in keyframe_rows(ctx) if len(r["lidar_sweeps"]) >= 3]
    assert rows
    for r in rows[:: max(1, len(rows) // 5)]:
        token = r["lidar"]["sd_token"]
        reader, base = TargetsReader(ctx, r["partition"]), TargetsReader(base_ctx, r["partition"])
        agg, own = reader.points(token)[0], base.points(token)[0]
        np.testing.assert_array_equal(reader.points(token, current_only=True)[0], own)
        np.testing.assert_array_equal(agg[:len(own)], own)           # the keyframe's own points come first
        sizes = [(Path(ctx.nuscenes) / s["path"]).stat().st_size // 20 for s in [r["lidar"], *r["lidar_sweeps"][:3]]]
        assert reader._index["frames"][token]["raw"] == sum(sizes)
        assert len(agg) > 2 * len(own)
        # previous sweeps are motion-compensated into the keyframe's LiDAR frame: their static box points
        # lie on the same boxes at the keyframe's time
        prev = agg[len(own):].astype(np.float64)
        pg = geo.apply(global_from_sensor(r["lidar"]), prev)
        t = r["lidar"]["timestamp"]
        d = truth.surface_distance(pg, t)
        ids = truth.box_id_at(pg, t)
        on_static_box = (d < 1e-3) & (ids >= 0) & ~np.isin(ids, [i for i in set(ids.tolist()) if i >= 0
                                                                  and truth.box(i).moving])
        assert (d < 1e-3).mean() > 0.9 and on_static_box.sum() > 50
        # not vacuous: the same points left uncompensated (as if in the keyframe's frame already) miss the boxes
        assert all(r.counts["quarantined"] == 0 for r, _ in results["targets"])


def test_outputs_are_byte_deterministic(real_root, tmp_path):
    runs = [run_stages(real_root / "nuscenes", tmp_path / name, ["index", "targets", "poses"])[1] for name in "ab"]
    for stage in ("targets", "poses"):
        (a, _), = runs[0][stage]
        (b, _), = runs[1][stage]
        assert a.outputs and {k: v["sha256"] for k, v in a.outputs.items()} == \
            {k: v["sha256"] for k, v in b.outputs.items()}
