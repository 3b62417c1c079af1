"""The index stage on the real keyframe and on synthetic worlds, checked against nuscenes-devkit directly."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from pyquaternion import Quaternion

from pipeline.constants import CAMERAS
from tests.conftest import run_build


def _mat(t, q) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Quaternion(q).rotation_matrix
    m[:3, 3] = t
    return m


@pytest.fixture(scope="module")
def real_index(real_root, client, tmp_path_factory):
    world = {"dataroot": real_root / "nuscenes", "version": "v1.0-mini", "text": None}
    result = run_build(world, tmp_path_factory.mktemp("real"), client, stages=["index"])
    return result


def test_real_keyframe_indexed(real_index):
    kf = pq.read_table(real_index.ctx.stage_dir("index") / "keyframes.parquet").to_pylist()
    assert [r["sample_token"] for r in kf] == ["ca9a282c9e77460f8360f564131a8af5"]
    row = kf[0]
    assert [c["channel"] for c in row["cams"]] == list(CAMERAS)
    assert row["scene_name"] == "scene-0061" and row["frame_idx"] == 0
    assert row["lidar"]["size"] == 34688 * 20
    # its first CAN pose message comes after the keyframe: BEVFormer's choice and the natural one coincide here
    assert row["can_available"] and row["can_after"]["utime"] > row["timestamp"]
    assert row["can_at_or_before"]["utime"] == row["can_after"]["utime"]
    summary = real_index.summaries[0]
    assert summary.counts["in"] == summary.counts["out"] + summary.counts["quarantined"] == 1
    report = json.loads((real_index.ctx.stage_dir("index") / "_manifest.json").read_text())["report"]
    assert report["partial_split"] and report["scenes_present"] == 1 and report["scenes_in_split"] == 8


def test_real_calibration_matches_devkit_and_mmdet3d(real_index, real_root):
    from nuscenes.nuscenes import NuScenes

    nusc = NuScenes("v1.0-mini", str(real_root / "nuscenes"), verbose=False)
    row = pq.read_table(real_index.ctx.stage_dir("index") / "keyframes.parquet").to_pylist()[0]
    sample = nusc.get("sample", row["sample_token"])
    ref = json.loads((real_root / "mmdet3d_calib_scene-0061_kf0.json").read_text())
    for cam in row["cams"]:
        sd = nusc.get("sample_data", sample["data"][cam["channel"]])
        cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        ep = nusc.get("ego_pose", sd["ego_pose_token"])
        np.testing.assert_allclose(cam["sensor2ego_translation"], cs["translation"])
        np.testing.assert_allclose(cam["sensor2ego_rotation"], cs["rotation"])
        np.testing.assert_allclose(cam["ego2global_translation"], ep["translation"])
        np.testing.assert_allclose(np.reshape(cam["intrinsic"], (3, 3)), cs["camera_intrinsic"])
        assert cam["path"] == sd["filename"] and cam["timestamp"] == sd["timestamp"]
    lidar = row["lidar"]
    lidar2ego = _mat(lidar["sensor2ego_translation"], lidar["sensor2ego_rotation"])
    ego2global = _mat(lidar["ego2global_translation"], lidar["ego2global_rotation"])
    np.testing.assert_allclose(lidar2ego, np.array(ref["lidar2ego"]), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(ego2global, np.array(ref["ego2global"]), rtol=1e-4, atol=1e-4)
    cams = ref["cams"] if "cams" in ref else ref
    for cam in row["cams"]:
        if cam["channel"] in cams:
            np.testing.assert_allclose(np.reshape(cam["intrinsic"], (3, 3)), np.array(cams[cam["channel"]]["cam2img"]),
                                       rtol=1e-4)


def test_synthetic_index_against_devkit(world, client, tmp_path):
    from nuscenes.nuscenes import NuScenes

    result = run_build(world, tmp_path, client, stages=["index"])
    idx = result.ctx.stage_dir("index")
    kf = pq.read_table(idx / "keyframes.parquet").to_pylist()
    nusc = NuScenes(world["version"], str(world["dataroot"]), verbose=False)
    from nuscenes.utils.splits import create_splits_scenes

    split = set(create_splits_scenes()["mini_train"])
    expected = [s["token"] for s in nusc.sample if nusc.get("scene", s["scene_token"])["name"] in split]
    assert sorted(r["sample_token"] for r in kf) == sorted(expected)
    for row in kf[:5]:
        sample = nusc.get("sample", row["sample_token"])
        assert row["timestamp"] == sample["timestamp"] and row["next"] == sample["next"]
        lidar_sd = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
        assert row["lidar"]["sd_token"] == lidar_sd["token"]
        ep = nusc.get("ego_pose", lidar_sd["ego_pose_token"])
        np.testing.assert_allclose(row["lidar"]["ego2global_rotation"], ep["rotation"])
        for cam in row["cams"]:
            sd = nusc.get("sample_data", sample["data"][cam["channel"]])
            assert cam["sd_token"] == sd["token"]
            ep = nusc.get("ego_pose", sd["ego_pose_token"])
            np.testing.assert_allclose(cam["ego2global_translation"], ep["translation"])
        # previous sweeps: nearest first, along prev
        prev = lidar_sd["prev"]
        for sweep in row["lidar_sweeps"]:
            assert sweep["sd_token"] == prev
            prev = nusc.get("sample_data", prev)["prev"]
    sweeps = pq.read_table(idx / "sweeps.parquet").to_pylist()
    scenes_in = {r["scene_name"] for r in kf}
    n_sd = sum(1 for sd in nusc.sample_data
               if nusc.get("scene", nusc.get("sample", sd["sample_token"])["scene_token"])["name"] in scenes_in)
    assert len(sweeps) == n_sd
    frame_idx = {}
    for r in kf:
        frame_idx.setdefault(r["scene_name"], []).append(r["frame_idx"])
    assert all(v == list(range(len(v))) for v in frame_idx.values())


def test_rerun_skips_and_config_change_reruns(world, client, tmp_path):
    first = run_build(world, tmp_path, client, stages=["index"])
    assert first.summaries[0].partitions_run == 1
    again = run_build(world, tmp_path, client, stages=["index"])
    assert again.summaries[0].skipped and again.summaries[0].partitions_reused == 1
    changed = run_build(world, tmp_path, client, stages=["index"], overrides={"index": {"scenes_per_partition": 1}})
    assert changed.summaries[0].partitions_run == 1
    parts = pq.read_table(changed.ctx.stage_dir("index") / "scenes.parquet").column("partition").to_pylist()
    assert len(set(parts)) == len(parts)


def test_index_schemas_are_declared(tmp_path):
    """schemas/index_*.json is the contract: it must equal the Arrow schema the writer uses."""
    from pipeline.resources import load_schema
    from pipeline.stages.index_tables import TABLES, schema_to_json

    for name, schema in TABLES.items():
        assert load_schema(f"index_{name}") == schema_to_json(schema, name), name


def test_written_tables_follow_schema(real_index):
    from pipeline.stages.index_tables import TABLES

    for name, schema in TABLES.items():
        table = pq.read_table(real_index.ctx.stage_dir("index") / f"{name}.parquet")
        assert table.schema.equals(schema, check_metadata=False), name


def test_trainval_world_splits_train_and_val(client, tmp_path):
    """A v1.0-trainval world (tables only): train and val select their own scenes, by the devkit's lists."""
    from nuscenes.utils.splits import create_splits_scenes

    from pipeline.synthetic import generate

    w = generate(tmp_path / "w", version="v1.0-trainval", scenes=4, keyframes=3, blobs=False, text=False)
    splits = create_splits_scenes()
    seen = {}
    for split in ("train", "val"):
        result = run_build(w, tmp_path / "out", client, stages=["index"], split=split)
        rows = pq.read_table(result.ctx.stage_dir("index") / "keyframes.parquet").to_pylist()
        seen[split] = {r["scene_name"] for r in rows}
        assert seen[split] and seen[split] <= set(splits[split])
        assert len(rows) == 3 * len(seen[split])
    assert seen["train"] | seen["val"] == set(w["scenes"])
