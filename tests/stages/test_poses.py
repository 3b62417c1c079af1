"""Stage `poses`: future frames with hold-last fill, calibration, can_bus, planning labels.

Real keyframe: calibration vs mmdetection3d's own values, can_bus vs the real CAN messages.
Plain rows on an analytic trajectory: valid flags and fill at scene ends, can_bus relative to frame 0,
planning waypoints and commands. Synthetic world: see test_targets.py / the world tests below.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline import geometry as geo
from pipeline.configs import PosesConfig
from pipeline.constants import CAMERAS
from pipeline.errors import Quarantine
from pipeline.schema import validate_json
from pipeline.stages.poses import keyframe_poses, load_poses, poses_for_rows
from tests.inline import run_stages

REAL_SAMPLE = "ca9a282c9e77460f8360f564131a8af5"


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / max(np.abs(np.asarray(b)).max(), 1e-12))


# ---------------------------------------------------------------- real keyframe
@pytest.fixture(scope="module")
def real_poses(real_root, tmp_path_factory):
    ctx, results = run_stages(real_root / "nuscenes", tmp_path_factory.mktemp("poses_real"), ["index", "poses"])
    return ctx, results


def test_real_calibration_matches_mmdet3d(real_root, real_poses):
    ctx, _ = real_poses
    rec = load_poses(ctx, "p0000")[REAL_SAMPLE]
    ref = json.loads((real_root / "mmdet3d_calib_scene-0061_kf0.json").read_text())
    calib = rec["calib"]
    assert calib["cams"] == list(CAMERAS)
    for i, cam in enumerate(CAMERAS):
        for key in ("lidar2cam", "lidar2img", "cam2img"):
            assert rel_err(calib[key][i], ref["cams"][cam][key]) < 1e-4, (cam, key)
        np.testing.assert_array_equal(calib["cam_intrinsic"][i], calib["cam2img"][i])
    assert rel_err(calib["lidar2ego"], ref["lidar2ego"]) < 1e-4
    assert rel_err(calib["ego2global"], ref["ego2global"]) < 1e-4
    np.testing.assert_array_equal(rec["frames"][0]["ego2global"], calib["ego2global"])
    np.testing.assert_allclose(rec["frames"][0]["lidar0_from_lidark"], np.eye(4), atol=1e-12)


@pytest.mark.parametrize("rule", ["bevformer", "last_at_or_before"])
def test_real_can_bus(real_root, tmp_path, rule):
    ctx, results = run_stages(real_root / "nuscenes", tmp_path, ["index", "poses"], {"poses": {"can_bus_rule": rule}})
    rec = load_poses(ctx, "p0000")[REAL_SAMPLE]
    msgs = json.loads((real_root / "nuscenes" / "can_bus" / "scene-0061_pose.json").read_text())
    sample = json.loads((real_root / "nuscenes" / "v1.0-mini" / "sample.json").read_text())[0]
    ego = {e["token"]: e for e in json.loads((real_root / "nuscenes" / "v1.0-mini" / "ego_pose.json").read_text())}
    sds = json.loads((real_root / "nuscenes" / "v1.0-mini" / "sample_data.json").read_text())
    lidar_pose = ego[next(sd["ego_pose_token"] for sd in sds if "LIDAR_TOP" in sd["filename"])]
    # the real check: the first CAN pose message comes AFTER the keyframe, so both rules pick message 0
    assert msgs[0]["utime"] > sample["timestamp"]
    v = rec["frames"][0]["can_bus"]
    assert v.shape == (18,) and rec["can_available"]
    np.testing.assert_array_equal(v[0:3], 0.0)                       # relative to frame 0
    np.testing.assert_allclose(v[3:7], lidar_pose["rotation"])       # overwritten from the LiDAR ego pose
    np.testing.assert_allclose(v[7:10], msgs[0]["accel"])
    np.testing.assert_allclose(v[10:13], msgs[0]["rotation_rate"])
    np.testing.assert_allclose(v[13:16], msgs[0]["vel"])
    from nuscenes.eval.common.utils import quaternion_yaw
    from pyquaternion import Quaternion

    deg = np.degrees(quaternion_yaw(Quaternion(lidar_pose["rotation"]))) % 360.0
    assert v[16] == pytest.approx(np.radians(deg), abs=1e-9) and v[17] == 0.0
    # one keyframe: the sample is kept, every future is invalid and holds frame 0
    assert [f["valid"] for f in rec["frames"]] == [True, False, False, False]
    assert [f["src"] for f in rec["frames"]] == [0, 0, 0, 0]
    assert {f["token"] for f in rec["frames"]} == {REAL_SAMPLE}
    assert not rec["all_futures_valid"]
    assert not rec["plan"]["mask"].any() and rec["plan"]["command"] == 2
    (res, _), = results["poses"]
    assert res.counts == {"in": 1, "out": 1, "quarantined": 0, "all_futures_valid": 0,
                          "keyframes_without_can": 0, "scenes_without_can": 0, "can_files_missing": 0}
    validate_json(json.loads((ctx.stage_dir("poses") / "p0000" / "poses.json").read_text()), "poses")


# ---------------------------------------------------------------- plain rows on a known trajectory
def arc_pose(t: float, radius: float | None, speed: float = 8.0) -> tuple[np.ndarray, float]:
    """Ego at time t (s) on a circle of `radius` (m, >0 left turn, <0 right turn, None straight), heading x0."""
    base_yaw = 0.3
    if radius is None:
        return np.array([100.0, 200.0, 0.0]) + geo.rotation_from_yaw(base_yaw) @ [speed * t, 0.0, 0.0], base_yaw
    w = speed / radius
    local = np.array([radius * np.sin(w * t), radius * (1 - np.cos(w * t)), 0.0])
    return np.array([100.0, 200.0, 0.0]) + geo.rotation_from_yaw(base_yaw) @ local, base_yaw + w * t


def quat_yaw(yaw: float) -> list[float]:
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def make_rows(n: int, radius: float | None, scene: str = "scene-0001", can: bool = True) -> list[dict]:
    lidar_cal = {"sensor2ego_translation": [0.9, 0.0, 1.8], "sensor2ego_rotation": quat_yaw(np.pi / 2)}
    rows = []
    for i in range(n):
        t_us = 1_000_000_000 + i * 500_000
        pos, yaw = arc_pose(i * 0.5, radius)
        pose = {"ego2global_translation": pos.tolist(), "ego2global_rotation": quat_yaw(yaw)}
        cams = [{"channel": c, "sd_token": f"{scene}-{i}-{c}", "path": "x", "timestamp": t_us,
                 "intrinsic": [1000.0, 0, 800, 0, 1000, 450, 0, 0, 1], "sensor2ego_translation": [1.0, 0, 1.5],
                 "sensor2ego_rotation": [0.5, -0.5, 0.5, -0.5], **pose} for c in CAMERAS]
        msg = {"utime": t_us + 7, "pos": [0.0] * 3, "orientation": [1.0, 0, 0, 0], "vel": [8.0, 0, 0],
               "accel": [0.1 * i, 0, 9.8], "rotation_rate": [0, 0, 0.2]}
        rows.append({"sample_token": f"{scene}-{i}", "scene_name": scene, "timestamp": t_us,
                     "prev": f"{scene}-{i - 1}" if i else "", "next": f"{scene}-{i + 1}" if i < n - 1 else "",
                     "lidar": {"sd_token": f"{scene}-{i}-lidar", "timestamp": t_us, **lidar_cal, **pose},
                     "cams": cams, "can_available": can, "can_after": msg if can else None,
                     "can_at_or_before": {**msg, "utime": t_us - 3, "vel": [7.0, 0, 0]} if can else None})
    return rows


def test_hold_last_and_valid_flags_at_scene_end():
    rows = make_rows(8, 30.0) + make_rows(3, None, scene="scene-0002")
    records, counts = poses_for_rows(rows, PosesConfig(), Quarantine("poses", "strict"))
    by = dict(records)
    assert counts["in"] == counts["out"] == 11 and counts["quarantined"] == 0
    assert counts["all_futures_valid"] == 2                      # keyframes 0 and 1 of the 8-frame scene
    for i in range(8):
        frames = by[f"scene-0001-{i}"]["frames"]
        valid = [i + off < 8 for off in (0, 2, 4, 6)]
        assert [f["valid"] for f in frames] == valid
        last = max(j for j, v in enumerate(valid) if v)
        assert [f["src"] for f in frames] == [j if v else last for j, v in enumerate(valid)]
        assert [f["token"] for f in frames] == [f"scene-0001-{i + (0, 2, 4, 6)[f['src']]}" for f in frames]
        for f in frames:                                          # a filled slot carries its source's data
            np.testing.assert_array_equal(f["can_bus"], frames[f["src"]]["can_bus"])
            np.testing.assert_array_equal(f["lidar0_from_lidark"], frames[f["src"]]["lidar0_from_lidark"])
        assert by[f"scene-0001-{i}"]["all_futures_valid"] == all(valid)
    # futures never cross into the next scene
    assert {f["token"] for f in by["scene-0001-7"]["frames"]} == {"scene-0001-7"}
    assert [f["valid"] for f in by["scene-0002-0"]["frames"]] == [True, True, False, False]


def test_offsets_are_configurable():
    rows = make_rows(5, None)
    rec = keyframe_poses({r["sample_token"]: r for r in rows}, "scene-0001-1", PosesConfig(offsets=(0, 1, 2, 3)))
    assert [f["token"] for f in rec["frames"]] == ["scene-0001-1", "scene-0001-2", "scene-0001-3", "scene-0001-4"]
    assert rec["all_futures_valid"]


@pytest.mark.parametrize("radius,command", [(25.0, 0), (-25.0, 1), (None, 2)])
def test_plan_labels_and_can_bus_on_known_trajectory(radius, command):
    rows = make_rows(10, radius)
    by = {r["sample_token"]: r for r in rows}
    rec = keyframe_poses(by, "scene-0001-2", PosesConfig())
    pos0, yaw0 = arc_pose(1.0, radius)
    # planning: 6 future (x, y, yaw) in the current ego frame (x forward, y left)
    for k in range(6):
        pos, yaw = arc_pose(1.0 + 0.5 * (k + 1), radius)
        local = geo.rotation_from_yaw(yaw0).T @ (pos - pos0)
        np.testing.assert_allclose(rec["plan"]["waypoints"][k, :2], local[:2], atol=1e-9)
        assert rec["plan"]["waypoints"][k, 2] == pytest.approx(yaw - yaw0, abs=1e-9)
    assert rec["plan"]["mask"].all() and rec["plan"]["command"] == command
    # can_bus relative to frame 0: global-axis position offsets, unwrapped yaw-degree offsets
    for j, off in enumerate((0, 2, 4, 6)):
        pos, yaw = arc_pose(0.5 * (2 + off), radius)
        v = rec["frames"][j]["can_bus"]
        np.testing.assert_allclose(v[0:3], pos - pos0, atol=1e-9)
        np.testing.assert_allclose(v[3:7], quat_yaw(yaw), atol=1e-12)
        assert v[16] == pytest.approx(np.radians(np.degrees(yaw) % 360), abs=1e-9)
        assert v[17] == pytest.approx(np.degrees(yaw) % 360 - np.degrees(yaw0) % 360, abs=1e-7)
        np.testing.assert_allclose(v[7:10], [0.1 * (2 + off), 0, 9.8])     # "bevformer": the message after
        np.testing.assert_allclose(v[13:16], [8.0, 0, 0])
        # LiDAR of frame k mapped into frame 0's LiDAR: lidar0_from_lidark
        l2e = geo.transform_from_pose([0.9, 0.0, 1.8], quat_yaw(np.pi / 2))
        g0 = geo.transform_from_pose(pos0, quat_yaw(yaw0)) @ l2e
        gk = geo.transform_from_pose(pos, quat_yaw(yaw)) @ l2e
        np.testing.assert_allclose(rec["frames"][j]["lidar0_from_lidark"], np.linalg.inv(g0) @ gk, atol=1e-9)
    natural = keyframe_poses(by, "scene-0001-2", PosesConfig(can_bus_rule="last_at_or_before"))
    np.testing.assert_allclose(natural["frames"][0]["can_bus"][13:16], [7.0, 0, 0])


def test_partial_plan_near_scene_end_and_no_can_scene():
    rows = make_rows(4, 10.0, can=False)
    records, counts = poses_for_rows(rows, PosesConfig(), Quarantine("poses", "strict"))
    rec = dict(records)["scene-0001-1"]
    assert rec["plan"]["mask"].tolist() == [True, True, False, False, False, False]
    np.testing.assert_array_equal(rec["plan"]["waypoints"][2:], 0.0)
    assert not rec["can_available"]
    for f in rec["frames"]:
        np.testing.assert_array_equal(f["can_bus"][7:16], 0.0)      # zeros + flag
    assert counts["keyframes_without_can"] == 4 and counts["scenes_without_can"] == 1


# ---------------------------------------------------------------- synthetic world
@pytest.fixture(scope="module")
def world_poses(world, tmp_path_factory):
    from pipeline.stages.index import keyframe_rows, scene_partitions
    from pipeline.synthetic.truth import load_truth

    ctx, results = run_stages(Path(world["dataroot"]), tmp_path_factory.mktemp("poses_world"), ["index", "poses"],
                              on_error="strict")
    poses = {}
    for pid in scene_partitions(ctx):
        poses.update(load_poses(ctx, pid))
    return ctx, results, poses, {r["sample_token"]: r for r in keyframe_rows(ctx)}, load_truth(world["truth"])


def _truth_g(truth, t_us: int) -> np.ndarray:
    trans, quat = truth.ego_pose(t_us)
    return geo.transform_from_pose(trans, quat)


def test_world_can_bus_follows_the_known_trajectory(world, world_poses):
    ctx, _, poses, rows, truth = world_poses
    seen_no_can = seen_can = 0
    for token, rec in poses.items():
        scene = rows[token]["scene_name"]
        st = truth.scene(scene)
        assert rec["can_available"] == st.can_available
        f0 = rec["frames"][0]
        p0, q0 = truth.ego_pose(f0["timestamp"])
        for f in rec["frames"]:
            v = f["can_bus"]
            p, q = truth.ego_pose(f["timestamp"])
            np.testing.assert_allclose(v[0:3], p - p0, atol=1e-6)
            np.testing.assert_allclose(np.abs(v[3:7] @ q), 1.0, atol=1e-9)
            deg = np.degrees(geo.yaw_from_quaternion(q)) % 360
            assert v[16] == pytest.approx(np.radians(deg), abs=1e-9)
            assert v[17] == pytest.approx(deg - np.degrees(geo.yaw_from_quaternion(q0)) % 360, abs=1e-6)
            if not st.can_available:
                np.testing.assert_array_equal(v[7:16], 0.0)
                seen_no_can += 1
                continue
            # "bevformer": the first 50 Hz message strictly after the LiDAR keyframe timestamp
            t_msg = st.can_start_us + max(0, (f["timestamp"] - st.can_start_us) // 20000 + 1) * 20000
            m = st.world.ego.motion(t_msg)
            np.testing.assert_allclose(v[7:10], m["accel"], atol=1e-6)
            np.testing.assert_allclose(v[10:13], m["rotation_rate"], atol=1e-6)
            np.testing.assert_allclose(v[13:16], m["vel"], atol=1e-6)
            seen_can += 1
    assert seen_can > 0 and seen_no_can > 0


def test_world_plan_labels_follow_the_known_trajectory(world_poses):
    _, _, poses, rows, truth = world_poses
    commands = set()
    for token, rec in poses.items():
        chain, cur = [], token
        while len(chain) < 6 and rows[cur]["next"]:
            cur = rows[cur]["next"]
            chain.append(rows[cur]["lidar"]["timestamp"])
        g0 = _truth_g(truth, rows[token]["lidar"]["timestamp"])
        plan = rec["plan"]
        assert plan["mask"].tolist() == [i < len(chain) for i in range(6)]
        for k, t in enumerate(chain):
            rel = np.linalg.inv(g0) @ _truth_g(truth, t)
            np.testing.assert_allclose(plan["waypoints"][k, :2], rel[:2, 3], atol=1e-6)
            assert plan["waypoints"][k, 2] == pytest.approx(np.arctan2(rel[1, 0], rel[0, 0]), abs=1e-9)
        y = plan["waypoints"][len(chain) - 1, 1] if chain else 0.0
        assert plan["command"] == (0 if y >= 2.0 else 1 if y <= -2.0 else 2)
        commands.add(plan["command"])
    assert len(commands) >= 2


def test_world_frames_and_eval_subset(world, world_poses):
    ctx, results, poses, rows, _ = world_poses
    per_scene = world["keyframes_per_scene"]
    n_valid = 0
    for token, rec in poses.items():
        i = rows[token]["frame_idx"]
        valid = [i + off < per_scene for off in (0, 2, 4, 6)]
        assert [f["valid"] for f in rec["frames"]] == valid
        last = max(j for j, v in enumerate(valid) if v)
        assert [f["src"] for f in rec["frames"]] == [j if v else last for j, v in enumerate(valid)]
        for f in rec["frames"]:
            assert rows[f["token"]]["scene_name"] == rows[token]["scene_name"]
            assert f["token"] == rec["frames"][f["src"]]["token"]
        n_valid += rec["all_futures_valid"]
    n_scenes = len({r["scene_name"] for r in rows.values()})
    assert n_valid == n_scenes * max(0, per_scene - 6)
    assert sum(r.counts["all_futures_valid"] for r, _ in results["poses"]) == n_valid
    from pipeline.stages.poses import PosesStage

    report = PosesStage().finalize(ctx, PosesConfig(), {pid: {"counts": r.counts} for pid, (r, _) in
                                                        zip(range(len(results["poses"])), results["poses"])})
    assert report["eval_subset_all_futures_valid"] == n_valid and report["keyframes"] == len(poses)


def test_world_matrices_agree_with_devkit(world, world_poses):
    from nuscenes.nuscenes import NuScenes
    from nuscenes.utils.geometry_utils import transform_matrix
    from pyquaternion import Quaternion

    _, _, poses, _, _ = world_poses
    nusc = NuScenes("v1.0-mini", dataroot=str(world["dataroot"]), verbose=False)

    def mats(sd_token: str) -> tuple[np.ndarray, np.ndarray]:
        sd = nusc.get("sample_data", sd_token)
        cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        ep = nusc.get("ego_pose", sd["ego_pose_token"])
        return (transform_matrix(ep["translation"], Quaternion(ep["rotation"])),
                transform_matrix(cs["translation"], Quaternion(cs["rotation"])))

    for token, rec in list(poses.items())[::3]:
        sample = nusc.get("sample", token)
        e0, l0 = mats(sample["data"]["LIDAR_TOP"])
        for f in rec["frames"]:
            ek, lk = mats(nusc.get("sample", f["token"])["data"]["LIDAR_TOP"])
            np.testing.assert_allclose(f["ego2global"], ek, atol=1e-9)
            np.testing.assert_allclose(f["lidar2ego"], lk, atol=1e-12)
            np.testing.assert_allclose(f["lidar0_from_lidark"], np.linalg.inv(e0 @ l0) @ ek @ lk, atol=1e-9)
        for i, cam in enumerate(rec["calib"]["cams"]):
            ec, cc = mats(sample["data"][cam])
            l2c = np.linalg.inv(ec @ cc) @ e0 @ l0
            np.testing.assert_allclose(rec["calib"]["lidar2cam"][i], l2c, atol=1e-9)
            k = np.eye(4)
            k[:3, :3] = nusc.get("calibrated_sensor", nusc.get("sample_data", sample["data"][cam])
                                 ["calibrated_sensor_token"])["camera_intrinsic"]
            np.testing.assert_allclose(rec["calib"]["lidar2img"][i], k @ l2c, atol=1e-6)
